"""Strapdown mechanization throughput, against pyins measured in the same run.

    python -m tools.bench_ins [--samples 2000000] [--repeats 5]
    python -m tools.bench_ins accuracy

pyins (PyPI ``python-ins``) is *not* a dependency: ``make bench-ins`` builds a separate
environment with it. Without it the command reports our figures alone.

Both integrators get the same rate-type samples (a 200 Hz manoeuvring trajectory). pyins is timed
as its documented use, ``compute_increments_from_imu`` then ``Integrator.integrate``, and its
integration step alone; ours is :meth:`fusion.ins.Strapdown.integrate` (increments included).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fusion import _integrate
from fusion.earth import EarthModel
from fusion.ins import ImuSamples, NavState, Strapdown


def make_samples(n: int, rate: float = 200.0, seed: int = 0) -> ImuSamples:
    """Smooth manoeuvring IMU samples: sinusoidal rates (±0.2 rad/s) and specific force."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    f = rng.uniform(0.05, 0.5, (2, 3))
    ph = rng.uniform(0, 2 * np.pi, (2, 3))
    gyro = 0.2 * np.sin(2 * np.pi * f[0] * t[:, None] + ph[0])
    accel = np.array([0.0, 0.0, -9.80665]) + 0.5 * np.sin(2 * np.pi * f[1] * t[:, None] + ph[1])
    return ImuSamples(t, gyro, accel)


def _best(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench(n: int, repeats: int) -> str:
    samples = make_samples(n)
    _integrate.warm_up()
    ins = Strapdown(EarthModel(latitude_deg=45.0, earth_rotation=True))
    state = NavState(0.0, [0.0, 0.0, -100.0], [0.0, -70.0, 0.0])
    ours = _best(lambda: ins.integrate(state, samples), repeats)
    rows = [f"| integrator | samples/s (best of {repeats}, {n} samples) | ratio to pyins |",
            "|---|---|---|"]
    try:
        import pandas as pd
        import pyins.strapdown as ps
    except ImportError:
        rows.append(f"| runway-nav Strapdown.integrate | {n / ours:,.0f} | (pyins not installed) |")
        return "\n".join(rows)
    imu = pd.DataFrame(np.hstack([samples.gyro, samples.accel]), index=samples.t,
                       columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"])
    pva = pd.Series({"lat": 45.0, "lon": 10.0, "alt": 100.0, "VN": 70.0, "VE": 0.0, "VD": 0.0,
                     "roll": 0.0, "pitch": 0.0, "heading": 0.0})
    increments = ps.compute_increments_from_imu(imu, "rate")
    ps.Integrator(pva).integrate(increments.iloc[:10])  # compile pyins's numba loop

    def pyins_full():
        ps.Integrator(pva).integrate(ps.compute_increments_from_imu(imu, "rate"))

    full = _best(pyins_full, repeats)
    step = _best(lambda: ps.Integrator(pva).integrate(increments), repeats)
    rows += [
        f"| runway-nav Strapdown.integrate (increments included) | {n / ours:,.0f} | "
        f"{full / ours:.2f} |",
        f"| pyins compute_increments_from_imu + Integrator.integrate | {n / full:,.0f} | 1.00 |",
        f"| pyins Integrator.integrate alone (increments precomputed) | {n / step:,.0f} | "
        f"{full / step:.2f} |",
    ]
    return "\n".join(rows)


def accuracy(seeds: int = 20) -> str:
    """Integration error of the ideal IMU by rate, and the effect of Earth rotation."""
    from tools.sim.scenario import Scenario
    from tools.sim.simulator import simulate

    base = Scenario().replace(approach={"duration_s": 60.0, "start_distance_m": 4300.0})
    sim = simulate(base, observe_frames=False)
    rows = ["| IMU rate Hz | final position error m | final attitude error rad | ratio to the "
            "next higher rate (pos, att) |", "|---|---|---|---|"]
    prev = None
    for step in (1, 2, 4, 8):
        s = ImuSamples(sim.imu_ideal.t[::step], sim.imu_ideal.gyro[::step],
                       sim.imu_ideal.accel[::step])
        final = Strapdown(sim.earth).integrate(sim.initial_state, s).final
        truth = sim.truth.state(len(sim.truth.t) - 1 - (len(sim.truth.t) - 1) % step)
        pos = float(np.linalg.norm(final.position_w - truth.position_w))
        att = float((final.rotation * truth.rotation.inv()).magnitude())
        ratio = "" if prev is None else f"{pos / prev[0]:.1f}, {att / prev[1]:.1f}"
        rows.append(f"| {200 / step:.0f} | {pos:.2e} | {att:.2e} | {ratio} |")
        prev = (pos, att)
    # Earth rotation against a tactical IMU's own errors, free inertial over the 60 s approach
    earth_on = base.replace(earth={"latitude_deg": 45.0, "earth_rotation": True,
                                   "runway_heading_deg": 90.0})
    err_model, err_ignored, err_ideal_ignored = [], [], []
    for seed in range(seeds):
        s = simulate(earth_on.replace(seed=seed), observe_frames=False)
        truth = s.truth.final.position_w
        with_rate = Strapdown(s.earth).propagate(s.initial_state, s.imu)
        without = Strapdown(EarthModel(latitude_deg=45.0)).propagate(s.initial_state, s.imu)
        err_model.append(np.linalg.norm(with_rate.position_w - truth))
        err_ignored.append(np.linalg.norm(without.position_w - truth))
        if seed == 0:
            ideal = Strapdown(EarthModel(latitude_deg=45.0)).propagate(s.initial_state, s.imu_ideal)
            err_ideal_ignored.append(np.linalg.norm(ideal.position_w - truth))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    rows += ["", "| free inertial, 60 s, tactical IMU, latitude 45°, landing east | RMS final "
             f"position error m ({seeds} seeds) |", "|---|---|",
             f"| Earth rotation modelled | {rms(err_model):.2f} |",
             f"| Earth rotation ignored | {rms(err_ignored):.2f} |",
             f"| ideal IMU, Earth rotation ignored (the effect alone) | {err_ideal_ignored[0]:.2f} |"]
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_ins", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", nargs="?", choices=["speed", "accuracy"], default="speed")
    parser.add_argument("--samples", type=int, default=2_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    print(bench(args.samples, args.repeats) if args.what == "speed" else accuracy())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
