"""``runway-nav demo``: the built-in default approach through the vision front end and the filter.

Simulates the default scenario (tactical IMU at 200 Hz, 20 Hz camera, 0.5 px line noise), then
compares against the truth, over the final 30 s (RMSE) and the whole run (NEES):

* vision-only: every frame solved on its own (the paper's P3P solution, §3-§4);
* the error-state filter in the paper's design (INS attitude, line-based position), in the
  tightly coupled line mode, and with an external INS attitude, each with its RTS smoother;
* the free INS, for scale.
"""

from __future__ import annotations

import numpy as np

from fusion.config import FilterConfig
from fusion.ins import Strapdown
from fusion.measurements import CameraRig
from fusion.metrics import summarize, truth_at
from fusion.pipeline import run_filter, vision_fixes
from tools.sim.scenario import Scenario
from tools.sim.simulator import attitude_fixes, simulate

MODES = (("line-position", "INS attitude + line position (paper's design)"),
         ("lines", "tightly coupled lines"),
         ("ins-attitude", "line position + external INS attitude"))


def _row(name: str, rmse: np.ndarray, nees: tuple[float, float, float] | None) -> str:
    cells = " ".join(f"{v:9.3f}" for v in rmse)
    tail = "" if nees is None else " ".join(f"{v:6.2f}" for v in nees)
    return f"{name:<52} {cells}   {tail}"


def run(scenario: Scenario | None = None) -> str:
    scenario = scenario if scenario is not None else Scenario()
    sim = simulate(scenario)
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    stamps = np.array([f.stamp for f in sim.frames])
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    final = (sim.truth.t[-1] - 30.0, sim.truth.t[-1])
    a = scenario.approach
    out = [
        f"runway-nav demo: seed {scenario.seed}, {sim.runway.half_length * 2:.0f} x "
        f"{sim.runway.half_width * 2:.0f} m runway, {a.start_distance_m:.0f} m out at "
        f"{a.ground_speed_mps:.0f} m/s, {scenario.imu.grade} IMU at {scenario.imu.rate_hz:.0f} Hz, "
        f"{sim.camera.width}x{sim.camera.height} camera at {scenario.camera.rate_hz:.0f} Hz, "
        f"{scenario.camera.pixel_noise_px} px edge noise",
        f"{len(sim.imu)} IMU samples, {len(sim.frames)} frames, "
        f"{sum(f.visible for f in sim.frames)} with the runway in view",
        "",
        f"{'':<52} {'RMSE over the final 30 s, m':^29}   {'mean NEES (3 = honest)':^20}",
        f"{'method':<52} {'cross':>9} {'along':>9} {'height':>9}   {'pos':>6} {'vel':>6} {'att':>6}",
    ]
    fixes = vision_fixes(stamps, lines, rig, sim.runway)
    sel = fixes.times >= final[0]
    truth_p, _, _ = truth_at(sim.truth, fixes.times[sel])
    out.append(_row("vision only (each frame solved alone)",
                    np.sqrt(np.mean((truth_p - fixes.position_w[sel]) ** 2, axis=0)), None))
    attitude = attitude_fixes(sim)
    timings = []
    for mode, title in MODES:
        result = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth,
                            FilterConfig(mode=mode), attitude=attitude)
        for label, history in ((title, result.epochs), ("  smoothed", result.smoothed)):
            whole = summarize(history, sim.truth)
            out.append(_row(label, summarize(history, sim.truth, window=final).rmse_position,
                            (whole.nees_position, whole.nees_velocity, whole.nees_attitude)))
        counts = result.updates.counts()
        used = sum(c.get("accepted", 0) for c in counts.values())
        gated = sum(c.get("gated", 0) for c in counts.values())
        timings.append(f"  {mode}: {used} updates, {gated} gated, filter "
                       f"{result.timings['filter_s']:.2f} s, smoother "
                       f"{result.timings.get('smoother_s', 0.0):.2f} s")
    free = Strapdown(sim.earth).integrate(sim.initial_state, sim.imu)
    drift = np.linalg.norm(free.final.position_w - sim.truth.final.position_w)
    out += ["", *timings, "",
            f"free INS from the true start after {sim.truth.t[-1]:.0f} s: {drift:.1f} m off",
            "NEES is the mean normalised squared error: about 3 when the covariance tells the "
            "truth (docs/BENCHMARKS.md has it over many seeds)."]
    return "\n".join(out)


def main() -> int:
    print(run())
    return 0
