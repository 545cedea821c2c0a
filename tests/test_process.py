"""``runway-nav process`` end to end on short simulated logs, and the errors a new user meets."""

import csv
import json
import threading

import numpy as np
import pytest
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from data.mcap_reader import LogReader
from data.mcap_writer import LogWriter
from fusion.metrics import summarize
from tools import plots
from tools import process as process_module
from tools.cli import main
from tools.configfile import ConfigError
from tools.fuzz_logs import top_level_records
from tools.process import ProcessConfig, RunwaySpec, load_config, print_config, process_log, write_outputs
from tools.sim.log import DEFAULT_EPOCH, write_simulation
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate

_RUNWAY = ["--runway-length", "3000", "--runway-width", "45"]


@pytest.fixture(scope="module")
def sim_with_lines():
    return simulate(Scenario(seed=6).replace(approach={"start_distance_m": 1500.0,
                                                       "duration_s": 12.0}))


@pytest.fixture(scope="module")
def log_with_lines(sim_with_lines, tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "approach.mcap"
    write_simulation(sim_with_lines, path, images="none")
    return path


def test_process_a_log_with_lines(log_with_lines, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["process", str(log_with_lines), "--out", str(out), "-q", *_RUNWAY]) == 0
    assert "frames with lines" in capsys.readouterr().out
    for name in ("result.mcap", "trajectory.tum", "trajectory_filter.tum", "estimates.csv",
                 "summary.json", "trajectory.png", "errors.png", "nis.png", "detections.png"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lines_from"] == "log" and summary["complete"]
    assert summary["frames_with_lines"] == summary["frames"] == 241
    # within the bounds the filter issue proved (12 s from 1.5 km: metres along, dm across)
    rmse = summary["truth"]["smoother"]["rmse_position_m"]
    assert rmse[0] < 0.5 and rmse[1] < 3.0 and rmse[2] < 0.5
    assert 1.0 < summary["truth"]["filter"]["nees_position"] < 9.0
    # TUM as evo reads it: 8 numbers a line, unit quaternions, increasing stamps
    rows = np.loadtxt(out / "trajectory.tum")
    assert rows.shape[1] == 8 and np.all(np.diff(rows[:, 0]) > 0)
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0, atol=1e-9)
    # the result reads back with our reader and with mcap's own
    with (out / "result.mcap").open("rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert {"/runway_nav/filter/pose", "/runway_nav/smoother/pose",
            "/runway_nav/filter/diagnostics"} <= topics
    reader = LogReader(out / "result.mcap", topics={"pose": "/runway_nav/smoother/pose"},
                       required=("pose",))
    assert sum(1 for _ in reader) > 200 and reader.report.complete  # after the 1 s init window
    with (out / "estimates.csv").open() as fh:
        assert sum(1 for row in csv.DictReader(fh) if row["kind"] == "smoother") > 200


@pytest.fixture(scope="module")
def short_image_log(tmp_path_factory):
    """4 s from 900 m out, written with images and no lines: the simulation and the log."""
    sim = simulate(Scenario(seed=6).replace(approach={"start_distance_m": 900.0,
                                                      "duration_s": 4.0}))
    path = tmp_path_factory.mktemp("logs") / "images.mcap"
    write_simulation(sim, path, simulated_lines=False)
    return sim, path


def test_process_detects_lines_in_images(short_image_log, tmp_path):
    """A log with images and no lines: detection, then the filter, against the truth."""
    _, log = short_image_log
    out = tmp_path / "out"
    assert main(["process", str(log), "--out", str(out), "-q", *_RUNWAY]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lines_from"].startswith("detect")
    # the frames before the filter's span (acquisition's confirmation, the 1 s initialisation)
    # have no guided lines
    assert summary["frames_with_lines"] >= 0.65 * summary["frames"]
    rmse = summary["truth"]["smoother"]["rmse_position_m"]
    assert rmse[0] < 0.5 and rmse[1] < 5.0 and rmse[2] < 0.5


class _Unpicklable:
    """An image that refuses to be pickled: a forked worker must inherit it."""

    def __init__(self, event) -> None:
        self.event = event

    def gray(self):
        return self.event.gray()

    def __reduce__(self):
        raise TypeError("an image was pickled to a worker")


@pytest.mark.parametrize("inherit", [True, False])
def test_the_guided_pass_gives_the_same_lines_on_any_number_of_processes(short_image_log, inherit):
    """Each frame of the second pass has its own prior (the first pass's smoother), so its
    frames split over two processes give the same lines as one; workers forked holding the
    images (:func:`tools.process.worker_pool`) take them by their indices (none is pickled),
    others are sent a copy with each task."""
    import dataclasses

    from tools.process import guided_lines, process_log, worker_pool

    _, log = short_image_log
    config = ProcessConfig(single_pass=False, runway=RunwaySpec(3000.0, 45.0))
    res = process_log(log, config)
    assert res.result is not None and res.result.smoothed is not None
    assert res.frames.source == "detect (guided by the first pass's smoother)"
    if inherit:
        images = [None if e is None else _Unpicklable(e) for e in res.log.images]
        res.log = dataclasses.replace(res.log, images=images)
    one = guided_lines(res.log, res.runway, config.detector, res.rig, res.result.smoothed, res.frames)
    with worker_pool(res.log.images, 2 if inherit else 1) as workers:
        assert (workers is not None) == inherit
        two = guided_lines(res.log, res.runway, config.detector, res.rig, res.result.smoothed,
                      res.frames, 2, workers)
    assert one.reasons == two.reasons and sum(x is not None for x in one.lines) > 20
    for a, b in zip(one.lines, two.lines, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            for (_, la), (_, lb) in zip(a.items(), b.items(), strict=True):
                np.testing.assert_array_equal(la.coeffs, lb.coeffs)


def test_one_pass_guided_by_the_running_filter_is_the_same_on_any_number_of_processes(short_image_log):
    """``single_pass``: the frames detected once, in order, each from the running filter's
    prediction (:mod:`tools.single_pass`). Each frame's prior is the filter having absorbed the
    frames up to ``LAG`` before it, so two workers give the lines one process gives; the lines
    lie on the true runway and the smoother meets the two-pass test's bounds."""
    import dataclasses

    from tools.single_pass import SOURCE

    sim, log = short_image_log
    config = ProcessConfig(single_pass=True, runway=RunwaySpec(3000.0, 45.0))
    one = process_log(log, config)
    two = process_log(log, config, jobs=2)
    assert one.frames.source == two.frames.source == SOURCE
    assert one.frames.reasons == two.frames.reasons
    errors = []
    for k, (a, b) in enumerate(zip(one.frames.lines, two.frames.lines, strict=True)):
        assert (a is None) == (b is None)
        if a is not None:
            for (_, la), (_, lb) in zip(a.items(), b.items(), strict=True):
                np.testing.assert_array_equal(la.coeffs, lb.coeffs)
            errors.append(_line_error(a, sim, sim.frames[k]))
    # the frames before the filter's span (acquisition's confirmation, the 1 s start) have none
    assert len(errors) >= 0.65 * len(sim.frames)
    # measured: median 0.31, 95 % 0.69, largest 1.02 px (the two passes: 0.32, 0.64, 0.91)
    assert np.median(errors) < 0.4 and np.percentile(errors, 95) < 0.85 and max(errors) < 1.5
    rmse = summarize(one.result.smoothed, one.log.truth).rmse_position
    assert rmse[0] < 0.5 and rmse[1] < 5.0 and rmse[2] < 0.5
    # without the guided pass, the first pass searches every frame until the filter starts
    alone = process_log(log, dataclasses.replace(config, guided_pass=False))
    assert alone.frames.source == SOURCE and "detect_guided_s" not in alone.timings
    assert not any(r.startswith("not searched") for r in alone.frames.reasons)
    assert sum(x is not None for x in alone.frames.lines) >= 0.65 * len(sim.frames)


class _Dark:
    """A frame with nothing in it (the lens covered, a sensor fault)."""

    def __init__(self, event) -> None:
        self.event = event

    def gray(self):
        return np.full_like(self.event.gray(), 40)


class _Undecodable:
    """An image whose bytes do not decode (a damaged JPEG)."""

    def gray(self):
        from data.errors import LogError

        raise LogError("/camera at t = 3.000000: jpeg image does not decode")


def test_one_pass_says_which_frame_did_not_decode_in_one_process_or_two(short_image_log):
    """A frame that does not decode has no lines and says why, whether it is searched here or
    in a worker; the frames after it are tracked as before."""
    import dataclasses

    from fusion.measurements import CameraRig
    from tools.logdata import load_log
    from tools.process import earth_model, worker_pool
    from tools.single_pass import single_pass_lines

    _, path = short_image_log
    config = ProcessConfig(runway=RunwaySpec(3000.0, 45.0))
    runway = config.runway.build()
    log = load_log(path)
    log = dataclasses.replace(log, images=[_Undecodable() if k == 60 else e
                                           for k, e in enumerate(log.images)])
    rig = CameraRig(log.camera, *log.mounting)
    here, _, _ = single_pass_lines(log, runway, config, rig, earth_model(config.earth))
    with worker_pool(log.images, 2, log.camera, runway, config.detector) as workers:
        there, _, _ = single_pass_lines(log, runway, config, rig, earth_model(config.earth),
                                        workers=workers)
    for frames in (here, there):
        assert frames.lines[60] is None and "does not decode" in frames.reasons[60]
        assert all(frames.lines[k] is not None for k in range(61, 70))
    assert here.reasons == there.reasons


def test_one_pass_acquires_again_where_its_guide_loses_the_runway(tmp_path):
    """1.5 s of dark frames: the filter guiding the search accepts no lines for longer than
    ``restart_after_s``, so the runway is acquired again after them, the filter started again
    from the new lock, and the frames after it tracked from it (the note says so)."""
    import dataclasses

    from fusion.measurements import CameraRig
    from fusion.pipeline import run_filter
    from tools.logdata import load_log
    from tools.process import earth_model, filter_config, guided_lines
    from tools.single_pass import SOURCE, single_pass_lines

    sim = simulate(Scenario(seed=6).replace(approach={"start_distance_m": 1000.0,
                                                      "duration_s": 6.0}))
    path = tmp_path / "images.mcap"
    write_simulation(sim, path, simulated_lines=False)
    config = ProcessConfig(single_pass=True, runway=RunwaySpec(3000.0, 45.0))
    log = load_log(path)
    dark = range(50, 80)
    log = dataclasses.replace(log, images=[_Dark(e) if k in dark else e
                                           for k, e in enumerate(log.images)])
    rig = CameraRig(log.camera, *log.mounting)
    frames, searched_first, notes = single_pass_lines(log, config.runway.build(), config, rig,
                                                      earth_model(config.earth))
    assert frames.source == SOURCE
    assert len(notes) == 1 and "lost the runway" in notes[0], notes
    assert not any(frames.lines[k] is not None for k in dark)
    again = np.flatnonzero(searched_first[80:]) + 80
    assert len(again) and again[0] < 100  # acquired again soon after the dark frames
    tracked = [k for k in range(again[-1] + 1, len(frames.lines)) if frames.lines[k] is not None]
    assert len(tracked) > 0.9 * (len(frames.lines) - again[-1] - 1)
    errors = [_line_error(frames.lines[k], sim, sim.frames[k]) for k in tracked]
    assert np.percentile(errors, 95) < 0.85
    # the guided pass searches again the frames acquired from images alone inside the
    # smoother's span, and keeps the others' lines as they are
    fconfig = filter_config(config.filter, frames.source)
    result = run_filter(log.imu, log.frame_stamps, frames.lines, rig, config.runway.build(),
                        earth_model(config.earth), fconfig)
    redone = guided_lines(log, config.runway.build(), config.detector, rig, result.smoothed,
                          frames, only=searched_first)
    assert redone.source == SOURCE
    assert all(redone.lines[k] is frames.lines[k] for k in np.flatnonzero(~searched_first))
    inside = [k for k in again if redone.lines[k] is not None]
    assert len(inside) >= 0.9 * len(again)  # measured: all 27
    assert all(redone.lines[k] is not frames.lines[k] for k in inside)
    errors = [_line_error(redone.lines[k], sim, sim.frames[k]) for k in inside]
    assert np.percentile(errors, 95) < 0.85  # measured 0.68 px


def _ros_log(sim, path):
    """The simulation recorded as a ROS 2 system would: a FLU ``imu_link``, the camera optical
    frame under ``/tf_static``, CameraInfo with plumb-bob distortion, JPEG images, our own topic
    names; no runway lines, no truth."""
    R_flu_frd = Rotation.from_rotvec([np.pi, 0.0, 0.0])
    C_cb = Rotation.from_matrix(sim.R_cb.T)  # camera axes in the FRD body
    with LogWriter(path) as log:
        log.transforms("/tf_static", DEFAULT_EPOCH, [
            ("base_link", "imu_link", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            ("base_link", "cam_optical", R_flu_frd.apply(sim.lever_arm_b),
             (R_flu_frd * C_cb).as_quat())])
        frames = iter(sim.frames)
        frame = next(frames)
        gyro = R_flu_frd.apply(sim.imu.gyro)
        accel = R_flu_frd.apply(sim.imu.accel)
        for i, t in enumerate(sim.imu.t):
            while frame is not None and frame.stamp <= t:
                stamp = DEFAULT_EPOCH + frame.stamp
                log.camera_info("/cam/info", stamp, "cam_optical", sim.camera.K, sim.camera.dist,
                                sim.camera.width, sim.camera.height)
                log.compressed_image("/cam/jpeg", stamp, "cam_optical", sim.image(frame))
                frame = next(frames, None)
            log.imu("/sensors/imu", DEFAULT_EPOCH + t, "imu_link", gyro[i], accel[i])


def test_a_ros2_style_log_needs_only_the_runway_size(tmp_path):
    sim = simulate(Scenario(seed=8).replace(
        approach={"start_distance_m": 900.0, "duration_s": 3.0},
        camera={"distortion": (-0.05, 0.01, 0.0, 0.0, 0.0)}))
    log = tmp_path / "ros.mcap"
    _ros_log(sim, log)
    out = tmp_path / "out"
    assert main(["process", str(log), "--out", str(out), "-q", *_RUNWAY]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["topics"]["imu"] == "/sensors/imu" and summary["topics"]["image"] == "/cam/jpeg"
    assert summary["frames_with_lines"] >= 0.55 * summary["frames"]
    # no truth in the log: compare the smoothed track with the simulation's
    rows = np.loadtxt(out / "trajectory.tum")
    t = rows[:, 0] - DEFAULT_EPOCH
    truth = np.column_stack([np.interp(t, sim.truth.t, sim.truth.position_w[:, k]) for k in range(3)])
    err = rows[:, 1:4] - truth
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 0.5 and np.sqrt(np.mean(err[:, 2] ** 2)) < 0.5


def test_print_config_round_trips(tmp_path, capsys):
    assert main(["process", "--print-config"]) == 0
    text = capsys.readouterr().out
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert load_config(path) == ProcessConfig()
    assert text == print_config()


@pytest.mark.parametrize("text", ["stripe_level_tolerance_dn = -1.0",
                                  "stripe_level_tolerance_dn = nan", "max_search_px = 0.0",
                                  "frame_scatter_scale = [0.2, 0.4]",
                                  "frame_contrast_end_px = [0.3, -0.1, 0.0]",
                                  "frame_offset_px = [0.03, nan]",
                                  'filter_covariance = "both"', "filter_frame_scale = 0.0"])
def test_a_bad_detector_value_is_refused_with_the_file(tmp_path, text):
    """Refused when the file is read, not when a log without lines first needs the detector:
    a log that carries its own lines would have run with it unread."""
    path = tmp_path / "c.toml"
    path.write_text(f"[detector]\n{text}\n")
    with pytest.raises(ConfigError, match=f"{path}: detector.{text.split()[0]}"):
        load_config(path)


@pytest.mark.parametrize(("text", "expected"), [
    ("line_bias_sigma = 0.6", 0.6),
    ("line_bias_sigma = [0.75, 0.5, 0.75, 0.5, 0.4, 0.3]", (0.75, 0.5, 0.75, 0.5, 0.4, 0.3)),
    ("line_bias_sigma = [0.75, 0.5]", "six positive numbers"),
    ("line_bias_sigma = [0.75, 0.5, 0.75, 0.5, 0.4, 0.0]", "six positive numbers"),
    ("line_bias_sigma = -1.0", "must be a number >= 0"),
])
def test_the_line_error_model_is_one_number_or_six(tmp_path, text, expected):
    path = tmp_path / "c.toml"
    path.write_text(f"[filter]\n{text}\n")
    if isinstance(expected, str):
        with pytest.raises(ConfigError, match=expected):
            load_config(path)
    else:
        assert load_config(path).filter.line_bias_sigma == expected


def test_the_acquisition_keys_are_validated_and_set_the_envelope(tmp_path):
    """Each key's bad value named; track_back only with the two passes."""
    path = tmp_path / "c.toml"
    for text, message in (("acquisition_range_m = 10.0", "acquisition_range_m: must exceed 30 m, got 10"),
                          ("acquisition_min_match = 1.5", "acquisition_min_match: must be in")):
        path.write_text(text + "\n")
        with pytest.raises(ConfigError, match=message):
            load_config(path)
    path.write_text("track_back = true\n")
    with pytest.raises(ConfigError, match=r"track_back: .* set single_pass = false with it"):
        load_config(path)
    path.write_text("acquisition_range_m = 1800.0\nacquisition_min_match = 0.0\n")
    prior = load_config(path).approach_prior
    assert prior.range_m == (30.0, 1800.0) and prior.min_match == 0.0  # 0: the check is off


def test_the_first_pass_tracks_sparsely_only_when_the_gyro_aids_it():
    import tools.process as process

    config = ProcessConfig(first_pass_every=2, first_pass_track_every=4)
    assert process.first_pass_rates(config, gyro_aided=True) == (2, 4)
    assert process.first_pass_rates(config, gyro_aided=False) == (2, 2)
    assert process.first_pass_rates(ProcessConfig(guided_pass=False), True) == (1, 1)


@pytest.mark.parametrize("key", ["first_pass_every", "first_pass_track_every"])
def test_the_first_pass_rate_is_validated(tmp_path, key):
    path = tmp_path / "c.toml"
    for text in (f"{key} = 0", f"{key} = 1.5", f"{key} = true"):
        path.write_text(text + "\n")
        with pytest.raises(ConfigError, match=key):
            load_config(path)
    path.write_text(f"{key} = 3\n")
    assert getattr(load_config(path), key) == 3


@pytest.mark.parametrize(("argv", "message"), [
    (["process", "missing.mcap", "--out", "o", *_RUNWAY], "no such file"),
    (["process", "LOG", "--out", "o"], "runway"),
    (["process", "LOG", "--out", "o", *_RUNWAY, "--config", "CFG"], "gate_probability: must be in (0, 1]"),
    (["process", "LOG", "--out", "o", *_RUNWAY, "--config", "KEY"], "unknown key(s) 'noise' in [filter]"),
    (["process", "LOG", "--out", "o", *_RUNWAY, "--topic", "lidar=/x"], "--topic"),
    (["process", "LOG", "--out", "o", *_RUNWAY, "--jobs", "0"], "--jobs"),
    (["process", "NOIMU", "--out", "o", *_RUNWAY], "no imu topic"),
])
def test_one_clear_line_per_mistake(argv, message, log_with_lines, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[filter]\ngate_probability = 2.0\n")
    key = tmp_path / "key.toml"
    key.write_text("[filter]\nnoise = 1.0\n")
    no_imu = tmp_path / "noimu.mcap"
    with LogWriter(no_imu) as log:
        log.pose_stamped("/pose", 1.0, "runway", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    names = {"LOG": log_with_lines, "CFG": cfg, "KEY": key, "NOIMU": no_imu}
    argv = [str(names[a]) if a in names else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message.lower() in err[0].lower() and "Traceback" not in err[0], err


def test_a_log_without_images_runs_the_ins_alone_and_says_so(sim_with_lines, tmp_path, capsys):
    path = tmp_path / "imu_only.mcap"
    with LogWriter(path) as log:
        for i in range(0, len(sim_with_lines.imu), 1):
            log.imu("/imu", 100.0 + sim_with_lines.imu.t[i], "imu_link",
                    sim_with_lines.imu.gyro[i], sim_with_lines.imu.accel[i])
    out = tmp_path / "out"
    assert main(["process", str(path), "--out", str(out), "-q", *_RUNWAY]) == 0
    assert "INS runs alone" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 0 and "truth" not in summary


def test_several_logs_in_parallel(log_with_lines, tmp_path):
    out = tmp_path / "many"
    assert main(["process", str(log_with_lines), str(log_with_lines), "--out", str(out), "-q",
                 "--jobs", "2", *_RUNWAY]) == 0
    for folder in ("approach", "approach-2"):  # the plots drawn inside each pool worker
        assert (out / folder / "summary.json").exists()
        assert (out / folder / "errors.png").stat().st_size > 0
    with (out / "summary.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 2


def _dying_worker(args, worker=process_module._worker):
    """A log's pool worker (``worker``, the real one) killed on log ``b`` before it is done
    (out of memory, a signal)."""
    import os

    if str(args[0]).endswith("b.mcap"):
        os._exit(3)
    return worker(args)


def test_a_worker_dying_costs_only_the_logs_not_yet_done(log_with_lines, tmp_path, monkeypatch,
                                                         capsys):
    import shutil

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    shutil.copy(log_with_lines, a)
    shutil.copy(log_with_lines, b)
    monkeypatch.setattr(process_module, "_worker", _dying_worker)  # the forked workers inherit it
    out = tmp_path / "many"
    assert main(["process", str(a), str(b), "--out", str(out), "-q", "--jobs", "1",
                 *_RUNWAY]) == 1
    err = capsys.readouterr().err
    assert f"{b}: {process_module.BROKEN_POOL}" in err and f"{a}:" not in err
    assert (out / "a" / "summary.json").exists() and not (out / "b").exists()
    with (out / "summary.csv").open() as fh:
        assert [row["log"] for row in csv.DictReader(fh)] == [str(a)]


def _dying_search(*args):
    """A detection worker killed in the middle of its frame."""
    import os

    os._exit(3)


def test_a_detection_worker_dying_is_one_clear_line(short_image_log, tmp_path, monkeypatch,
                                                     capsys):
    import tools.single_pass

    _, log = short_image_log
    monkeypatch.setattr(tools.single_pass, "_search_in_worker", _dying_search)
    out = tmp_path / "out"
    assert main(["process", str(log), "--out", str(out), "-q", "--jobs", "2", *_RUNWAY]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a worker process ended abruptly" in err[0], err
    assert not (out / "summary.json").exists()


def test_a_plot_failing_in_its_background_process_fails_the_outputs(log_with_lines, tmp_path,
                                                                     monkeypatch):
    def broken(plt, res):
        raise ValueError("this plot is broken")

    monkeypatch.setattr(plots, "_errors", broken)  # the forked child inherits it
    res = process_log(log_with_lines, ProcessConfig(runway=RunwaySpec(3000.0, 45.0)))
    with pytest.raises(ValueError, match="this plot is broken"):
        write_outputs(res, tmp_path / "out")


def test_outputs_failing_stop_the_plots_background_process(log_with_lines, tmp_path,
                                                           monkeypatch):
    import multiprocessing

    import tools.process

    def full_disk(path, res):
        raise OSError("no space left on device")

    monkeypatch.setattr(tools.process, "_write_mcap", full_disk)
    res = process_log(log_with_lines, ProcessConfig(runway=RunwaySpec(3000.0, 45.0)))
    with pytest.raises(OSError, match="no space left"):
        write_outputs(res, tmp_path / "out")
    assert multiprocessing.active_children() == []


def test_a_damaged_log_is_processed_as_far_as_intact_and_the_summary_says_what_was_lost(
        log_with_lines, tmp_path):
    data = bytearray(log_with_lines.read_bytes())
    chunks = [pos for pos, op, _ in top_level_records(data) if op == 0x06]
    middle = chunks[len(chunks) // 2]
    data[middle + 300] ^= 0xFF  # inside its compressed records: the chunk fails its CRC
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    out = tmp_path / "out"
    assert main(["process", str(damaged), "--out", str(out), "-q", *_RUNWAY]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["complete"]
    lost = {topic: s["lost_to_damage"] for topic, s in summary["streams"].items()}
    assert sum(lost.values()) > 0, lost
    assert any("lost to damage" in w for w in summary["warnings"])


def test_acquisition_backs_off_while_it_keeps_failing(monkeypatch):
    """Far out the runway cannot be acquired for tens of seconds: the tries thin out (4, 8,
    then every 16 frames) instead of costing every fourth frame, and a success resets them."""
    import tools.process as process
    from vision.camera import Camera
    from vision.detect import DetectorConfig
    from vision.detect.detection import not_found
    from vision.runway import Runway

    calls = []
    monkeypatch.setattr(process, "acquire",
                        lambda img, *args: calls.append(1) or not_found("runway too small"))

    class Image:
        def gray(self):
            return np.zeros((36, 64), np.uint8)

    detector = process.FrameDetector(Camera.from_fov(64, 36, 60.0),
                                     Runway.from_dimensions(3000.0, 45.0), DetectorConfig())
    for k in range(100):
        detector(Image(), 0.05 * k)
    # tries at frames 0, 4, 12, 28, 44, 60, 76, 92 (was every 4th: 25)
    assert len(calls) == 8
    while detector.skip:  # up to the next try, which finds a pose: the tries start over
        detector(Image(), 0.0)
    real_pose_of = detector._pose_of
    detector._pose_of = lambda det: (np.eye(3), np.zeros(3))
    detector(Image(), 0.0)
    detector._pose_of = real_pose_of
    calls.clear()
    for _ in range(13):
        detector(Image(), 0.0)
    assert len(calls) == 3  # the next frame, then 4 and 12 frames later


def test_a_failing_detector_says_which_frames_it_will_try_next(monkeypatch):
    """The tries run ahead in workers are the ones the detector makes: after every call, its
    next try is the first it announced (:meth:`FrameDetector.upcoming_tries`), and so is each
    further one while none finds a pose; after a find, the confirming calls."""
    import tools.process as process
    from vision.camera import Camera
    from vision.detect import DetectorConfig
    from vision.detect.detection import not_found
    from vision.runway import Runway

    tried: list[int] = []  # the calls (detector.frame: 0 the first) that acquired
    monkeypatch.setattr(process, "acquire", lambda img, *args: tried.append(detector.frame)
                        or not_found("runway too small"))

    class Image:
        def gray(self):
            return np.zeros((36, 64), np.uint8)

    detector = process.FrameDetector(Camera.from_fov(64, 36, 60.0),
                                     Runway.from_dimensions(3000.0, 45.0), DetectorConfig())
    announced = [[o - 1 for o in detector.upcoming_tries(3)]]  # before the first call
    for call in range(120):
        detector(Image(), 0.05 * call)
        announced.append([call + o for o in detector.upcoming_tries(3)])
    assert len(tried) == 9
    for k, expected in enumerate(announced[:-1]):
        seen = [t for t in expected if t < 120]  # the calls made
        assert len(expected) == 3 and seen == [t for t in tried if t >= k][:len(seen)], k
    # a find: the next two calls confirm it
    real_pose_of = detector._pose_of
    detector._pose_of = lambda det: (np.eye(3), np.zeros(3))
    while detector.skip:
        detector(Image(), 0.0)
    detector(Image(), 0.0)
    assert detector.upcoming_tries(3) == [1, 2]
    detector(Image(), 0.0)
    detector._pose_of = real_pose_of
    assert detector.upcoming_tries(3) == [1]
    detector.track = object()  # a lock: it tracks, and tries nothing
    assert detector.upcoming_tries(3) == []


def test_acquisitions_run_ahead_in_workers_give_the_same_lines(default_approach, monkeypatch):
    """2.3 to 1.9 km out the first pass (``process``'s 2 km envelope, every second frame)
    tries again and again before it locks. With two workers holding the frames, every try is
    acquired there, ahead (none in this process), and the lines are the same as those of the
    pass alone."""
    import multiprocessing

    import tools.process as process

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("the workers inherit the frames only where they are forked")
    sim = default_approach
    frames = sim.frames[520:640]
    images = [_jpeg(sim, f) for f in frames]
    stamps = np.array([f.stamp for f in frames])
    args = (images, stamps, sim.camera, sim.runway, process.DetectorConfig())
    options = {"prior": process.ProcessConfig().approach_prior, "every": 2}
    alone = process.first_pass_lines(*args, **options)
    with process.worker_pool(images, 2, sim.camera, sim.runway) as workers:
        here = []
        acquire = process.acquire  # the workers, forked, keep their own
        monkeypatch.setattr(process, "acquire", lambda *a: here.append(1) or acquire(*a))
        ahead = process.first_pass_lines(*args, **options, workers=workers)
    lock = next(k for k, r in enumerate(alone) if r[0] is not None)
    tries = [k for k, r in enumerate(alone[:lock]) if not r[1].startswith("not searched")]
    assert len(tries) >= 4 and not here, (tries, len(here))
    assert [r[1] for r in ahead] == [r[1] for r in alone]
    for (a, _, qa), (b, _, qb) in zip(alone, ahead, strict=True):
        assert (a is None) == (b is None) and qa == qb
        if a is not None:
            for (_, la), (_, lb) in zip(a.items(), b.items(), strict=True):
                np.testing.assert_array_equal(la.coeffs, lb.coeffs)


class _Frame:
    """A rendered frame as the detector reads a log's image."""

    def __init__(self, image):
        self.image = image

    def gray(self):
        return self.image


@pytest.fixture(scope="module")
def default_approach():
    """The default approach (1280x720 frames rendered on demand)."""
    return simulate(Scenario(seed=0))


def _jpeg(sim, frame) -> _Frame:
    """A rendered frame JPEG-compressed as the simulated log holds it."""
    import cv2

    quality = [cv2.IMWRITE_JPEG_QUALITY, sim.scenario.render.jpeg_quality]
    return _Frame(cv2.imdecode(cv2.imencode(".jpg", sim.image(frame), quality)[1],
                               cv2.IMREAD_GRAYSCALE))


def _line_error(lines, sim, frame) -> float:
    """The largest distance (px) of a true threshold corner from its detected line."""
    from tools.sim.render import frame_truth

    c = frame_truth(sim.camera, sim.runway, frame.R_cw, frame.position_w).corners_ideal
    threshold = [] if lines.threshold is None else np.abs(lines.threshold.distance(c[:2]))
    return float(max(abs(lines.left.distance(c[[0]])[0]), abs(lines.right.distance(c[[1]])[0]),
                     *threshold))


def test_the_first_pass_keeps_its_lock_while_the_approach_weaves(default_approach):
    """Between 2.0 and 1.6 km the default approach weaves its heading at up to 4°/s. Tracked
    from the last frame's single-frame pose (2° uncertain in roll there, 40 m along the track),
    the first pass had lines in 25 of the 113 frames after its first lock; from the pose track's
    prediction every frame after the lock has them, and they are the runway's (every threshold
    corner within 2 px of each line)."""
    import tools.process as process

    sim = default_approach
    detector = process.FrameDetector(sim.camera, sim.runway, process.DetectorConfig())
    found = []
    for frame in sim.frames[560:680]:
        lines, _, _ = detector(_Frame(sim.image(frame)), frame.stamp)
        found.append(None if lines is None else _line_error(lines, sim, frame))
    locked = found[next(i for i, f in enumerate(found) if f is not None):]
    assert sum(f is not None for f in locked) >= 0.98 * len(locked), found
    assert max(f for f in locked if f is not None) < 2.0


class _Rendered:
    """A frame rendered when the detector decodes it, which it records. One at a time: the
    renderer keeps its work images between frames, and the first pass decodes on a thread
    while its own thread may decode a frame not queued."""

    lock = threading.Lock()

    def __init__(self, sim, frame, decoded: list) -> None:
        self.sim, self.frame, self.decoded = sim, frame, decoded

    def gray(self):
        with self.lock:
            self.decoded.append(self.frame.index)
            return self.sim.image(self.frame)


@pytest.mark.parametrize(("track_every", "gyro"), [(2, False), (4, True)])
def test_a_sparse_first_pass_keeps_its_lock_through_the_weave(default_approach, track_every,
                                                              gyro):
    """The guided pass's prior needs the first pass on every second frame only while it
    acquires (``first_pass_every = 2``) and, gyro-aided, on every fourth while it tracks
    (``first_pass_track_every``): through the weave at 4°/s the track still holds the runway
    0.1 s apart on images alone and 0.2 s apart with the gyro (every searched frame after the
    lock has the runway's lines), and the frames it does not search are not even decoded."""
    import tools.process as process
    from vision.detect import CameraRotations

    sim = default_approach
    frames = sim.frames[560:680]
    decoded: list[int] = []
    images = [_Rendered(sim, f, decoded) for f in frames]
    rotations = CameraRotations(sim.imu.t, sim.imu.gyro, sim.R_cb) if gyro else None
    out = process.first_pass_lines(images, np.array([f.stamp for f in frames]), sim.camera,
                                   sim.runway, process.DetectorConfig(), every=2,
                                   track_every=track_every, rotations=rotations)
    searched = [k for k, r in enumerate(out) if r[1] != process.NOT_SEARCHED]
    assert all(k % 2 == 0 for k in searched)
    lock = next(k for k, r in enumerate(out) if r[0] is not None)
    after = [k for k in searched if k > lock]
    assert after == list(range(lock + track_every - lock % track_every, len(frames),
                               track_every)), after
    assert all((index - frames[0].index) % 2 == 0 for index in decoded), decoded
    # the decodes queued at the acquiring cadence before the lock may have started
    queued = lock + 2 * process.DECODE_AHEAD
    assert not {frames[k].index for k in range(queued + 1, len(frames)) if k % track_every} & set(
        decoded)
    found = [None if out[k][0] is None else _line_error(out[k][0], sim, frames[k])
             for k in [lock, *after]]
    assert sum(f is not None for f in found) >= 0.98 * len(found), found
    assert len(found) > 90 / track_every and max(f for f in found if f is not None) < 2.0


def test_process_estimates_a_camera_latency_the_config_asks_for(tmp_path):
    """A log whose camera stamps its frames 30 ms after exposure, processed with
    ``estimate_time_offset = true``: the summary gives the offset within 3σ of -30 ms."""
    sim = simulate(Scenario(seed=6).replace(approach={"start_distance_m": 1500.0,
                                                      "duration_s": 12.0},
                                            camera={"latency_s": 0.03}))
    log = tmp_path / "late.mcap"
    write_simulation(sim, log, images="none")
    config = tmp_path / "offset.toml"
    config.write_text('[filter]\nmode = "lines"\nestimate_time_offset = true\n')
    out = tmp_path / "out"
    assert main(["process", str(log), "--out", str(out), "-q", *_RUNWAY,
                 "--config", str(config)]) == 0
    offset = json.loads((out / "summary.json").read_text())["camera_time_offset_s"]
    assert abs(offset["value"] + 0.03) <= 3 * offset["sigma"] and offset["sigma"] < 1e-3, offset


def test_a_missing_or_damaged_frame_does_not_cost_the_lock():
    """While tracking, a frame whose image is missing or does not decode coasts like a frame
    without lines: the next frames are tracked on, not acquired afresh."""
    import tools.process as process
    from data.errors import LogError

    class _Damaged:
        def gray(self):
            raise LogError("/camera/image at t = 1.0: truncated JPEG")

    sim = simulate(Scenario(seed=3).replace(camera={"width": 640, "height": 360},
                                            approach={"start_distance_m": 900.0,
                                                      "duration_s": 2.5}))
    detector = process.FrameDetector(sim.camera, sim.runway, process.DetectorConfig())
    reasons = []
    for k, frame in enumerate(sim.frames):
        image = None if k == 25 else _Damaged() if k == 30 else _Frame(sim.image(frame))
        reasons.append(detector(image, frame.stamp)[1])
    locked = reasons.index("found")
    assert locked < 10 and reasons[25] == "tracking: no image", reasons
    assert reasons[30] == "tracking: /camera/image at t = 1.0: truncated JPEG"
    assert all(r == "found" for k, r in enumerate(reasons) if k > locked and k not in (25, 30)), reasons


def test_the_first_pass_searches_wide_enough_to_recover_from_a_confident_track(default_approach):
    """A track 6 m wrong along the track at 500-360 m and sure of itself (0.5 m): searched
    with the track's covariance alone, the threshold was lost on 8 of 10 frames (a stopway's
    chevron 10 m before it is as bright and as well supported); with the search's floor the
    true one is found on most."""
    import tools.process as process
    from tools.sim.render import frame_truth
    from vision.detect import LineTracker, PoseTrack
    from vision.pose import CameraPose
    from vision.uncertainty import PoseEstimate

    sim = default_approach
    detector = process.FrameDetector(sim.camera, sim.runway, process.DetectorConfig())
    tracker = LineTracker(sim.camera, sim.runway)
    right = 0
    for frame in sim.frames[1000:1040:4]:
        jpeg = _jpeg(sim, frame).gray()
        wrong = PoseEstimate(CameraPose(frame.R_cw, frame.position_w + np.array([0.0, -6.0, 0.0])),
                             np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
        track = PoseTrack(wrong, frame.stamp)
        det = tracker.track(jpeg, track.R_cw, track.position_w, detector.search_covariance(track))
        if det.found and det.lines.threshold is not None:
            c = frame_truth(sim.camera, sim.runway, frame.R_cw, frame.position_w).corners_ideal
            right += bool(np.max(np.abs(det.lines.threshold.distance(c[:2]))) < 0.5)
    assert right >= 6, right


def test_a_lock_starts_with_the_rates_of_the_acquisitions_that_confirmed_it(default_approach):
    """Weaving 2-2.5 km out, the image moves up to ~4 px a frame, more than a far edge's search
    window: the track of a lock is run through its three confirming frames (here the simulated
    observer's lines, 0.5 px noise), so that it predicts the next frame's runway to a pixel,
    where a track from the last frame alone, at rest, is 5 px off."""
    from scipy.spatial.transform import Rotation

    import tools.process as process

    sim = default_approach
    band = [k for k, f in enumerate(sim.frames[:-1])
            if 2000 < f.position_w[1] - sim.runway.half_length < 2500]
    turn = [Rotation.from_matrix(sim.frames[k + 1].R_cw.T @ sim.frames[k].R_cw).magnitude()
            for k in band]
    nxt = band[int(np.argmax(turn))] + 1  # the frame after the fastest turn
    confirmed = [(sim.frames[k].observation.lines, sim.frames[k].stamp)
                 for k in range(nxt - 3, nxt)]
    detector = process.FrameDetector(sim.camera, sim.runway, process.DetectorConfig())
    track = detector._track_from(confirmed)
    track.predict(sim.frames[nxt].stamp)
    predicted = sim.camera.project(sim.runway.corners_w, track.R_cw, track.position_w,
                                   distort=False)
    true = sim.camera.project(sim.runway.corners_w, sim.frames[nxt].R_cw,
                              sim.frames[nxt].position_w, distort=False)
    # the far corners carry the frames' range error (a pixel 2 km out), not the rates'
    assert np.max(np.abs(predicted[:2] - true[:2])) < 0.5, predicted - true
    assert np.max(np.abs(predicted[:, 0] - true[:, 0])) < 0.5, predicted - true


def test_the_first_pass_acquires_only_inside_the_configured_range(default_approach):
    """2.7 to 2.35 km out the detector acquires the default approach's runway, but not with
    the process's envelope (2 km), whose lock is what the filter's model of the lines' errors
    holds (docs/BENCHMARKS.md)."""
    import tools.process as process

    sim = default_approach
    frames = sim.frames[372:470]
    images = [_jpeg(sim, f) for f in frames]
    stamps = np.array([f.stamp for f in frames])
    found = {}
    for key, prior in (("detector's", None), ("process's", process.ProcessConfig().approach_prior)):
        out = process.first_pass_lines(images, stamps, sim.camera, sim.runway,
                                       process.DetectorConfig(), prior=prior)
        found[key] = sum(lines is not None for lines, _, _ in out)
    assert frames[-1].position_w[1] - sim.runway.half_length > 2330
    assert found["detector's"] >= 20 and found["process's"] == 0, found


def test_the_first_pass_tracks_each_lock_backward_beyond_the_range_acquisition_reaches(
        default_approach):
    """Acquisition inside ``process``'s envelope (``acquisition_range_m``, 2 km) does not
    find the default approach's runway beyond it; tracked backward in time from its lock
    (``track_back = true``), the frames out to 2.7 km have lines too, and they are the
    runway's (JPEG frames, as the camera's log has them)."""
    import tools.process as process

    sim = default_approach
    frames = sim.frames[372:600]
    images = [_jpeg(sim, f) for f in frames]
    stamps = np.array([f.stamp for f in frames])
    out = process.first_pass_lines(images, stamps, sim.camera, sim.runway,
                                   process.DetectorConfig(), track_back=True,
                                   prior=process.ProcessConfig().approach_prior)
    back = [k for k, (_, reason, _) in enumerate(out) if reason.startswith("found (tracked back")]
    assert frames[back[0]].position_w[1] - sim.runway.half_length > 2650 and len(back) >= 55, back
    for k in back:
        assert out[k][0].threshold is not None and _line_error(out[k][0], sim, frames[k]) < 2.0, k
