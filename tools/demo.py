"""``runway-nav demo``: the built-in default approach, recorded as a log and processed like one.

Simulates the default scenario (tactical IMU at 200 Hz, 1280x720 camera at 20 Hz) with rendered
images, writes it as an MCAP log the way a camera system records it (images, no lines) into a
temporary folder, and processes that log as ``runway-nav process`` does: the runway detected in
the images (on ``--jobs`` worker processes, two by default where the machine has them), then
the filter and its smoother. Prints against the log's ground truth, RMSE over
the final 30 s and NEES over the run:

* vision-only: every frame's detected lines solved on their own (the paper's P3P solution);
* the error-state filter in the paper's design (INS attitude, line-based position) and in the
  tightly coupled line mode, each with its RTS smoother;

then the timings and where the plots are.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fusion.imu_model import preset
from fusion.metrics import nees, summarize, truth_at
from fusion.pipeline import VisionFixes, run_filter, vision_fixes
from tools.process import (
    ProcessConfig,
    RunwaySpec,
    filter_config,
    history_subset,
    process_log,
    write_outputs,
)
from tools.sim.log import write_simulation
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate

MODES = (("line-position", "INS attitude + line position (paper's design)"),
         ("lines", "tightly coupled lines"))


def _row(name: str, rmse: np.ndarray, nees: tuple[float | None, ...] | None) -> str:
    cells = " ".join(f"{v:9.3f}" for v in rmse)
    tail = "" if nees is None else " ".join(" " * 6 if v is None else f"{v:6.2f}" for v in nees)
    return f"{name:<52} {cells}   {tail}".rstrip()


def _fix_nees(fixes: VisionFixes, truth) -> tuple[float | None, None, float | None]:
    """Mean NEES of the vision fixes' position and attitude (their covariance ``[δθ_w, δp_w]``,
    the attitude error global: ``C = exp([δθ_w]×) Ĉ``) against the truth, over the run."""
    inside = (fixes.times >= truth.t[0]) & (fixes.times <= truth.t[-1])
    if not inside.any():
        return None, None, None
    p_true, _, rot_true = truth_at(truth, fixes.times[inside])
    cov = fixes.covariance[inside]
    e_p = p_true - fixes.position_w[inside]
    e_att = (rot_true * Rotation.from_quat(fixes.quaternion[inside]).inv()).as_rotvec()
    return (float(np.mean(nees(e_p, cov, slice(3, 6)))), None,
            float(np.mean(nees(e_att, cov, slice(0, 3)))))


def _nees_note(sim, scenario: Scenario) -> list[str]:
    """Why NEES is not 3 here, with this run's own gyro turn-on biases in σ of the grade."""
    z = sim.imu_errors.gyro_turn_on / preset(scenario.imu.grade).gyro_turn_on_bias
    return ["NEES is the mean normalised squared error: about 3 when the covariance tells the "
            "truth. The filter estimates the part of",
            "the detected lines' errors shared from frame to frame as states (fusion.line_bias; "
            "taken as white, the default approach's NEES",
            "is ~4 / 3.5 / 6 in the paper's design and ~6.5 / 4 / 3 tightly coupled, seed 0 of "
            "python -m tools.bench_filter detected).",
            "The paper's design sees the heading only through the lateral position, and this "
            f"run's gyro turn-on biases are {z[0]:+.1f} / {z[1]:+.1f} / {z[2]:+.1f}",
            "sigma of the grade (x, y, z of the IMU); over 20 seeds its NEES is near 3 "
            "(python -m tools.bench_filter accuracy)."]


def _detection_s(timings: dict[str, float]) -> str:
    """Detection's time, and its search again from the smoother where that took any."""
    again = timings.get("detect_guided_s", 0.0)
    text = f"{timings.get('detect_s', 0.0):.1f} s"
    return text + (f", again from the smoother {again:.1f} s" if again >= 0.05 else "")


def run(scenario: Scenario | None = None, out: Path | None = None, jobs: int = 1) -> str:
    """The demo (module docstring), the log processed with ``jobs`` worker processes as
    ``runway-nav process --jobs`` does (the same lines and results on any number)."""
    scenario = scenario if scenario is not None else Scenario()
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="runway-nav-demo-"))
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sim = simulate(scenario)
    log_path = folder / "approach.mcap"
    write_simulation(sim, log_path, simulated_lines=False)
    t_sim = time.perf_counter() - t0
    r = scenario.runway.build()
    config = ProcessConfig(runway=RunwaySpec(2 * r.half_length, 2 * r.half_width,
                                             tuple(map(tuple, r.corners_w))
                                             if not r.is_canonical else ()))
    t1 = time.perf_counter()
    res = process_log(log_path, config, jobs)
    t_proc = time.perf_counter() - t1
    write_outputs(res, folder / "out")
    truth, lines, stamps = res.log.truth, res.frames.lines, res.log.frame_stamps
    final = (truth.t[-1] - 30.0, truth.t[-1])
    a = scenario.approach
    out_lines = [
        f"runway-nav demo: seed {scenario.seed}, {2 * r.half_length:.0f} x {2 * r.half_width:.0f} m "
        f"runway, {a.start_distance_m:.0f} m out at {a.ground_speed_mps:.0f} m/s, "
        f"{scenario.imu.grade} IMU at {scenario.imu.rate_hz:.0f} Hz, {sim.camera.width}x"
        f"{sim.camera.height} camera at {scenario.camera.rate_hz:.0f} Hz with rendered images",
        f"log {log_path} ({log_path.stat().st_size / 1e6:.0f} MB): {len(res.log.imu)} IMU samples, "
        f"{len(stamps)} frames; runway lines found in {sum(x is not None for x in lines)}",
        "",
        f"{'':<52} {'RMSE over the final 30 s, m':^29}   {'mean NEES (3 = honest)':^20}",
        f"{'method':<52} {'cross':>9} {'along':>9} {'height':>9}   {'pos':>6} {'vel':>6} {'att':>6}",
    ]
    fixes = vision_fixes(stamps, lines, res.rig, res.runway)
    sel = fixes.times >= final[0]
    if sel.any():
        p_true, _, _ = truth_at(truth, fixes.times[sel])
        out_lines.append(_row("vision only (each frame solved alone)",
                              np.sqrt(np.mean((p_true - fixes.position_w[sel]) ** 2, axis=0)),
                              _fix_nees(fixes, truth)))
    timings = []
    for mode, title in MODES:
        t2 = time.perf_counter()
        if mode == config.filter.mode:
            result, seconds = res.result, res.timings.get("filter_s", 0.0)
        else:
            result = run_filter(res.log.imu, stamps, lines, res.rig, res.runway, None,
                                filter_config(config.filter.replace(mode=mode), res.frames.source))
            seconds = time.perf_counter() - t2
        for label, history in ((title, result.epochs), ("  smoothed", result.smoothed)):
            inside = (history.t >= truth.t[0]) & (history.t <= truth.t[-1])
            h = history_subset(history, inside)
            whole = summarize(h, truth)
            out_lines.append(_row(label, summarize(h, truth, window=final).rmse_position,
                                  (whole.nees_position, whole.nees_velocity, whole.nees_attitude)))
        counts = result.updates.counts()
        used = sum(c.get("accepted", 0) for c in counts.values())
        gated = sum(c.get("gated", 0) for c in counts.values())
        timings.append(f"  {mode}: {used} updates, {gated} gated, {seconds:.2f} s")
    on_processes = f" on {jobs} processes" if jobs > 1 else ""
    out_lines += ["", f"simulate and write the log: {t_sim:.1f} s; process it{on_processes}: "
                  f"{t_proc:.1f} s (detection {_detection_s(res.timings)}, filters:)", *timings, "",
                  f"plots, trajectories and the report: {folder / 'out'}",
                  *_nees_note(sim, scenario)]
    return "\n".join(out_lines)


def main() -> int:
    print(run())
    return 0
