"""``runway-nav demo``: the built-in default approach through the vision front end and the INS.

Until the filter lands this is the main job on the default scenario: simulate the approach
(tactical IMU, 20 Hz camera), solve each camera frame's runway lines in closed form (paper
§3-§4) with their first-order covariance, integrate the IMU free-running, and compare both with
the truth: the vision fixes must sit within their own σ (NEES), the free INS drifts; fusing the
two is the filter's job.
"""

from __future__ import annotations

import numpy as np

from fusion.ins import Strapdown
from tools.scenario import Scenario
from tools.simulator import simulate
from vision.errors import VisionError
from vision.pose import rotation_error
from vision.uncertainty import estimate_pose


def run(scenario: Scenario | None = None, every_s: float = 4.0) -> str:
    scenario = scenario if scenario is not None else Scenario()
    sim = simulate(scenario)
    ins = Strapdown(sim.earth).integrate(sim.initial_state, sim.imu)
    camera, runway = sim.camera, sim.runway
    out = [
        f"runway-nav demo: seed {scenario.seed}, {runway.half_length * 2:.0f} x "
        f"{runway.half_width * 2:.0f} m runway, {scenario.approach.start_distance_m:.0f} m out at "
        f"{scenario.approach.ground_speed_mps:.0f} m/s, {scenario.imu.grade} IMU at "
        f"{scenario.imu.rate_hz:.0f} Hz, {camera.width}x{camera.height} camera at "
        f"{scenario.camera.rate_hz:.0f} Hz, {scenario.camera.pixel_noise_px} px edge noise",
        f"{len(sim.imu)} IMU samples, {len(sim.frames)} frames, "
        f"{sum(f.visible for f in sim.frames)} with the runway in view",
        "",
        f"{'t s':>6} {'range m':>8} | {'vision error x/y/z m':>24} {'σ x/y/z m':>22} {'NEES':>6} | "
        f"{'free INS error m':>16}",
    ]
    step = max(1, round(every_s * scenario.camera.rate_hz))
    nees, used, rejected = [], 0, 0
    for frame in sim.frames:
        if frame.observation is None or frame.observation.lines is None:
            continue
        try:
            est = estimate_pose(frame.observation.lines, camera, runway)
        except VisionError:
            rejected += 1
            continue
        used += 1
        e = np.concatenate([-rotation_error(est.pose.R_cw, frame.R_cw),
                            est.pose.position_w - frame.position_w])
        nees.append(float(e @ np.linalg.solve(est.covariance, e)))
        if frame.index % step:
            continue
        i = int(np.argmin(np.abs(sim.truth.t - frame.exposure_time)))
        ins_err = np.linalg.norm(ins.position_w[i] - sim.truth.position_w[i])
        dist = frame.position_w[1] - runway.half_length
        err, sd = e[3:], est.position_std
        out.append(f"{frame.exposure_time:6.1f} {dist:8.0f} | {err[0]:7.2f} {err[1]:8.2f} "
                   f"{err[2]:7.2f} {sd[0]:6.2f} {sd[1]:8.2f} {sd[2]:6.2f} {nees[-1]:6.2f} | "
                   f"{ins_err:16.2f}")
    out += ["", f"vision fixes: {used} solved, {rejected} rejected; mean NEES {np.mean(nees):.2f} "
            "(6 for a consistent 6-DOF covariance)",
            f"free INS after {sim.truth.t[-1]:.0f} s: "
            f"{np.linalg.norm(ins.final.position_w - sim.truth.final.position_w):.1f} m"]
    return "\n".join(out)


def main() -> int:
    print(run())
    return 0
