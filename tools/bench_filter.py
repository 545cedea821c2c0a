"""Filter benchmark: accuracy, consistency and throughput on simulated default approaches.

``python -m tools.bench_filter [--seeds N] [--grade tactical]`` prints, per method (vision-only,
each filter mode, each smoothed), the RMSE over the final 30 s (cross-track, along-track, height)
and the mean NEES of position / velocity / attitude over the whole run, averaged over seeds, and
the filter's throughput in IMU samples per second (propagation, all updates and the smoother).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from fusion.config import FilterConfig
from fusion.measurements import CameraRig
from fusion.metrics import summarize, truth_at
from fusion.pipeline import run_filter, vision_fixes
from tools.scenario import Scenario
from tools.simulator import simulate

MODES = ("line-position", "lines")


def _one(args: tuple[int, str]) -> dict[str, tuple]:
    seed, grade = args
    sim = simulate(Scenario(seed=seed).replace(imu={"grade": grade}))
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    stamps = np.array([f.stamp for f in sim.frames])
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    final = (sim.truth.t[-1] - 30.0, sim.truth.t[-1])
    out: dict[str, tuple] = {}
    fixes = vision_fixes(stamps, lines, rig, sim.runway)
    sel = fixes.times >= final[0]
    truth_p, _, _ = truth_at(sim.truth, fixes.times[sel])
    out["vision-only"] = (np.sqrt(np.mean((truth_p - fixes.position_w[sel]) ** 2, axis=0)),
                          (np.nan,) * 3, np.nan)
    for mode in MODES:
        started = time.perf_counter()
        result = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                            FilterConfig(mode=mode, imu_grade=grade))
        rate = len(result.filtered) / (time.perf_counter() - started)
        for name, history in ((mode, result.epochs), (f"{mode} smoothed", result.smoothed)):
            whole = summarize(history, sim.truth)
            out[name] = (summarize(history, sim.truth, window=final).rmse_position,
                         (whole.nees_position, whole.nees_velocity, whole.nees_attitude), rate)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--grade", default="tactical")
    args = parser.parse_args()
    with ProcessPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(_one, [(s, args.grade) for s in range(args.seeds)]))
    print(f"{args.grade} IMU, {args.seeds} seeds; RMSE over the final 30 s, NEES over the run "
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


if __name__ == "__main__":
    main()
