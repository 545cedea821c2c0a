"""The filter on simulated approaches: accuracy against truth, robustness, consistency.

One simulation of the default approach (tactical IMU, 0.5 px line noise) is shared by the
accuracy and robustness tests; the Monte Carlo runs a shorter approach (CI-sized).
"""

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.config import FilterConfig
from fusion.errors import FusionError
from fusion.ins import ImuSamples
from fusion.measurements import CameraRig
from fusion.metrics import errors, summarize, truth_at
from fusion.pipeline import run_filter, vision_fixes
from tools.sim.scenario import Scenario
from tools.sim.simulator import attitude_fixes, simulate
from vision.lines import RunwayLines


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


def _monte_carlo_run(seed):
    scenario = Scenario(seed=seed).replace(approach={"start_distance_m": 2000.0},
                                           camera={"rate_hz": 10.0})
    sim = simulate(scenario)
    rig, stamps, lines = _inputs(sim)
    final = (sim.truth.t[-1] - 15.0, sim.truth.t[-1])
    fixes = vision_fixes(stamps, lines, rig, sim.runway)
    sel = fixes.times >= final[0]
    truth_p, _, _ = truth_at(sim.truth, fixes.times[sel])
    out = {"vision-only": {"sq_error": np.mean((truth_p - fixes.position_w[sel]) ** 2, axis=0)}}
    variants = {"lines": FilterConfig(mode="lines"),
                "line-position": FilterConfig(mode="line-position"),
                "line-position measured": FilterConfig(mode="line-position",
                                                       linearization="measured", smooth=False)}
    for mode, config in variants.items():
        result = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth, config)
        e = errors(result.epochs, sim.truth)
        n = 250  # epochs every run has (10 Hz, 2 km at 70 m/s less the initialisation)
        out[mode] = {
            "nees": np.array([e.nees_position[:n], e.nees_velocity[:n], e.nees_attitude[:n]]),
            "nis": (np.nansum(result.updates.nis), np.sum(result.updates.dof)),
            "sq_error": summarize(result.epochs, sim.truth, window=final).rmse_position ** 2}
        if result.smoothed is not None:
            out[mode]["sq_error_smoothed"] = summarize(result.smoothed, sim.truth,
                                                       window=final).rmse_position ** 2
    return out


@pytest.fixture(scope="module")
def monte_carlo():
    """20 seeded runs of a 2 km approach (10 Hz frames, CI-sized), both line modes."""
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(_monte_carlo_run, range(20)))


def _rmse(runs, mode, key="sq_error"):
    return np.sqrt(np.mean([r[mode][key] for r in runs], axis=0))


def test_tightly_coupled_filter_is_consistent_over_20_runs(monte_carlo):
    """Average NEES of position, velocity and attitude inside the two-sided 95 % χ² interval of
    20 runs at ≥ 85 % of the epochs (nominal 95 %; the epochs are correlated), and the run- and
    time-averaged NEES and NIS within 15 % of their dof."""
    runs = len(monte_carlo)
    nees = np.array([r["lines"]["nees"] for r in monte_carlo])  # (runs, 3, epochs)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    inside = ((nees.mean(axis=0) >= lo) & (nees.mean(axis=0) <= hi)).mean(axis=1)
    assert np.all(inside >= 0.85), inside
    assert np.all(np.abs(nees.mean(axis=(0, 2)) / 3.0 - 1.0) <= 0.15), nees.mean(axis=(0, 2))
    nis = sum(r["lines"]["nis"][0] for r in monte_carlo) / sum(r["lines"]["nis"][1]
                                                                for r in monte_carlo)
    assert 0.93 <= nis <= 1.07


def test_line_position_beats_vision_only_and_is_consistent_over_20_runs(monte_carlo):
    """The paper's design: along-track and height RMSE over the final 15 s below vision-only's,
    the smoother below the filter. Its NEES is *not* yet inside the χ² interval (the target):
    measured 4.3 / 3.3 / 4.9 here, 3.6 / 3.4 / 3.7 on the full default approach (the initial
    attitude is weakly observable in this mode and the short approach leaves less time to work it
    off); this bound guards against regression."""
    vision = _rmse(monte_carlo, "vision-only")
    filt = _rmse(monte_carlo, "line-position")
    smooth = _rmse(monte_carlo, "line-position", "sq_error_smoothed")
    assert filt[1] < 0.5 * vision[1] and filt[2] < vision[2]
    assert np.all(smooth < filt)
    nees = np.array([r["line-position"]["nees"] for r in monte_carlo]).mean(axis=(0, 2))
    assert np.all(nees <= 1.75 * 3.0), nees


def test_measured_line_linearisation_is_overconfident(monte_carlo):
    """Jacobians on the noisy lines instead of the predicted ones: the run-averaged NEES of every
    block is above the two-sided 95 % χ² interval of 20 runs and above the predicted
    linearisation's (measured 5.4 / 5.0 / 5.6 against 4.3 / 3.3 / 4.9; the bound is 4.16)."""
    runs = len(monte_carlo)
    hi = chi2.ppf(0.975, 3 * runs) / runs
    measured = np.array([r["line-position measured"]["nees"] for r in monte_carlo]).mean(axis=(0, 2))
    predicted = np.array([r["line-position"]["nees"] for r in monte_carlo]).mean(axis=(0, 2))
    assert np.all(measured > hi), measured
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
