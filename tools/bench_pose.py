"""Benchmarks of the line-based pose solver: accuracy against OpenCV, speed, the seed formulas.

    python -m tools.bench_pose accuracy [--frames 200] [--seed 1]
    python -m tools.bench_pose speed
    python -m tools.bench_pose seed [--frames 2000]
    python -m tools.bench_pose anchor

Each prints a Markdown table for ``docs/BENCHMARKS.md`` / ``docs/paper-notes.md``. All noise is
seeded; the same command reproduces the same figures (speed aside).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from tools.sim.observer import ApproachEnvelope, observe
from vision.camera import Camera
from vision.errors import VisionError
from vision.frames import relative_angles, world_to_camera_matrix
from vision.pose import (
    lines_from_pose,
    lines_from_pose_batch,
    solve_attitude,
    solve_pose,
    solve_pose_batch,
    solve_position,
)
from vision.refine import refine_pose
from vision.runway import Runway
from vision.uncertainty import estimate_pose, position_covariance

BUCKETS = [(300.0, 600.0), (600.0, 1200.0), (1200.0, 2500.0), (2500.0, 5000.0), (5000.0, 8000.0)]
AXES = ("x", "y", "z")


def default_setup() -> tuple[Camera, Runway]:
    """The default scenario's camera (1280x720, 60° HFOV) and runway (3000 x 45 m)."""
    return Camera.from_fov(1280, 720, 60.0), Runway.from_dimensions(3000.0, 45.0)


def _pnp(flag: int) -> Callable:
    def solve(camera, runway, corners):
        ok, rvec, tvec = cv2.solvePnP(runway.corners_w, corners, camera.K, None, flags=flag)
        if not ok:
            raise VisionError("solvePnP failed")
        R = cv2.Rodrigues(rvec)[0]
        return -R.T @ tvec.ravel()
    return solve


def _p3p(camera, runway, corners):
    n, rvecs, tvecs = cv2.solveP3P(runway.corners_w[:3], corners[:3], camera.K, None,
                                   flags=cv2.SOLVEPNP_P3P)
    if n == 0:
        raise VisionError("solveP3P found no solution")
    best, best_err = None, np.inf
    for rvec, tvec in zip(rvecs, tvecs, strict=True):  # the fourth corner picks the solution
        proj, _ = cv2.projectPoints(runway.corners_w[3:], rvec, tvec, camera.K, None)
        err = float(np.linalg.norm(proj.ravel() - corners[3]))
        if err < best_err:
            best, best_err = -cv2.Rodrigues(rvec)[0].T @ tvec.ravel(), err
    return best


def accuracy(frames: int, seed: int, sigmas: tuple[float, ...] = (0.5, 1.0)) -> str:
    """Median absolute position error per axis and range bucket, ours vs OpenCV."""
    camera, runway = default_setup()
    methods = {
        "closed form (exact)": lambda obs: solve_pose(obs.lines, camera, runway).position_w,
        "refined (4 lines)": lambda obs: refine_pose(obs.lines, camera, runway).pose.position_w,
        "refined (4 lines + 4 corners)": lambda obs: refine_pose(
            obs.lines, camera, runway, corners_px=obs.corners_ideal_px,
            corner_sigma_px=obs_sigma[0]).pose.position_w,
        "IPPE (4 corners)": lambda obs: _pnp(cv2.SOLVEPNP_IPPE)(camera, runway, obs.corners_ideal_px),
        "SQPNP (4 corners)": lambda obs: _pnp(cv2.SOLVEPNP_SQPNP)(camera, runway, obs.corners_ideal_px),
        "P3P (3+1 corners)": lambda obs: _p3p(camera, runway, obs.corners_ideal_px),
    }
    rows = ["| σ px | range m | method | median \\|e_x\\| m | median \\|e_y\\| m | median \\|e_z\\| m "
            "| failures |", "|---|---|---|---|---|---|---|"]
    verdicts = []
    obs_sigma = [sigmas[0]]
    for sigma in sigmas:
        obs_sigma[0] = sigma
        for lo, hi in BUCKETS:
            rng = np.random.default_rng([seed, int(lo), int(sigma * 10)])
            env = replace(ApproachEnvelope(), range_m=(lo, hi))
            R, p = env.sample(rng, frames, runway)
            errors = {name: [] for name in methods}
            failures = dict.fromkeys(methods, 0)
            for Ri, pi in zip(R, p, strict=True):
                obs = observe(camera, runway, Ri, pi, sigma, rng)
                for name, fn in methods.items():
                    try:
                        errors[name].append(np.abs(fn(obs) - pi))
                    except VisionError:
                        failures[name] += 1
            medians = {}
            for name in methods:
                e = np.array(errors[name]) if errors[name] else np.full((1, 3), np.nan)
                medians[name] = np.median(e, axis=0)
                rows.append(f"| {sigma} | {lo:.0f}-{hi:.0f} | {name} | "
                            + " | ".join(f"{v:.3g}" for v in medians[name])
                            + f" | {failures[name]} |")
            ok = np.all(medians["refined (4 lines)"] <= medians["IPPE (4 corners)"])
            ratio = medians["refined (4 lines)"] / medians["IPPE (4 corners)"]
            verdicts.append(f"σ={sigma} {lo:.0f}-{hi:.0f} m: refined/IPPE median ratio "
                            f"x {ratio[0]:.2f}, y {ratio[1]:.2f}, z {ratio[2]:.2f} "
                            f"{'(≤ IPPE on every axis)' if ok else '(WORSE than IPPE)'}")
    return "\n".join(rows) + "\n\n" + "\n".join(f"- {v}" for v in verdicts)


def _time_per_call(fn: Callable, min_seconds: float = 0.5) -> float:
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt > min_seconds:
            return dt / n
        n *= 2


def speed(repeats: int = 5) -> str:
    """Per-call times of our solver vs IPPE measured in the same run, and batch throughput."""
    camera, runway = default_setup()
    rng = np.random.default_rng(7)
    R = world_to_camera_matrix(0.05, -0.08, -0.06)
    p = np.array([25.0, runway.half_length + 1500.0, -80.0])
    obs = observe(camera, runway, R, p, 0.5, rng)
    lines = obs.lines
    corners = np.ascontiguousarray(obs.corners_ideal_px)
    ippe = _pnp(cv2.SOLVEPNP_IPPE)
    cases = {
        "solve_pose (exact attitude + position)": lambda: solve_pose(lines, camera, runway),
        "cv2.solvePnP IPPE, 4 corners (baseline)": lambda: ippe(camera, runway, corners),
        "solve_attitude seed (eqs. 16-18)": lambda: solve_attitude(lines, camera, "seed"),
        "estimate_pose (solve + 6x6 covariance)": lambda: estimate_pose(lines, camera, runway),
        "position_covariance (INS attitude)": lambda: position_covariance(
            lines, camera, runway, R, np.eye(3) * 1e-8),
        "refine_pose (4 lines)": lambda: refine_pose(lines, camera, runway),
    }
    best = {name: min(_time_per_call(fn) for _ in range(repeats)) for name, fn in cases.items()}
    base = best["cv2.solvePnP IPPE, 4 corners (baseline)"]
    rows = ["| operation | µs per call (best of 5) | ratio to IPPE |", "|---|---|---|"]
    rows += [f"| {name} | {t * 1e6:.1f} | {t / base:.2f} |" for name, t in best.items()]
    n = 200_000
    env = ApproachEnvelope(range_m=(300.0, 8000.0))
    Rb, pb = env.sample(rng, n, runway)
    lines_b = lines_from_pose_batch(camera, runway, Rb, pb)
    t = min(_time_per_call(lambda: solve_pose_batch(lines_b, camera, runway), 0.2)
            for _ in range(repeats))
    rows.append(f"| solve_pose_batch, {n} frames | {t / n * 1e6:.3f} per frame "
                f"({n / t:,.0f} frames/s) | {t / n / base:.3f} |")
    return "\n".join(rows)


def seed_table(frames: int, seed: int) -> str:
    """Error of the seed formulas (eqs. 16-18) against truth over the approach envelope."""
    camera, runway = default_setup()
    rng = np.random.default_rng(seed)
    env = ApproachEnvelope(range_m=(300.0, 5000.0))
    R, p = env.sample(rng, frames, runway)
    lines = lines_from_pose_batch(camera, runway, R, p)
    truth = np.degrees(relative_angles(R))
    out = {}
    for method in ("seed", "exact"):
        batch = solve_pose_batch(lines, camera, runway, method=method)
        ang = np.degrees(relative_angles(batch.R_cw))
        out[method] = (ang - truth, batch.position_w - p, batch.ok)
    rows = ["| method | quantity | median \\|error\\| | 95th percentile | max |", "|---|---|---|---|---|"]
    names = ("roll °", "heading °", "pitch °", "x m", "y m", "z m")
    for method, (da, dp, ok) in out.items():
        both = np.abs(np.hstack([da, dp]))[ok]
        for i, name in enumerate(names):
            rows.append(f"| {method} | {name} | {np.median(both[:, i]):.3g} | "
                        f"{np.percentile(both[:, i], 95):.3g} | {both[:, i].max():.3g} |")
    # where the seed is worst: its error against roll and heading magnitudes
    da = np.abs(out["seed"][0])
    big = (np.abs(truth[:, 0]) > 5) & (np.abs(truth[:, 1]) > 5)
    small = (np.abs(truth[:, 0]) < 2) & (np.abs(truth[:, 1]) < 2)
    extra = (f"\nSeed pitch error, median: {np.median(da[small, 2]):.3g}° where |roll|, |heading| "
             f"< 2°; {np.median(da[big, 2]):.3g}° where both > 5°. Seed heading error likewise: "
             f"{np.median(da[small, 1]):.3g}° vs {np.median(da[big, 1]):.3g}°.")
    return "\n".join(rows) + "\n" + extra


def anchor_table(seed: int) -> str:
    """Position σ with an external (INS) attitude, threshold vs paper anchoring."""
    camera, runway = default_setup()
    rng = np.random.default_rng(seed)
    rows = ["| range m | attitude σ mrad | anchor | σx m | σy m | σz m |", "|---|---|---|---|---|---|"]
    for d in (300.0, 1000.0, 2000.0, 4000.0):
        R = world_to_camera_matrix(0.03, -0.05, -0.05)
        p = np.array([20.0, runway.half_length + d, -d * np.tan(np.radians(3.0))])
        obs = observe(camera, runway, R, p, 0.5, rng)
        for s_att in (0.0, 0.2, 1.0):
            for anchor in ("threshold", "paper"):
                C = position_covariance(obs.lines, camera, runway, R,
                                        np.eye(3) * (s_att * 1e-3) ** 2, anchor)
                sd = np.sqrt(np.diag(C))
                rows.append(f"| {d:.0f} | {s_att} | {anchor} | {sd[0]:.3g} | {sd[1]:.3g} | "
                            f"{sd[2]:.3g} |")
    # sensitivity to a 1 mrad error about each world axis
    R = world_to_camera_matrix(0.03, -0.05, -0.05)
    p = np.array([20.0, runway.half_length + 1500.0, -1500.0 * np.tan(np.radians(3.0))])
    lines = lines_from_pose(camera, runway, R, p)
    rows += ["", "| 1 mrad error about | anchor | e_x m | e_y m | e_z m |", "|---|---|---|---|---|"]
    for axis, label in enumerate(("x_w (pitch)", "y_w (roll)", "z_w (heading)")):
        delta = np.zeros(3)
        delta[axis] = 1e-3
        R_err = R @ Rotation.from_rotvec(-delta).as_matrix()
        for anchor in ("threshold", "paper"):
            e = solve_position(lines, camera, runway, R_err, anchor) - p
            rows.append(f"| {label} | {anchor} | {e[0]:.3g} | {e[1]:.3g} | {e[2]:.3g} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_pose", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    a = sub.add_parser("accuracy", help="position error vs OpenCV per range bucket")
    a.add_argument("--frames", type=int, default=200)
    a.add_argument("--seed", type=int, default=1)
    sub.add_parser("speed", help="per-call times against IPPE in the same run")
    s = sub.add_parser("seed", help="seed formulas (eqs. 16-18) error over the envelope")
    s.add_argument("--frames", type=int, default=2000)
    s.add_argument("--seed", type=int, default=1)
    sub.add_parser("anchor", help="position sensitivity to attitude error, by anchoring")
    args = parser.parse_args(argv)
    if args.what == "accuracy":
        print(accuracy(args.frames, args.seed))
    elif args.what == "speed":
        print(speed())
    elif args.what == "seed":
        print(seed_table(args.frames, args.seed))
    else:
        print(anchor_table(1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
