"""``runway-nav demo``: the line-based pose solver on the built-in default approach.

Until the filter pipeline lands this demonstrates the vision front end: along a 3° glide path from
4 km to 300 m before the threshold, each camera frame's runway lines are fitted to noisy edge
points, solved in closed form (paper §3-§4), refined, and checked against the simulated truth and
its own covariance (NEES).
"""

from __future__ import annotations

import numpy as np

from tools.bench_pose import default_setup
from vision.frames import world_to_camera_matrix
from vision.pose import rotation_error
from vision.synthetic import observe
from vision.uncertainty import estimate_pose


def run(frames: int = 12, sigma_px: float = 0.5, seed: int = 0) -> str:
    camera, runway = default_setup()
    rng = np.random.default_rng(seed)
    ranges = np.geomspace(4000.0, 300.0, frames)
    lines_out = [
        f"runway-nav demo: {runway.half_length * 2:.0f} x {runway.half_width * 2:.0f} m runway, "
        f"{camera.width}x{camera.height} camera, f = {camera.fx:.1f} px, edge-point noise "
        f"{sigma_px} px, seed {seed}",
        "",
        f"{'range m':>8} {'err x':>8} {'err y':>8} {'err z':>8} {'σx':>7} {'σy':>7} {'σz':>7} "
        f"{'att err °':>9} {'NEES':>6}",
    ]
    nees = []
    for d in ranges:
        R = world_to_camera_matrix(*np.radians([rng.normal(0, 2), rng.normal(0, 2), -3.0]))
        p = np.array([rng.normal(0, 10), runway.half_length + d, -d * np.tan(np.radians(3.0))])
        obs = observe(camera, runway, R, p, sigma_px, rng)
        est = estimate_pose(obs.lines, camera, runway)
        err = est.pose.position_w - p
        # rotation_error gives truth minus estimate; the covariance is of the estimate's error
        e = np.concatenate([-rotation_error(est.pose.R_cw, R), err])
        att = np.degrees(np.linalg.norm(e[:3]))
        nees.append(float(e @ np.linalg.solve(est.covariance, e)))
        sd = est.position_std
        lines_out.append(f"{d:8.0f} {err[0]:8.2f} {err[1]:8.2f} {err[2]:8.2f} {sd[0]:7.2f} "
                         f"{sd[1]:7.2f} {sd[2]:7.2f} {att:9.3f} {nees[-1]:6.2f}")
    lines_out += ["", f"mean NEES {np.mean(nees):.2f} over {frames} frames (6 expected for a "
                  "consistent 6-DOF covariance)"]
    return "\n".join(lines_out)


def main() -> int:
    print(run())
    return 0
