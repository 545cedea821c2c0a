"""Benchmarks of the line-based pose solver: accuracy against OpenCV, speed, the seed formulas.

    python -m tools.bench_pose accuracy [--frames 200] [--seed 1]
    python -m tools.bench_pose speed
    python -m tools.bench_pose seed [--frames 2000]
    python -m tools.bench_pose anchor
    python -m tools.bench_pose consistency [--seed 0]
    python -m tools.bench_pose tails [--draws 6000]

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
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tools.sim.observer import ApproachEnvelope, observe
from vision.camera import Camera
from vision.errors import VisionError
from vision.frames import relative_angles, world_to_camera_matrix
from vision.lines import ImageLine, RunwayLines, fit_line
from vision.pose import (
    lines_from_pose,
    lines_from_pose_batch,
    rotation_error,
    solve_attitude,
    solve_pose,
    solve_pose_batch,
    solve_position,
)
from vision.refine import refine_pose
from vision.runway import LINE_CORNERS, Runway
from vision.uncertainty import estimate_pose, position_covariance

BUCKETS = [(300.0, 600.0), (600.0, 1200.0), (1200.0, 2500.0), (2500.0, 5000.0), (5000.0, 8000.0)]
AXES = ("x", "y", "z")


def default_setup() -> tuple[Camera, Runway]:
    """The default scenario's camera (1280x720, 60° HFOV) and runway (3000 x 45 m)."""
    return Camera.from_fov(1280, 720, 60.0), Runway.from_dimensions(3000.0, 45.0)


def _pnp(flag: int, refine: bool = False) -> Callable:
    def solve(camera, runway, corners):
        ok, rvec, tvec = cv2.solvePnP(runway.corners_w, corners, camera.K, None, flags=flag)
        if not ok:
            raise VisionError("solvePnP failed")
        if refine:
            rvec, tvec = cv2.solvePnPRefineLM(runway.corners_w, corners, camera.K, None, rvec,
                                              tvec)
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


#: OpenCV's planar-target methods, each given the same four corners
OPENCV_METHODS = {
    "IPPE": _pnp(cv2.SOLVEPNP_IPPE),
    "SQPNP": _pnp(cv2.SOLVEPNP_SQPNP),
    "SQPNP + RefineLM": _pnp(cv2.SOLVEPNP_SQPNP, refine=True),
    "ITERATIVE": _pnp(cv2.SOLVEPNP_ITERATIVE),
    "P3P (3+1)": _p3p,
}


def lines_through_corners(corners: NDArray) -> RunwayLines:
    """The runway's four lines through four image corners (order of ``CORNER_NAMES``)."""
    line = {name: ImageLine.through(corners[i], corners[j]) for name, (i, j) in
            LINE_CORNERS.items()}
    return RunwayLines(line["left"], line["right"], line["threshold"], line["far_end"])


def corners_from_lines(lines: RunwayLines) -> NDArray:
    """The four corners where the fitted lines meet (order of ``CORNER_NAMES``)."""
    meet = {}
    for name, (i, j) in LINE_CORNERS.items():
        for corner in (i, j):
            meet.setdefault(corner, []).append(name)
    rows = []
    for corner in range(4):
        a, b = (getattr(lines, name) for name in meet[corner])
        h = a.intersect(b)
        rows.append(h[:2] / h[2])  # homogeneous
    return np.array(rows)


def _given(fn: Callable, camera: Camera, runway: Runway, corners: Callable) -> Callable:
    return lambda obs: fn(camera, runway, corners(obs))


def _methods(camera: Camera, runway: Runway) -> dict[str, dict[str, Callable]]:
    """Per input, every method that can use it: the four noisy corners, or the edge points
    (lines fitted to them; OpenCV gets the corners where those lines meet)."""
    corners = {"ours: closed form on the lines through the corners": lambda obs: solve_pose(
        lines_through_corners(obs.corners_ideal_px), camera, runway).position_w}
    corners |= {f"OpenCV {name}": _given(fn, camera, runway, lambda obs: obs.corners_ideal_px)
                for name, fn in OPENCV_METHODS.items()}
    edges = {
        "ours: closed form (3 lines)": lambda obs: solve_pose(obs.lines, camera,
                                                              runway).position_w,
        "ours: refined (4 lines)": lambda obs: refine_pose(obs.lines, camera,
                                                           runway).pose.position_w,
    }
    edges |= {f"OpenCV {name} on the lines' corners": _given(
        fn, camera, runway, lambda obs: corners_from_lines(obs.lines))
        for name, fn in OPENCV_METHODS.items() if name != "P3P (3+1)"}
    return {"same 4 corners": corners, "same edge points": edges}


def accuracy(frames: int, seed: int, sigmas: tuple[float, ...] = (0.5, 1.0)) -> str:
    """Median absolute position error per axis and range bucket; every method of an input
    group sees the same data, and ours is compared with OpenCV's best method of the group."""
    camera, runway = default_setup()
    groups = _methods(camera, runway)
    rows = ["| σ px | range m | input | method | median \\|e_x\\| m | median \\|e_y\\| m | "
            "median \\|e_z\\| m | failures |", "|---|---|---|---|---|---|---|---|"]
    verdicts = []
    for sigma in sigmas:
        for lo, hi in BUCKETS:
            rng = np.random.default_rng([seed, int(lo), int(sigma * 10)])
            env = replace(ApproachEnvelope(), range_m=(lo, hi))
            R, p = env.sample(rng, frames, runway)
            observations = [(observe(camera, runway, Ri, pi, sigma, rng), pi)
                            for Ri, pi in zip(R, p, strict=True)]
            for group, methods in groups.items():
                medians = {}
                for name, fn in methods.items():
                    errors, failures = [], 0
                    for obs, truth in observations:
                        try:
                            errors.append(np.abs(fn(obs) - truth))
                        except (VisionError, cv2.error):
                            failures += 1
                    medians[name] = np.median(errors, axis=0) if errors else np.full(3, np.nan)
                    rows.append(f"| {sigma} | {lo:.0f}-{hi:.0f} | {group} | {name} | "
                                + " | ".join(f"{v:.3g}" for v in medians[name])
                                + f" | {failures} |")
                verdicts.append(_verdict(sigma, lo, hi, group, medians))
    return "\n".join(rows) + "\n\n" + "\n".join(f"- {v}" for v in verdicts)


def _verdict(sigma: float, lo: float, hi: float, group: str, medians: dict) -> str:
    """Our best method against OpenCV's best, by the norm of the per-axis medians."""
    size = {name: float(np.linalg.norm(m)) for name, m in medians.items()}
    ours = min((n for n in size if n.startswith("ours")), key=size.get)
    theirs = min((n for n in size if n.startswith("OpenCV")), key=size.get)
    ratio = medians[ours] / medians[theirs]
    return (f"σ={sigma} {lo:.0f}-{hi:.0f} m, {group}: {ours.removeprefix('ours: ')} / "
            f"OpenCV's best ({theirs.removeprefix('OpenCV ')}) median ratio x {ratio[0]:.2f}, "
            f"y {ratio[1]:.2f}, z {ratio[2]:.2f}")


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
    sigma = 0.5
    points = {name: obs.edge_points[name] for name in ("left", "right", "threshold")}

    def fit_and_solve():
        fitted = {name: fit_line(pts, sigma) for name, pts in points.items()}
        return solve_pose(RunwayLines(fitted["left"], fitted["right"], fitted["threshold"]),
                          camera, runway)

    cases = {
        "cv2.solvePnP IPPE, 4 ready corners (baseline)": lambda: ippe(camera, runway, corners),
        "solve_pose on the lines through the same 4 corners": lambda: solve_pose(
            lines_through_corners(corners), camera, runway),
        "solve_pose on 3 ready lines": lambda: solve_pose(lines, camera, runway),
        f"fit 3 lines to the edge points ({sum(map(len, points.values()))} points) + "
        "solve_pose": fit_and_solve,
        "solve_attitude seed (eqs. 16-18)": lambda: solve_attitude(lines, camera, "seed"),
        "estimate_pose (solve + 6x6 covariance)": lambda: estimate_pose(lines, camera, runway),
        "position_covariance (INS attitude)": lambda: position_covariance(
            lines, camera, runway, R, np.eye(3) * 1e-8),
        "refine_pose (4 lines)": lambda: refine_pose(lines, camera, runway),
    }
    best = {name: min(_time_per_call(fn) for _ in range(repeats)) for name, fn in cases.items()}
    base = best["cv2.solvePnP IPPE, 4 ready corners (baseline)"]
    rows = ["| operation | µs per call or per frame (best of 5) | ratio to IPPE |", "|---|---|---|"]
    rows += [f"| {name} | {t * 1e6:.1f} | {t / base:.2f} |" for name, t in best.items()]
    rows += _batch_rows(camera, runway, rng, repeats, base)
    return "\n".join(rows)


def _batch_rows(camera: Camera, runway: Runway, rng: np.random.Generator, repeats: int,
                base: float) -> list[str]:
    """Batch against batch: the same frames through ``solve_pose_batch`` and through IPPE in a
    loop (OpenCV has no vectorized solver), each per frame."""
    n = 2_000
    Rb, pb = ApproachEnvelope(range_m=(300.0, 8000.0)).sample(rng, n, runway)
    lines_b = lines_from_pose_batch(camera, runway, Rb, pb)
    Xc = np.einsum("nij,nkj->nki", Rb, runway.corners_w[None] - pb[:, None])
    corners_b = np.ascontiguousarray(
        (Xc[..., :2] / Xc[..., 2:]) * [camera.fx, camera.fy] + [camera.cx, camera.cy])
    ippe = _pnp(cv2.SOLVEPNP_IPPE)

    def ippe_loop():
        for c in corners_b:
            ippe(camera, runway, c)

    ours = min(_time_per_call(lambda: solve_pose_batch(lines_b, camera, runway), 0.2)
               for _ in range(repeats)) / n
    theirs = min(_time_per_call(ippe_loop, 0.2) for _ in range(repeats)) / n
    return [f"| solve_pose_batch, {n} frames | {ours * 1e6:.3f} per frame ({1 / ours:,.0f} "
            f"frames/s) | {ours / base:.3f} |",
            f"| cv2.solvePnP IPPE in a loop over the same {n} frames' corners | "
            f"{theirs * 1e6:.1f} per frame ({1 / theirs:,.0f} frames/s) | {theirs / base:.2f} |",
            f"| batch against batch: solve_pose_batch / IPPE loop | | {ours / theirs:.3f} |"]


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


def consistency_table(seed: int) -> str:
    """NEES of every observed frame's 6-DOF pose (``estimate_pose``) on the default approach,
    by range before the threshold: 6 expected (χ²(6) median 5.35)."""
    from tools.sim.scenario import Scenario
    from tools.sim.simulator import simulate

    sim = simulate(Scenario(seed=seed))
    buckets = ((0, 500), (500, 1000), (1000, 2000), (2000, 3000), (3000, 4100))
    nees: dict[tuple[int, int], list[float]] = {b: [] for b in buckets}
    for frame in sim.frames:
        obs = frame.observation
        if obs is None or obs.lines is None or not obs.lines.has_triangle:
            continue
        try:
            est = estimate_pose(obs.lines, sim.camera, sim.runway)
        except VisionError:
            continue
        e = np.concatenate([-rotation_error(est.pose.R_cw, frame.R_cw),
                            est.pose.position_w - frame.position_w])
        distance = frame.position_w[1] - sim.runway.half_length
        for lo, hi in buckets:
            if lo <= distance < hi:
                nees[(lo, hi)].append(float(e @ np.linalg.solve(est.covariance, e)))
    rows = ["| range before threshold m | frames | mean NEES | median NEES |", "|---|---|---|---|"]
    for (lo, hi), values in nees.items():
        if values:
            rows.append(f"| {lo}-{hi} | {len(values)} | {np.mean(values):.2f} | "
                        f"{np.median(values):.2f} |")
    return "\n".join(rows)


def tails_table(draws: int, seed: int) -> str:
    """Sample and robust variance of the along-track solve against the first-order prediction,
    roll 3°, heading 2°, pitch -3° on a 3° path. Two Monte Carlos: the lines drawn from their own
    covariances (the model's assumption), and the whole measurement redrawn (new noise on every
    edge point, lines refitted): the real process."""
    from tools.sim.observer import perturb_lines

    camera, runway = default_setup()
    rng = np.random.default_rng(seed)
    R = world_to_camera_matrix(np.radians(3.0), np.radians(2.0), np.radians(-3.0))
    rows = ["| range m | σ px | σ_y / range | draws of | sample var / predicted, y | robust var "
            "/ predicted, y | rejected |", "|---|---|---|---|---|---|---|"]
    for distance, sigma in ((1500.0, 0.5), (3000.0, 1.0), (4000.0, 1.0), (7000.0, 0.5),
                            (7000.0, 1.0)):
        p = np.array([0.0, runway.half_length + distance, -distance * np.tan(np.radians(3.0))])
        first = observe(camera, runway, R, p, sigma, rng).lines
        predicted = estimate_pose(first, camera, runway).covariance[4, 4]
        samples = {
            "the lines' covariances": [perturb_lines(first, rng) for _ in range(draws)],
            "the edge points": [observe(camera, runway, R, p, sigma, rng).lines
                                for _ in range(draws)],
        }
        for what, drawn in samples.items():
            batch = solve_pose_batch(np.stack([d.as_array() for d in drawn]), camera, runway)
            y = batch.position_w[batch.ok, 1] - p[1]
            robust = (1.4826 * np.median(np.abs(y - np.median(y)))) ** 2
            rows.append(f"| {distance:,.0f} | {sigma} | {np.sqrt(predicted) / distance:.3f} | "
                        f"{what} | {np.var(y) / predicted:.3g} | {robust / predicted:.3g} | "
                        f"{100 * (1 - batch.ok.mean()):.2g} % |")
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
    c = sub.add_parser("consistency", help="NEES of single-frame poses by range, default approach")
    c.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("tails", help="sample vs robust variance of the along-track solve")
    t.add_argument("--draws", type=int, default=6000)
    t.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    if args.what == "accuracy":
        print(accuracy(args.frames, args.seed))
    elif args.what == "speed":
        print(speed())
    elif args.what == "seed":
        print(seed_table(args.frames, args.seed))
    elif args.what == "consistency":
        print(consistency_table(args.seed))
    elif args.what == "tails":
        print(tails_table(args.draws, args.seed))
    else:
        print(anchor_table(1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
