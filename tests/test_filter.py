"""The filter on simulated approaches: accuracy against truth, robustness, consistency.

One simulation of the default approach (tactical IMU, 0.5 px line noise) is shared by the
accuracy and robustness tests; the Monte Carlo runs a shorter approach (CI-sized).
"""

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.config import FilterConfig
from fusion.error_state import ATT, difference
from fusion.errors import FusionError
from fusion.initialisation import initialise_from_lines, with_external_attitude
from fusion.ins import ImuSamples
from fusion.measurements import CameraRig
from fusion.metrics import errors, summarize, truth_at
from fusion.pipeline import _FilterLoop, build_measurements, run_filter, vision_fixes
from tools.sim.monte_carlo import stratified_scenarios
from tools.sim.observer import with_correlated_errors
from tools.sim.scenario import Scenario
from tools.sim.simulator import attitude_fixes, simulate
from vision.lines import ImageLine, RunwayLines


def _inputs(sim):
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    return rig, np.array([f.stamp for f in sim.frames]), lines


@pytest.fixture(scope="module")
def approach():
    sim = simulate(Scenario(seed=0))
    return sim, *_inputs(sim)


@pytest.fixture(scope="module")
def runs(approach):
    sim, rig, stamps, lines = approach
    return {mode: run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                             FilterConfig(mode=mode)) for mode in ("line-position", "lines")}


def _final(sim, seconds=30.0):
    return (sim.truth.t[-1] - seconds, sim.truth.t[-1])


def test_tightly_coupled_meets_the_accuracy_targets(approach, runs):
    sim = approach[0]
    result = runs["lines"]
    m = summarize(result.epochs, sim.truth, result.updates, _final(sim))
    s = summarize(result.smoothed, sim.truth, window=_final(sim))
    # issue targets 0.3 / 2.5 / 0.35 m; measured 0.029 / 0.78 / 0.075 m (filter)
    assert m.rmse_position[0] <= 0.06 and m.rmse_position[1] <= 1.2 and m.rmse_position[2] <= 0.12
    assert np.all(s.rmse_position < m.rmse_position)
    assert 0.9 <= m.nis / m.nis_dof <= 1.1
    for history in (result.filtered, result.epochs, result.smoothed):
        assert np.all(np.isfinite(history.position_w)) and np.all(np.isfinite(history.std))


def _damaged(sim, lines, rng):
    """10 % of frames with a threshold 25 px off, a 2 s dropout, two degenerate frames."""
    out = list(lines)
    n = len(out)
    wrong = rng.choice(np.arange(60, n), size=n // 10, replace=False)
    for k in wrong:
        if out[k] is not None and out[k].threshold is not None:
            th = out[k].threshold
            out[k] = RunwayLines(out[k].left, out[k].right,
                                 type(th)(th.coeffs - [0.0, 0.0, 25.0], th.cov), out[k].far_end)
    for k in range(400, 440):
        out[k] = None
    for k in (500, 700):
        if out[k] is not None:
            out[k] = RunwayLines(out[k].left, out[k].left, out[k].threshold)
    return out, wrong


@pytest.mark.parametrize("mode", ["line-position", "lines"])
def test_wrong_lines_dropouts_and_an_imu_gap_are_survived(approach, runs, mode):
    sim, rig, stamps, lines = approach
    rng = np.random.default_rng(7)
    bad_lines, wrong = _damaged(sim, lines, rng)
    keep = (sim.imu.t < 30.0) | (sim.imu.t >= 30.5)
    imu = ImuSamples(sim.imu.t[keep], sim.imu.gyro[keep], sim.imu.accel[keep])
    result = run_filter(imu, stamps, bad_lines, rig, sim.runway, sim.earth,
                        FilterConfig(mode=mode))
    for history in (result.filtered, result.epochs, result.smoothed):
        assert np.all(np.isfinite(history.position_w)) and np.all(np.isfinite(history.std))
    log = result.updates
    status = dict(zip(np.round(log.time, 6), log.status, strict=True))
    exposure = np.round(stamps[wrong], 6)
    gated = np.mean([status.get(t) == "gated" for t in exposure if t in status])
    assert gated >= 0.9  # the 25 px threshold errors are caught by the NIS gate
    assert sum(r.startswith("no runway lines") for r in log.reason) >= 40
    # the degenerate frames (left edge given twice) are never used: unavailable with the
    # solver's reason (line-position) or gated on their NIS (lines)
    assert all(status[t] in ("unavailable", "gated") for t in np.round(stamps[[500, 700]], 6))
    m = summarize(result.epochs, sim.truth, window=_final(sim))
    clean = summarize(runs[mode].epochs, sim.truth, window=_final(sim))
    # recovered: the final 30 s within 25 % (and 10 cm) of the undamaged run's
    assert np.all(m.rmse_position <= 1.25 * clean.rmse_position + 0.1)


@pytest.mark.parametrize("mode", ["line-position", "lines"])
def test_a_start_on_a_false_runway_is_abandoned(approach, runs, mode):
    """The first 3 s of frames see a false runway: a structure three times the runway's size,
    fixed on the ground (two roads converging like its edges, a field boundary across them), so
    its lines are consistent from frame to frame but solve to a pose 1/3 of the way to it, moving
    at a third of the speed; the real runway follows. The start comes from the false frames; the
    IMU disagrees with their motion and gates them, then gates the real ones: the filter starts
    again from those, and the final 30 s are as accurate as the clean run's. Without the restart
    the filter never recovers."""
    from tools.sim.observer import observe
    from vision.runway import Runway

    sim, rig, stamps, lines = approach
    false = Runway.from_corners(3.0 * sim.runway.corners_w)
    rng = np.random.default_rng(11)
    damaged = list(lines)
    for k, f in enumerate(sim.frames):
        if f.exposure_time - sim.frames[0].exposure_time < 3.0:
            damaged[k] = observe(sim.camera, false, f.R_cw, f.position_w,
                                 sim.scenario.camera.pixel_noise_px, rng, clip_to_image=True).lines
    config = FilterConfig(mode=mode)
    result = run_filter(sim.imu, stamps, damaged, rig, sim.runway, sim.earth, config)
    assert result.restarts and result.restarts[-1] >= sim.frames[0].exposure_time + 3.0
    assert result.restarts[-1] <= sim.frames[0].exposure_time + 5.0
    m = summarize(result.epochs, sim.truth, window=_final(sim))
    clean = summarize(runs[mode].epochs, sim.truth, window=_final(sim))
    assert np.all(m.rmse_position <= 1.25 * clean.rmse_position + 0.1)
    stuck = run_filter(sim.imu, stamps, damaged, rig, sim.runway, sim.earth,
                       config.replace(restart_after_s=0.0, smooth=False))
    assert not stuck.restarts
    assert np.max(summarize(stuck.epochs, sim.truth, window=_final(sim)).rmse_position) > 100.0


def _relabelled(lines, own: float, for_filter: float | None):
    """Each line with its covariance times ``own`` as its frame's and times ``for_filter`` as
    the filter's (None: none)."""
    def line(v):
        if v is None:
            return None
        return ImageLine(v.coeffs, v.cov * own, None if for_filter is None else v.cov * for_filter)
    return [None if obs is None else RunwayLines(line(obs.left), line(obs.right),
                                                 line(obs.threshold), line(obs.far_end))
            for obs in lines]


def test_the_filter_takes_the_covariance_meant_for_a_filter(approach, runs):
    """A detected line states its frame's error (``cov``) and the covariance a filter taking
    frames as independent is to use (``filter_cov``): ``run_filter`` takes the latter. The
    simulated lines with a tenth of their covariance as the frame's and the whole as the
    filter's give the filter of the lines as they are, to the bit; with the tenth alone the
    filter is another, and refuses most frames."""
    sim, rig, stamps, lines = approach
    relabelled = run_filter(sim.imu, stamps, _relabelled(lines, 0.1, 1.0), rig, sim.runway,
                            sim.earth, FilterConfig(mode="lines"))
    np.testing.assert_array_equal(relabelled.filtered.position_w, runs["lines"].filtered.position_w)
    np.testing.assert_array_equal(relabelled.filtered.std, runs["lines"].filtered.std)
    narrow = run_filter(sim.imu, stamps, _relabelled(lines, 0.1, None), rig, sim.runway,
                        sim.earth, FilterConfig(mode="lines"))
    # the lines' σ a third of theirs: the gate refuses most frames (measured: 1,122 accepted;
    # 4, and 850 gated, with the tenth)
    assert narrow.updates.status.count("accepted") < 0.5 * relabelled.updates.status.count("accepted")


@pytest.mark.parametrize("config", [FilterConfig(smooth=False),
                                    FilterConfig(line_bias_sigma=0.7, line_bias_time_s=3.0)],
                         ids=["plain", "line errors as states, transition matrices"])
def test_compiled_loop_equals_the_generic_loop(approach, config):
    """The paper's design runs a compiled loop (``fusion._filter_loop``); every other mode the
    generic one through the measurement interface. On damaged input that takes every branch
    (wrong lines gated, frames without lines, degenerate frames, an IMU gap, edges-only frames at
    the end) both give the same numbers and the same log, with the lines' correlated errors as
    states too (``fusion.line_bias``: the compiled loop's own decay and columns)."""
    sim, rig, stamps, lines = approach
    bad_lines, _ = _damaged(sim, lines, np.random.default_rng(7))
    keep = (sim.imu.t < 30.0) | (sim.imu.t >= 30.5)
    imu = ImuSamples(sim.imu.t[keep], sim.imu.gyro[keep], sim.imu.accel[keep])
    noise = config.noise()
    initial = initialise_from_lines(stamps, bad_lines, imu, rig, sim.runway, sim.earth, noise)
    frames = np.arange(len(bad_lines)) >= initial.first_frame
    loops = [_FilterLoop(imu, build_measurements(config, stamps, bad_lines, rig, sim.runway, None),
                         sim.earth, config, noise, initial, frames, compiled=c).run()
             for c in (True, False)]
    fast, generic = loops
    assert fast.compiled and not generic.compiled
    assert fast.gaps == generic.gaps == 1
    assert fast.status == generic.status and fast.reason == generic.reason
    assert {"accepted", "gated", "unavailable"} <= set(fast.status)
    assert np.sum(fast.dof == 2) > 0  # edges-only frames
    # the same arithmetic; with the line errors numpy's and the loop's sums of H_b b̂ round
    # differently (measured: 2.5e-9 relative at most after 1,100 frames)
    # relative: the covariances' entries go down to 1e-10 and below
    rtol, atol = (1e-12, 1e-12) if config.line_bias is None else (1e-7, 1e-14)
    for name in ("epoch_x", "epoch_P", "pred_x", "pred_P", "Phi", "nis", "log_det_S", "correction",
                 "dof"):
        np.testing.assert_allclose(getattr(fast, name), getattr(generic, name), rtol=rtol,
                                   atol=atol, err_msg=name)
    for name in ("pos", "vel", "quat", "p_diag", "b_a", "b_g"):
        np.testing.assert_allclose(getattr(fast.grid, name), getattr(generic.grid, name),
                                   rtol=rtol, atol=atol, err_msg=name)
    for a, b in zip(fast.innovation, generic.innovation, strict=True):
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol)


def _accepted_nis(log):
    """Sum of the accepted updates' NIS and of their degrees of freedom (the gate's 0.01 % tail
    left out)."""
    accepted = np.array(log.status) == "accepted"
    return float(np.sum(log.nis[accepted])), int(np.sum(log.dof[accepted]))


#: σ (in each line's σ) and correlation time (s) of the correlated line errors of the Monte Carlo
CORRELATED = (0.7, 5.0)


def _monte_carlo_run(scenario):
    sim = simulate(scenario)
    rig, stamps, lines = _inputs(sim)
    final = (sim.truth.t[-1] - 15.0, sim.truth.t[-1])
    fixes = vision_fixes(stamps, lines, rig, sim.runway)
    sel = fixes.times >= final[0]
    truth_p, _, _ = truth_at(sim.truth, fixes.times[sel])
    out = {"vision-only": {"sq_error": np.mean((truth_p - fixes.position_w[sel]) ** 2, axis=0)}}
    variants = {"lines": FilterConfig(mode="lines"),
                "line-position": FilterConfig(mode="line-position"),
                # a diagnostic of overconfidence: restarts would hide it
                "line-position measured": FilterConfig(mode="line-position",
                                                       linearization="measured", smooth=False,
                                                       restart_after_s=0.0)}
    variants["ins-attitude"] = FilterConfig(mode="ins-attitude")
    variants["lines, time offset"] = FilterConfig(mode="lines", estimate_time_offset=True,
                                                  smooth=False)
    # lines whose errors are also correlated in time (fusion.line_bias's model), as detected
    # lines' are: ignored, and estimated as states
    correlated = with_correlated_errors(lines, stamps, *CORRELATED,
                                        np.random.default_rng([scenario.seed, 29]))
    variants["lines, correlated errors ignored"] = FilterConfig(mode="lines", smooth=False)
    variants["lines, correlated errors estimated"] = FilterConfig(
        mode="lines", line_bias_sigma=CORRELATED[0], line_bias_time_s=CORRELATED[1],
        smooth=False)
    attitude = attitude_fixes(sim)
    for mode, config in variants.items():
        result = run_filter(sim.imu, stamps, correlated if "correlated" in mode else lines, rig,
                            sim.runway, sim.earth, config,
                            attitude=attitude if mode == "ins-attitude" else None)
        e = errors(result.epochs, sim.truth)
        n = 250  # epochs every run has (10 Hz, 2 km at 70 m/s less the initialisation)
        out[mode] = {
            "nees": np.array([e.nees_position[:n], e.nees_velocity[:n], e.nees_attitude[:n]]),
            "nis": _accepted_nis(result.updates),
            "sq_error": summarize(result.epochs, sim.truth, window=final).rmse_position ** 2}
        if result.epochs.time_offset is not None:  # the truth is 0
            out[mode]["time_offset_z"] = result.epochs.time_offset[-1] / result.epochs.std[-1, 15]
        if result.smoothed is not None:
            out[mode]["sq_error_smoothed"] = summarize(result.smoothed, sim.truth,
                                                       window=final).rmse_position ** 2
    return out


@pytest.fixture(scope="module")
def monte_carlo():
    """20 seeded runs of a 2 km approach (10 Hz frames, CI-sized), both line modes; the turn-on
    biases stratified over the runs (``tools.sim.monte_carlo``: each run's draw is still the
    grade's normal)."""
    base = Scenario().replace(approach={"start_distance_m": 2000.0}, camera={"rate_hz": 10.0})
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(_monte_carlo_run, stratified_scenarios(base, 20)))


def _rmse(runs, mode, key="sq_error"):
    return np.sqrt(np.mean([r[mode][key] for r in runs], axis=0))


def _nees_blocks(monte_carlo, mode):
    """(runs, 3, epochs) NEES of position, velocity, attitude and the χ² interval of the mean."""
    nees = np.array([r[mode]["nees"] for r in monte_carlo])
    runs = len(monte_carlo)
    return nees, *(chi2.ppf([0.025, 0.975], 3 * runs) / runs)


def _nis_inside_interval(monte_carlo, mode):
    """Run- and time-averaged NIS per degree of freedom, and whether it lies inside the two-sided
    95 % χ² interval of all the updates' degrees of freedom (innovations are white when the
    filter is consistent, so they add up)."""
    total = sum(r[mode]["nis"][0] for r in monte_carlo)
    dof = sum(r[mode]["nis"][1] for r in monte_carlo)
    lo, hi = chi2.ppf([0.025, 0.975], dof)
    return total / dof, lo <= total <= hi


def test_tightly_coupled_filter_is_consistent_over_20_runs(monte_carlo):
    """Average NEES of position, velocity and attitude inside the two-sided 95 % χ² interval of
    20 runs at ≥ 85 % of the epochs (nominal 95 %; the epochs are correlated), the run- and
    time-averaged NEES within 15 % of its dof (measured 2.64 / 2.84 / 2.71), the NIS inside its
    χ² interval (0.999 per dof in [0.987, 1.013])."""
    nees, lo, hi = _nees_blocks(monte_carlo, "lines")
    inside = ((nees.mean(axis=0) >= lo) & (nees.mean(axis=0) <= hi)).mean(axis=1)
    assert np.all(inside >= 0.85), inside
    assert np.all(np.abs(nees.mean(axis=(0, 2)) / 3.0 - 1.0) <= 0.15), nees.mean(axis=(0, 2))
    nis, inside = _nis_inside_interval(monte_carlo, "lines")
    assert inside, nis


def test_line_position_beats_vision_only_and_is_consistent_over_20_runs(monte_carlo):
    """The paper's design: along-track and height RMSE over the final 15 s below vision-only's,
    the smoother below the filter; run- and time-averaged NEES of every block inside the
    two-sided 95 % χ² interval of 20 runs (measured 3.49 / 3.09 / 3.15 in [2.02, 4.17]), the
    per-epoch mean inside it at ≥ 80 % of the epochs (measured 82-93 %), the NIS inside its χ²
    interval (measured 1.004 per dof in [0.978, 1.022])."""
    vision = _rmse(monte_carlo, "vision-only")
    filt = _rmse(monte_carlo, "line-position")
    smooth = _rmse(monte_carlo, "line-position", "sq_error_smoothed")
    assert filt[1] < 0.5 * vision[1] and filt[2] < vision[2]
    assert np.all(smooth < filt)
    nees, lo, hi = _nees_blocks(monte_carlo, "line-position")
    average = nees.mean(axis=(0, 2))
    assert np.all((average >= lo) & (average <= hi)), average
    inside = ((nees.mean(axis=0) >= lo) & (nees.mean(axis=0) <= hi)).mean(axis=1)
    assert np.all(inside >= 0.8), inside
    nis, inside = _nis_inside_interval(monte_carlo, "line-position")
    assert inside, nis


def test_external_attitude_mode_is_consistent_over_20_runs(monte_carlo):
    """``ins-attitude`` (line-position plus a 10 Hz, 0.2 mrad attitude): run- and time-averaged
    NEES of every block inside the two-sided 95 % χ² interval of 20 runs (measured
    3.39 / 3.05 / 3.03, the start fused with the external attitude), the NIS of its line-position
    and attitude updates inside theirs (1.003 per dof in [0.985, 1.015])."""
    nees, lo, hi = _nees_blocks(monte_carlo, "ins-attitude")
    average = nees.mean(axis=(0, 2))
    assert np.all((average >= lo) & (average <= hi)), average
    nis, inside = _nis_inside_interval(monte_carlo, "ins-attitude")
    assert inside, nis


def test_time_offset_state_is_consistent_over_20_runs(monte_carlo):
    """``lines`` with the camera-IMU time offset estimated (truth 0, prior 20 ms): NEES of every
    block inside the 20-run χ² interval, NIS inside its own, and the final offset's normalised
    error² summed over the runs inside the χ²₂₀ interval (the offset's σ tells the truth).
    Measured: NEES 2.62 / 2.85 / 2.70, NIS 0.999 per dof, Σz² 11.1 in [9.6, 34.2]."""
    nees, lo, hi = _nees_blocks(monte_carlo, "lines, time offset")
    average = nees.mean(axis=(0, 2))
    assert np.all((average >= lo) & (average <= hi)), average
    nis, inside = _nis_inside_interval(monte_carlo, "lines, time offset")
    assert inside, nis
    z2 = np.array([r["lines, time offset"]["time_offset_z"] for r in monte_carlo]) ** 2
    runs = len(z2)
    assert chi2.ppf(0.025, runs) <= z2.sum() <= chi2.ppf(0.975, runs), z2


@pytest.mark.parametrize("mode", ["lines", "line-position"])
def test_a_30_ms_camera_latency_is_estimated(mode):
    """A camera stamped 30 ms after its exposure, the filter told nothing of it: the estimated
    offset within 3σ of -30 ms with σ below 0.3 ms at the end, and the final 15 s as accurate as
    with the latency known (within 20 %, and 5 cm). Without the estimate the run is lost.
    Measured: -29.88 ± 0.07 ms (lines), -29.86 ± 0.10 ms (line-position); RMSE equal to the
    known latency's to 1 cm; attitude NEES 2.2 against 199 (lines) and 1.9 against 28 ignored."""
    scenario = Scenario(seed=3).replace(approach={"start_distance_m": 2000.0},
                                        camera={"rate_hz": 10.0, "latency_s": 0.03})
    sim = simulate(scenario)
    rig, stamps, lines = _inputs(sim)
    final = (sim.truth.t[-1] - 15.0, sim.truth.t[-1])

    def run(**changes):
        config = FilterConfig(mode=mode, smooth=False, **changes)
        return run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth, config)

    estimated = run(estimate_time_offset=True)
    offset, sigma = estimated.epochs.time_offset[-1], estimated.epochs.std[-1, 15]
    assert abs(offset + 0.03) <= 3 * sigma and sigma < 3e-4, (offset, sigma)
    known = summarize(run(latency_s=0.03).epochs, sim.truth, window=final)
    ours = summarize(estimated.epochs, sim.truth, window=final)
    assert np.all(ours.rmse_position <= 1.2 * known.rmse_position + 0.05), (ours.rmse_position,
                                                                            known.rmse_position)
    ignored = summarize(run().epochs, sim.truth)
    assert ignored.nees_attitude > 10 * summarize(estimated.epochs, sim.truth).nees_attitude


def test_correlated_line_errors_estimated_keep_the_filter_honest(monte_carlo):
    """Lines with errors correlated over 5 s on top of their white ones (σ 0.7 of the line's
    own, ``tools.sim.observer.with_correlated_errors``): taken as white the filter is
    overconfident, its run- and time-averaged NEES far above the χ² interval of 20 runs; with
    the errors as states (``fusion.line_bias``) every block is inside it.
    Measured: ignored 33.8 / 18.9 / 36.8, estimated 3.22 / 2.87 / 2.93 (NIS 1.006 per dof);
    without the start correlated with the states (the window's solves share the errors) 5.1 /
    4.8 / 6.2."""
    ignored, lo, hi = _nees_blocks(monte_carlo, "lines, correlated errors ignored")
    estimated, _, _ = _nees_blocks(monte_carlo, "lines, correlated errors estimated")
    assert np.all(ignored.mean(axis=(0, 2)) > hi), ignored.mean(axis=(0, 2))
    average = estimated.mean(axis=(0, 2))
    assert np.all((average >= lo) & (average <= hi)), (average, lo, hi)
    assert _nis_inside_interval(monte_carlo, "lines, correlated errors estimated")[1]


def test_measured_line_linearisation_is_overconfident(monte_carlo):
    """Jacobians on the noisy lines instead of the predicted ones: the run-averaged NEES of
    position and velocity above the two-sided 95 % χ² interval of 20 runs, and every block above
    the predicted linearisation's (measured 4.64 / 4.93 / 3.87 against 3.49 / 3.09 / 3.15; the
    bound is 4.16)."""
    measured, _, hi = _nees_blocks(monte_carlo, "line-position measured")
    predicted, _, _ = _nees_blocks(monte_carlo, "line-position")
    measured, predicted = measured.mean(axis=(0, 2)), predicted.mean(axis=(0, 2))
    assert np.all(measured[:2] > hi), measured
    assert np.all(measured > predicted), (measured, predicted)


def test_smoother_beats_filter_in_tightly_coupled_mode_over_20_runs(monte_carlo):
    assert np.all(_rmse(monte_carlo, "lines", "sq_error_smoothed") < _rmse(monte_carlo, "lines"))


def test_external_attitude_mode_is_consistent_and_pins_the_attitude(approach, runs):
    """``ins-attitude``: line-position plus a 10 Hz, 0.2 mrad attitude (an aircraft INS)."""
    sim, rig, stamps, lines = approach
    result = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                        FilterConfig(mode="ins-attitude"), attitude=attitude_fixes(sim))
    counts = result.updates.counts()
    assert counts["attitude"]["accepted"] >= 0.99 * sum(counts["attitude"].values())
    m = summarize(result.epochs, sim.truth, window=_final(sim))
    loose = summarize(runs["line-position"].epochs, sim.truth, window=_final(sim))
    # measured: attitude RMSE 0.040 / 0.035 / 0.028 mrad against line-position's 0.31 / 1.9 / 2.2,
    # cross-track 0.025 m against 2.1 m; NEES 2.8 / 2.8 / 2.5 (position, velocity, attitude)
    assert np.all(m.rmse_attitude < 0.06e-3) and np.all(m.rmse_attitude < 0.2 * loose.rmse_attitude)
    assert np.all(m.rmse_position <= 1.01 * loose.rmse_position) and m.rmse_position[0] < 0.05
    whole = summarize(result.epochs, sim.truth)
    assert max(whole.nees_position, whole.nees_velocity, whole.nees_attitude) < 3.6


def test_ins_attitude_mode_without_an_attitude_series_says_so(approach):
    sim, rig, stamps, lines = approach
    with pytest.raises(FusionError, match="needs an external attitude"):
        run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                   FilterConfig(mode="ins-attitude"))


def _start_errors(seed):
    """Normalised errors of the vision start and of the start fused with a 0.2 mrad external
    attitude, at 3.5 km (where the image attitude is worst)."""
    sim = simulate(Scenario(seed=seed).replace(approach={"start_distance_m": 3500.0,
                                                         "duration_s": 3.0}))
    rig, stamps, lines = _inputs(sim)
    vision = initialise_from_lines(stamps, lines, sim.imu, rig, sim.runway, sim.earth,
                                   FilterConfig().noise())
    attitude = attitude_fixes(sim)
    fused = with_external_attitude(vision, attitude.times, attitude.quaternions,
                                   attitude.covariances)
    out = []
    for start in (vision, fused):
        p, v, C = truth_at(sim.truth, np.array([start.state.time]))
        truth = np.concatenate([p[0], v[0], C[0].as_quat(), np.zeros(6)])
        e = difference(truth, start.state.vector())[:9]
        out.append((e, start.covariance[:9, :9]))
    return out


def _start_attitude(sim, rig, stamps, lines, inflate=True):
    """The vision start's attitude NEES (3 dof) and its full covariance."""
    start = initialise_from_lines(stamps, lines, sim.imu, rig, sim.runway, sim.earth,
                                  FilterConfig().noise(), inflate_by_scatter=inflate)
    p, v, C = truth_at(sim.truth, np.array([start.state.time]))
    truth = np.concatenate([p[0], v[0], C[0].as_quat(), np.zeros(6)])
    e = difference(truth, start.state.vector())[ATT]
    return float(e @ np.linalg.solve(start.covariance[ATT, ATT], e)), start.covariance


def test_a_start_from_overconfident_lines_is_widened_by_their_scatter():
    """The window fit's attitude residuals tell how far the fixes' attitudes scatter against
    their covariance. 4 seeds at 3.5 km: with the simulated lines' own (true) covariance the
    start is not widened (χ² / dof 0.9-1.0, inside the 99 % quantile); the same lines stating
    a ninth of it widen the start's attitude by about 9, back to the honest start's: its
    3-dof NEES summed over the seeds is the honest start's (measured 27.2 against 24.8; 223
    without the widening). The position is left as stated: the restarts judge a window whose
    positions do not fit the IMU's motion."""
    honest, widened, narrow = [], [], []
    for seed in range(4):
        sim = simulate(Scenario(seed=seed).replace(approach={"start_distance_m": 3500.0,
                                                             "duration_s": 3.0}))
        rig, stamps, lines = _inputs(sim)
        told = [None if obs is None else RunwayLines(
            *(None if line is None else type(line)(line.coeffs, line.cov / 9.0)
              for line in (obs.left, obs.right, obs.threshold))) for obs in lines]
        nees, P = _start_attitude(sim, rig, stamps, lines)
        honest.append(nees)
        _, P_plain = _start_attitude(sim, rig, stamps, lines, inflate=False)
        np.testing.assert_allclose(P, P_plain)  # honest fixes: not widened
        nees_told, P_told = _start_attitude(sim, rig, stamps, told)
        ratio = np.diag(P_told[ATT, ATT]) / np.diag(P[ATT, ATT])
        assert np.all((0.6 < ratio) & (ratio < 1.6)), ratio
        widened.append(nees_told)
        narrow.append(_start_attitude(sim, rig, stamps, told, inflate=False)[0])
    assert sum(widened) <= 1.25 * sum(honest), (widened, honest)
    assert sum(narrow) > 5 * sum(honest), (narrow, honest)


def test_a_start_fused_with_the_external_attitude_is_honest_and_pins_the_attitude():
    """8 seeds at 3.5 km: the fused start's attitude error is the external attitude's (RMS below
    0.3 mrad, under a tenth of the image's) and its 9-dof NEES summed over the seeds inside the
    two-sided 95 % χ²₇₂ interval [50.4, 97.4], as the vision start's is. Measured: RMS 0.15 against
    4.3 mrad; NEES 79.2 and 87.9."""
    with ProcessPoolExecutor(max_workers=2) as pool:
        rows = list(pool.map(_start_errors, range(8)))
    for which in (0, 1):
        nees = sum(e @ np.linalg.solve(P, e) for e, P in (r[which] for r in rows))
        assert chi2.ppf(0.025, 72) <= nees <= chi2.ppf(0.975, 72), (which, nees)
    rms = [np.sqrt(np.mean([r[which][0][6:9] ** 2 for r in rows])) for which in (0, 1)]
    assert rms[1] < 0.3e-3 and rms[1] < 0.1 * rms[0], rms
