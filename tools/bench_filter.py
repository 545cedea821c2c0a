"""Filter benchmark: accuracy, consistency and throughput on simulated default approaches.

* ``python -m tools.bench_filter accuracy [--seeds N] [--grade tactical]``: per method
  (vision-only, each filter mode, each smoothed) the RMSE over the final 30 s (cross-track,
  along-track, height) and the mean NEES of position / velocity / attitude over the run, averaged
  over seeds, and the filter's throughput in IMU samples per second (propagation, every update
  and the smoother).
* ``python -m tools.bench_filter diagnose [--seeds N]``: the line-position mode's NEES under
  ablations that isolate where its covariance goes wrong (the IMU's error terms, the initial
  attitude prior).
* ``python -m tools.bench_filter initialisation [--seeds N]``: how honest the vision
  initialisation is: mean NEES of its position, velocity and attitude against the truth at the
  start epoch, and the mean normalised attitude error per axis (0 when unbiased).
* The Monte Carlo commands stratify the runs' turn-on biases (``tools.sim.monte_carlo``; each
  run's draw is still the grade's normal); ``--plain-draws`` takes them from each seed instead.
* ``python -m tools.bench_filter detected [--seeds N] [--first-seed K]``: the default approach
  of seeds K..K+N-1 (0..N-1 by default) rendered, written as a log without lines and
  processed as ``runway-nav process`` does (detection in one pass guided by the running
  filter, or as ``--process-config F`` sets it: with ``single_pass = false`` the first pass
  and the guided second pass); on those detected lines, the paper's design and the ``lines``
  mode, each taking the lines' errors as white and estimating their correlated part
  (:data:`vision.detect.CORRELATED_ERRORS`, or the ``[filter]`` ``line_bias_sigma`` and
  ``line_bias_time_s`` of ``--process-config F`` where it sets them), filtered and smoothed:
  the RMSE over the final 30 s (``--window S``: S), the mean NEES and the restarts
  (``FilterConfig.restart_after_s``);
  ``--sigmas 0.05 0.2`` adds the paper's design with those ``line_bias_sigma`` on every
  component, ``--start-scales 4 16`` both modes (correlated errors estimated) with their start's
  covariance scaled so (``FilterConfig.init_covariance_scale``); ``--acquisition-range M``
  lets the first pass acquire out to M metres (``ProcessConfig.acquisition_range_m``). Lines
  that begin nearer leave the far part of the final 30 s without epochs, where the errors are
  largest: compare such runs over a window all of them cover (``--window 20``).
* ``python -m tools.bench_filter correlated [--seeds N]``: the simulated detector's lines with
  errors correlated exactly as :mod:`fusion.line_bias` models them (σ 0.7, τ 5 s) added; each
  mode taking them as white and estimating them: RMSE over the final 30 s (filter, smoother)
  and the mean NEES.
* ``python -m tools.bench_filter speed``: IMU samples per second of the filter on the default
  approach, in one run with two peers fed the same IMU samples and the same 20 Hz vision
  position fixes: a straightforward filterpy-hosted loop (``KalmanFilter.predict`` per sample on
  the same error model, the same measurement code at the frames) and smsfusion's ``AidedINS``
  (its per-sample ``update`` with position aiding, warm start, bias estimation on) where it is
  installed (``make bench-filter`` installs it in the benchmark environment, never in the
  product's).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from numpy.typing import NDArray

from fusion.config import FilterConfig
from fusion.error_state import ImuNoise, NominalState, inject
from fusion.imu_model import corrupt, preset
from fusion.initialisation import Initialisation, bias_covariance
from fusion.measurements import CameraRig
from fusion.metrics import errors, summarize, truth_at
from fusion.pipeline import run_filter, vision_fixes
from tools.sim.monte_carlo import stratified_scenarios
from tools.sim.scenario import RENDER_PRESETS, Scenario
from tools.sim.simulator import attitude_fixes, simulate

MODES = ("line-position", "lines", "ins-attitude")


def scenarios(seeds: int, plain: bool = False) -> list[Scenario]:
    """The Monte Carlo's default approaches: seeds 0..N-1 with the turn-on biases stratified
    over the runs (``tools.sim.monte_carlo``), or drawn from each seed (``plain``)."""
    if plain:
        return [Scenario(seed=k) for k in range(seeds)]
    return stratified_scenarios(Scenario(), seeds)


def _one(args: tuple[Scenario, str]) -> dict[str, tuple]:
    scenario, grade = args
    sim = simulate(scenario.replace(imu={"grade": grade}))
    rig, stamps, lines = _inputs(sim)
    final = (sim.truth.t[-1] - 30.0, sim.truth.t[-1])
    attitude = attitude_fixes(sim)  # 10 Hz, 0.2 mrad: an aircraft INS
    out: dict[str, tuple] = {}
    fixes = vision_fixes(stamps, lines, rig, sim.runway)
    sel = fixes.times >= final[0]
    truth_p, _, _ = truth_at(sim.truth, fixes.times[sel])
    out["vision-only"] = (np.sqrt(np.mean((truth_p - fixes.position_w[sel]) ** 2, axis=0)),
                          (np.nan,) * 3, np.nan)
    for mode in MODES:
        started = time.perf_counter()
        result = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                            FilterConfig(mode=mode, imu_grade=grade), attitude=attitude)
        rate = len(result.filtered) / (time.perf_counter() - started)
        for name, history in ((mode, result.epochs), (f"{mode} smoothed", result.smoothed)):
            whole = summarize(history, sim.truth)
            out[name] = (summarize(history, sim.truth, window=final).rmse_position,
                         (whole.nees_position, whole.nees_velocity, whole.nees_attitude), rate)
    return out


#: ablations of the line-position diagnosis: IMU error terms switched off, initial attitude σ
ABLATIONS = {
    "tactical IMU, vision initialisation": ({}, None),
    "tactical IMU, prior 1 mrad": ({}, 1e-3),
    "tactical IMU, prior 0.1 mrad": ({}, 1e-4),
    "no accelerometer bias, prior 1 mrad": ({"accel_turn_on_bias": 0.0,
                                             "accel_bias_instability": 0.0}, 1e-3),
    "accelerometer turn-on bias only, prior 1 mrad": (
        {"gyro_arw": 0.0, "gyro_bias_instability": 0.0, "gyro_turn_on_bias": 0.0,
         "accel_vrw": 0.0, "accel_bias_instability": 0.0}, 1e-3),
    "ideal IMU (filter told so), prior 1 mrad": (
        {name: 0.0 for name in ("gyro_arw", "gyro_bias_instability", "gyro_turn_on_bias",
                                "accel_vrw", "accel_bias_instability", "accel_turn_on_bias")},
        1e-3),
}


def _diagnose_one(args: tuple[Scenario, str]) -> tuple[float, float, float]:
    scenario, name = args
    seed = scenario.seed
    changes, attitude_sigma = ABLATIONS[name]
    sim = simulate(scenario)
    grade = dataclasses.replace(preset("tactical"), **changes)
    imu, _ = corrupt(sim.imu_ideal, grade, np.random.default_rng([seed, 11]),
                     (scenario.imu.gyro_turn_on_sigmas or None,
                      scenario.imu.accel_turn_on_sigmas or None))
    noise = ImuNoise.from_grade(grade)
    # a filter told that a term is absent still needs a positive variance
    noise = dataclasses.replace(noise, **{k: max(v, 1e-12) for k, v in
                                          dataclasses.asdict(noise).items()})
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    stamps = np.array([f.stamp for f in sim.frames])
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    initial = None
    if attitude_sigma is not None:
        # start at frame 20 from the truth moved by a draw of the prior (a consistent start)
        k = 20
        i = int(np.argmin(np.abs(sim.truth.t - sim.frames[k].exposure_time)))
        P = bias_covariance(noise)
        P[:9, :9] = np.diag([10.0**2, 50.0**2, 10.0**2] + [2.0**2] * 3 + [attitude_sigma**2] * 3)
        error = np.random.default_rng([seed, 12]).multivariate_normal(np.zeros(15), P)
        error[9:] = 0.0  # the biases' errors are the IMU's own draw
        truth = np.concatenate([sim.truth.position_w[i], sim.truth.velocity_w[i],
                                sim.truth.quaternion[i], np.zeros(6)])
        initial = Initialisation(NominalState.from_vector(sim.truth.t[i], inject(truth, -error)),
                                 P, k + 1)
    result = run_filter(imu, stamps, lines, rig, sim.runway, sim.earth,
                        FilterConfig(imu_noise=noise, smooth=False), initial=initial)
    e = errors(result.epochs, sim.truth)
    return (float(np.mean(e.nees_position)), float(np.mean(e.nees_velocity)),
            float(np.mean(e.nees_attitude)))


def diagnose(seeds: int, plain: bool = False) -> None:
    print(f"line-position mode, {seeds} seeds of the default approach; mean NEES (3 when "
          "consistent)\n")
    runs = scenarios(seeds, plain)
    print("| case | NEES pos | NEES vel | NEES att |")
    print("|---|---|---|---|")
    with ProcessPoolExecutor(max_workers=2) as pool:
        for name in ABLATIONS:
            nees = np.mean(list(pool.map(_diagnose_one, [(s, name) for s in runs])),
                           axis=0)
            print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in nees) + " |")


def _initialisation_one(scenario: Scenario) -> NDArray:
    from fusion.initialisation import initialise_from_lines

    sim = simulate(scenario)
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    stamps = np.array([f.stamp for f in sim.frames])
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    start = initialise_from_lines(stamps, lines, sim.imu, rig, sim.runway, sim.earth,
                                  FilterConfig().noise())
    p, v, C = truth_at(sim.truth, np.array([start.state.time]))
    e = np.concatenate([p[0] - start.state.position_w, v[0] - start.state.velocity_w,
                        (C[0] * start.state.rotation.inv()).as_rotvec()])
    P = start.covariance[:9, :9]
    nees = [e[b] @ np.linalg.solve(P[b, b], e[b]) for b in (slice(0, 3), slice(3, 6), slice(6, 9))]
    return np.array([*nees, *(e[6:9] / np.sqrt(np.diag(P)[6:9]))])


def initialisation(seeds: int, plain: bool = False) -> None:
    with ProcessPoolExecutor(max_workers=2) as pool:
        rows = np.array(list(pool.map(_initialisation_one, scenarios(seeds, plain))))
    print(f"vision initialisation of the default approach (4 km), {seeds} seeds\n")
    print("| NEES pos | NEES vel | NEES att | mean z att x | mean z att y | mean z att z |")
    print("|---|---|---|---|---|---|")
    print("| " + " | ".join(f"{v:.2f}" for v in rows.mean(axis=0)) + " |")


def accuracy(seeds: int, grade: str, plain: bool = False) -> None:
    with ProcessPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(_one, [(s, grade) for s in scenarios(seeds, plain)]))
    print(f"{grade} IMU, {seeds} seeds; RMSE over the final 30 s, NEES over the run "
          "(3 when consistent)\n")
    print("| method | cross-track m | along-track m | height m | NEES pos | NEES vel | NEES att "
          "| IMU samples/s |")
    print("|---|---|---|---|---|---|---|---|")
    for name in runs[0]:
        rmse = np.sqrt(np.mean([r[name][0] ** 2 for r in runs], axis=0))
        nees = np.mean([r[name][1] for r in runs], axis=0)
        rate = np.mean([r[name][2] for r in runs])
        cells = [f"{v:.3g}" for v in rmse] + [("-" if np.isnan(v) else f"{v:.2f}") for v in nees]
        speed = "-" if np.isnan(rate) else f"{rate:,.0f}"
        print(f"| {name} | " + " | ".join(cells) + f" | {speed} |")


def _inputs(sim) -> tuple[CameraRig, NDArray, list]:
    """The camera rig, frame stamps and the simulated detector's lines of a simulation."""
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    stamps = np.array([f.stamp for f in sim.frames])
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    return rig, stamps, lines


def _speed_inputs():
    sim = simulate(Scenario(seed=0))
    return (sim, *_inputs(sim))


def _time_ours(sim, rig, stamps, lines, smooth: bool = False, mode: str = "line-position"
               ) -> tuple[float, int]:
    """The filter loop alone (best of 3); with ``smooth`` it also accumulates the transition
    matrices that the smoother needs (the smoother itself is not timed)."""
    config = FilterConfig(smooth=smooth, mode=mode)
    run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth, config)  # compile, warm up
    runs = [run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth, config)
            for _ in range(3)]
    return min(r.timings["filter_s"] for r in runs), len(runs[0].filtered)


def _time_filterpy(sim, rig, stamps, lines, start) -> tuple[float, int]:
    """The same error model and measurement hosted by filterpy, one predict per IMU sample."""
    from filterpy.kalman import KalmanFilter

    from fusion import _integrate
    from fusion.error_state import ATT, error_dynamics, reset_jacobian
    from fusion.measurements import LinePosition, MeasurementUnavailable

    noise = FilterConfig().noise()
    kf = KalmanFilter(dim_x=15, dim_z=3)
    kf.P = start.covariance.copy()
    q_psd = noise.psd()
    x = start.state.vector()
    measurement = LinePosition(stamps, lines, rig, sim.runway)
    frame_at = {int(np.argmin(np.abs(sim.imu.t - t))): k for k, t in enumerate(stamps)}
    earth_params, w_ie = sim.earth.parameters(), sim.earth.omega_ie_w
    first = int(np.searchsorted(sim.imu.t, start.state.time))
    t, gyro, accel = sim.imu.t, sim.imu.gyro, sim.imu.accel
    pos, vel, quat = np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 4))
    started = time.perf_counter()
    for k in range(first + 1, len(t)):
        dt = t[k] - t[k - 1]
        f_b = 0.5 * (accel[k - 1] + accel[k]) - x[10:13]
        kf.F = np.eye(15) + error_dynamics(x[6:10], f_b, sim.earth, x[0:3]) * dt
        kf.Q = np.diag(q_psd * dt)
        kf.predict()
        _integrate.integrate(t[k - 1:k + 1], gyro[k - 1:k + 1] - x[13:16],
                             accel[k - 1:k + 1] - x[10:13], x[0:3], x[3:6], x[6:10],
                             earth_params, w_ie, pos, vel, quat)
        x[0:3], x[3:6], x[6:10] = pos[1], vel[1], quat[1]
        frame = frame_at.get(k)
        if frame is None or frame <= start.first_frame:
            continue
        try:
            m = measurement.compute_matrices(frame, NominalState.from_vector(t[k], x))
        except MeasurementUnavailable:  # a frame without a measurement, as in the filter
            continue
        kf.x = np.zeros(15)
        kf.dim_z = len(m.innovation)  # 2 on the frames whose threshold is out of view
        kf.update(m.innovation, R=m.R, H=m.H)
        x = inject(x, kf.x)
        G = reset_jacobian(kf.x[ATT])
        kf.P = G @ kf.P @ G.T
    return time.perf_counter() - started, len(t) - first


def _time_smsfusion(sim, rig, stamps, lines, start) -> tuple[float, int] | None:
    try:
        from smsfusion import AidedINS
    except ImportError:
        return None
    from scipy.spatial.transform import Rotation

    grade = preset("tactical")
    fixes = vision_fixes(stamps, lines, rig, sim.runway)
    # the camera position fixes, as smsfusion aids at a lever arm from the IMU
    camera_p = fixes.position_w + Rotation.from_quat(fixes.quaternion).apply(rig.lever_arm_b)
    at = {int(np.argmin(np.abs(sim.imu.t - t))): k for k, t in enumerate(fixes.times)}
    x0 = start.state.vector()
    P0 = start.covariance.copy()
    P0[9:12, 9:12], P0[12:15, 12:15] = start.covariance[12:15, 12:15], start.covariance[9:12, 9:12]
    def make() -> AidedINS:
        return AidedINS(
            fs=200.0, x0_prior=np.concatenate([x0[0:6], x0[6:10][[3, 0, 1, 2]], x0[10:16]]),
            P0_prior=P0,
            err_acc={"N": grade.accel_vrw, "B": grade.accel_bias_instability,
                     "tau_cb": grade.bias_correlation_time},
            err_gyro={"N": grade.gyro_arw, "B": grade.gyro_bias_instability,
                      "tau_cb": grade.bias_correlation_time},
            lever_arm=rig.lever_arm_b, ignore_bias_acc=False, cold_start=False)

    first = int(np.searchsorted(sim.imu.t, start.state.time))
    # its compiled kernels are built on first use: warm up on a throwaway instance, as ours is
    warm = make()
    for k in range(first + 1, first + 50):
        warm.update(sim.imu.accel[k], sim.imu.gyro[k], pos=camera_p[0],
                    pos_var=np.diag(fixes.covariance[0][3:6, 3:6]))
        warm.update(sim.imu.accel[k], sim.imu.gyro[k])
    best = np.inf
    for _ in range(3):  # best of 3, as ours
        ains = make()
        started = time.perf_counter()
        for k in range(first + 1, len(sim.imu.t)):
            j = at.get(k)
            if j is None:
                ains.update(sim.imu.accel[k], sim.imu.gyro[k])
            else:
                ains.update(sim.imu.accel[k], sim.imu.gyro[k], pos=camera_p[j],
                            pos_var=np.diag(fixes.covariance[j][3:6, 3:6]))
        best = min(best, time.perf_counter() - started)
    return best, len(sim.imu.t) - first


def speed() -> None:
    from fusion.initialisation import initialise_from_lines

    sim, rig, stamps, lines = _speed_inputs()
    start = initialise_from_lines(stamps, lines, sim.imu, rig, sim.runway, sim.earth,
                                  FilterConfig().noise())
    rows = [("runway-nav line-position (filter loop)", *_time_ours(sim, rig, stamps, lines)),
            ("runway-nav line-position, with the smoother's transition matrices",
             *_time_ours(sim, rig, stamps, lines, smooth=True)),
            ("runway-nav lines (tightly coupled, generic loop)",
             *_time_ours(sim, rig, stamps, lines, mode="lines")),
            ("filterpy-hosted loop, same model and measurement",
             *_time_filterpy(sim, rig, stamps, lines, start))]
    peer = _time_smsfusion(sim, rig, stamps, lines, start)
    if peer is not None:
        rows.append(("smsfusion AidedINS, position aiding", *peer))
    ours = rows[0][2] / rows[0][1]
    print("default approach, 200 Hz IMU, 20 Hz frames; one run, same inputs\n")
    print("| filter | IMU samples | seconds | samples/s | ours / this |")
    print("|---|---|---|---|---|")
    for name, seconds, samples in rows:
        rate = samples / seconds
        print(f"| {name} | {samples} | {seconds:.3f} | {rate:,.0f} | {ours / rate:.1f}x |")
    if peer is None:
        print("\n(smsfusion not installed: `make bench-filter` runs this in .venv-bench with it)")


def _detected_one(args: tuple[int, tuple[float, ...], float | None, str | None, str | None,
                              float]) -> list[tuple]:
    seed, sigmas, acquisition_range_m, process_config, render, window_s, start_scales = args
    from tools.process import history_subset, load_config
    from tools.sim.log import process_simulation
    from vision.detect import CORRELATED_ERRORS

    scenario = Scenario(seed=seed)
    sim = simulate(scenario if render is None else
                   scenario.replace(render=RENDER_PRESETS[render]))
    config = load_config(process_config)
    if acquisition_range_m is not None:
        config = dataclasses.replace(config, acquisition_range_m=acquisition_range_m)
    res = process_simulation(sim, config)
    lines, stamps = res.frames.lines, res.log.frame_stamps
    truth = res.log.truth  # on the log's clock
    final = (truth.t[-1] - window_s, truth.t[-1])
    # the correlated errors' model: the process configuration's where it sets one
    bias_sigma, bias_time_s = ((config.filter.line_bias_sigma, config.filter.line_bias_time_s)
                               if config.filter.line_bias_sigma is not None else CORRELATED_ERRORS)
    variants = {"line-position": FilterConfig(),
                "line-position, correlated errors estimated": FilterConfig(
                    line_bias_sigma=bias_sigma, line_bias_time_s=bias_time_s),
                "lines, errors taken as white": FilterConfig(mode="lines", line_bias_sigma=0.0),
                "lines, correlated errors estimated": FilterConfig(
                    mode="lines", line_bias_sigma=bias_sigma, line_bias_time_s=bias_time_s)}
    for scale in start_scales:  # the start's covariance understated?
        for mode in ("line-position", "lines"):
            variants[f"{mode}, correlated errors estimated, start covariance x{scale:g}"] = (
                FilterConfig(mode=mode, line_bias_sigma=bias_sigma, line_bias_time_s=bias_time_s,
                             init_covariance_scale=scale))
    for sigma in sigmas:  # the paper's design's sensitivity to the model's size
        variants[f"line-position, σ {sigma:g} on every component"] = FilterConfig(
            line_bias_sigma=sigma, line_bias_time_s=bias_time_s)
    rows = []
    for name, config in variants.items():
        result = run_filter(res.log.imu, stamps, lines, res.rig, res.runway, None, config)
        for label, history in ((name, result.epochs), ("  smoothed", result.smoothed)):
            inside = (history.t >= truth.t[0]) & (history.t <= truth.t[-1])
            h = history_subset(history, inside)
            whole = summarize(h, truth)
            rows.append((seed, label, summarize(h, truth, window=final).rmse_position,
                         (whole.nees_position, whole.nees_velocity, whole.nees_attitude),
                         len(result.restarts), sum(x is not None for x in lines)))
    return rows


def _correlated_one(seed: int) -> dict[str, tuple]:
    from tools.sim.observer import with_correlated_errors

    sim = simulate(Scenario(seed=seed))
    rig, stamps, lines = _inputs(sim)
    lines = with_correlated_errors(lines, stamps, 0.7, 5.0, np.random.default_rng(seed))
    final = (sim.truth.t[-1] - 30.0, sim.truth.t[-1])
    out = {}
    for mode in ("line-position", "lines"):
        for model, sigma in (("white", 0.0), ("estimated", 0.7)):
            r = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                           FilterConfig(mode=mode, line_bias_sigma=sigma, line_bias_time_s=5.0))
            whole = summarize(r.epochs, sim.truth)
            out[f"{mode}, {model}"] = (
                summarize(r.epochs, sim.truth, window=final).rmse_position ** 2,
                summarize(r.smoothed, sim.truth, window=final).rmse_position ** 2,
                (whole.nees_position, whole.nees_velocity, whole.nees_attitude))
    return out


def correlated(seeds: int) -> None:
    """The simulated detector's lines with errors correlated exactly as the model says (σ 0.7 of
    each line's σ, τ 5 s) added: each mode taking them as white and estimating them."""
    with ProcessPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(_correlated_one, range(seeds)))
    print("| method | filter cross / along / height m | smoothed cross / along / height m | "
          "NEES pos / vel / att |")
    print("|---|---|---|---|")
    for key in runs[0]:
        f = np.sqrt(np.mean([r[key][0] for r in runs], axis=0))
        sm = np.sqrt(np.mean([r[key][1] for r in runs], axis=0))
        nees = np.mean([r[key][2] for r in runs], axis=0)
        print(f"| {key} | {f[0]:.3f} / {f[1]:.2f} / {f[2]:.3f} | {sm[0]:.3f} / {sm[1]:.2f} / "
              f"{sm[2]:.3f} | {nees[0]:.1f} / {nees[1]:.1f} / {nees[2]:.1f} |")


def detected(seeds: int, sigmas: tuple[float, ...] = (), acquisition_range_m: float | None = None,
             process_config: str | None = None, render: str | None = None,
             window_s: float = 30.0, start_scales: tuple[float, ...] = (), first_seed: int = 0
             ) -> None:
    print(f"RMSE over the final {window_s:g} s")
    print("| seed | method | cross m | along m | height m | NEES pos | vel | att | restarts | "
          "frames with lines |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with ProcessPoolExecutor(max_workers=2) as pool:
        for rows in pool.map(_detected_one, [(seed, sigmas, acquisition_range_m, process_config,
                                              render, window_s, start_scales)
                                             for seed in range(first_seed, first_seed + seeds)]):
            for seed, label, rmse, nees, restarts, found in rows:
                print(f"| {seed} | {label} | {rmse[0]:.3f} | {rmse[1]:.3f} | {rmse[2]:.3f} | "
                      f"{nees[0]:.2f} | {nees[1]:.2f} | {nees[2]:.2f} | {restarts} | {found} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("accuracy", "correlated", "detected", "diagnose",
                                         "initialisation", "speed"))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--grade", default="tactical")
    parser.add_argument("--sigmas", type=float, nargs="*", default=(),
                        help="detected: also the paper's design with these line_bias_sigma")
    parser.add_argument("--acquisition-range", type=float, default=None, metavar="M",
                        help="detected: the process's first pass acquires out to M metres "
                             "(default: its acquisition_range_m)")
    parser.add_argument("--process-config", default=None, metavar="FILE",
                        help="detected: process the logs with this `runway-nav process` config "
                             "file (its runway replaced by the scenario's)")
    parser.add_argument("--render", choices=sorted(RENDER_PRESETS), default=None,
                        help="detected: the scenarios rendered with this [render] preset")
    parser.add_argument("--window", type=float, default=30.0, metavar="S",
                        help="detected: the RMSE over the final S seconds (compare lines that "
                             "begin at other ranges over a span all of them cover)")
    parser.add_argument("--start-scales", type=float, nargs="*", default=(),
                        help="detected: also both modes with the start's covariance scaled so")
    parser.add_argument("--first-seed", type=int, default=0, metavar="K",
                        help="detected: seeds K .. K+N-1 (N: --seeds)")
    parser.add_argument("--plain-draws", action="store_true",
                        help="draw the turn-on biases from each seed instead of stratifying them "
                             "over the runs")
    args = parser.parse_args()
    if args.what == "accuracy":
        accuracy(args.seeds, args.grade, args.plain_draws)
    elif args.what == "speed":
        speed()
    elif args.what == "detected":
        detected(args.seeds, tuple(args.sigmas), args.acquisition_range, args.process_config,
                 args.render, args.window, tuple(args.start_scales), args.first_seed)
    elif args.what == "correlated":
        correlated(args.seeds)
    elif args.what == "initialisation":
        initialisation(args.seeds, args.plain_draws)
    else:
        diagnose(args.seeds, args.plain_draws)


if __name__ == "__main__":
    main()
