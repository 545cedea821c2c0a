"""The approach simulator: truth, IMU samples and camera frames of a :class:`Scenario`.

Reusable library code (tests and tuning scripts call :func:`simulate`); ``runway-nav simulate``
will write its output to an MCAP log. Every random draw comes from the scenario's seed, each
stream from its own child generator so that changing, say, the pixel noise does not change the
IMU errors.

Outputs:

* truth at every IMU sample: position, velocity, attitude ``C_b^w`` of the IMU, and its biases;
* IMU samples, ideal (exactly consistent with the truth) and corrupted by the scenario's grade;
* per camera frame: exposure time and stamp (exposure + latency), the true camera pose, the true
  image corners (raw, distorted pixels) and lines (undistorted), and a noisy observation
  (corners and edge points with pixel noise, fitted lines) as a line detector would give.
  :meth:`Simulation.image` renders a frame's camera image on demand (:mod:`tools.sim.render`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from fusion.earth import EarthModel
from fusion.imu_model import ImuErrors, corrupt, preset
from fusion.ins import ImuSamples, NavState, Trajectory
from fusion.pipeline import AttitudeSeries
from tools.sim.observer import NoisyObservation, observe
from tools.sim.render import Renderer, designation
from tools.sim.scenario import Scenario
from tools.sim.trajectory import ApproachTrajectory, TruthSample
from vision.camera import Camera
from vision.lines import RunwayLines
from vision.pose import lines_from_pose
from vision.runway import Runway

#: Camera axes in the body (FRD) frame at zero mounting angles: looking forward, image down = body down.
_R_CB0 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class CameraFrame:
    """One camera frame. ``R_cw = C_w^c`` and ``position_w`` (camera centre) at the exposure."""

    index: int
    exposure_time: float
    stamp: float
    R_cw: NDArray[np.float64]
    position_w: NDArray[np.float64]
    corners_px: NDArray[np.float64]  # true raw (distorted) corners, NaN behind the camera
    lines: RunwayLines | None  # true lines (undistorted pixels); None if the threshold is behind
    observation: NoisyObservation | None  # None when a corner is behind the camera
    visible: bool  # both threshold corners in the image and the far corners ahead
    R_cw_end: NDArray[np.float64] | None = None  # the pose at the end of the exposure
    position_w_end: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class Simulation:
    """Everything :func:`simulate` produces for one scenario."""

    scenario: Scenario
    camera: Camera
    runway: Runway
    earth: EarthModel
    R_cb: NDArray[np.float64]  # body (IMU) to camera rotation, C_b^c
    lever_arm_b: NDArray[np.float64]  # camera centre in the body frame, m
    truth: Trajectory  # IMU states at the IMU sample times
    gyro_bias: NDArray[np.float64]  # (n, 3) rad/s, truth
    accel_bias: NDArray[np.float64]  # (n, 3) m/s², truth
    imu_ideal: ImuSamples
    imu: ImuSamples
    imu_errors: ImuErrors
    frames: list[CameraFrame]

    @cached_property
    def renderer(self) -> Renderer:
        """The camera images' renderer (:mod:`tools.sim.render`), built on first use."""
        return Renderer(self.camera, self.runway, self.scenario.render, self.scenario.seed,
                        designation(self.scenario.earth.runway_heading_deg))

    def image(self, frame: CameraFrame, rng: np.random.Generator | None = None) -> NDArray[np.uint8]:
        """The rendered raw image of ``frame``, blurred over its exposure; sensor noise from
        ``rng`` (default: one seeded by the scenario and the frame, so images are reproducible)."""
        rng = rng if rng is not None else np.random.default_rng([self.scenario.seed, 13, frame.index])
        return self.renderer.render(frame.R_cw, frame.position_w, rng, frame.R_cw_end,
                                    frame.position_w_end)

    @property
    def initial_state(self) -> NavState:
        return self.truth.state(0)


def camera_mounting(scenario: Scenario) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(R_cb, lever_arm_b)``: body-to-camera rotation and camera position in the body frame."""
    c = scenario.camera
    C_mount = Rotation.from_euler("ZYX", np.radians([c.mount_yaw_deg, c.mount_pitch_deg,
                                                     c.mount_roll_deg])).as_matrix()
    return _R_CB0 @ C_mount.T, np.asarray(c.lever_arm_m, float)


def build_camera(scenario: Scenario) -> Camera:
    c = scenario.camera
    return Camera.from_fov(c.width, c.height, c.hfov_deg,
                           np.asarray(c.distortion, float) if c.distortion else None)


def build_runway(scenario: Scenario) -> Runway:
    return scenario.runway.build()


def build_earth(scenario: Scenario) -> EarthModel:
    e = scenario.earth
    return EarthModel(e.latitude_deg, e.height_m, e.runway_heading_deg, e.earth_rotation,
                      e.spherical)


def ideal_imu(truth: TruthSample, earth: EarthModel) -> ImuSamples:
    """Angular rate ``ω_ib^b`` and specific force ``f^b`` exactly consistent with the truth."""
    w_ie = earth.omega_ie_w
    to_body = truth.rotation.inv()
    gyro = truth.omega_wb_b + to_body.apply(np.tile(w_ie, (len(truth.t), 1)))
    coriolis = 2.0 * np.cross(w_ie, truth.velocity_w)
    accel = to_body.apply(truth.acceleration_w - earth.gravity(truth.position_w) + coriolis)
    return ImuSamples(truth.t, gyro, accel)


def _imu_times(scenario: Scenario, rng: np.random.Generator) -> NDArray[np.float64]:
    rate = scenario.imu.rate_hz
    n = math.floor(scenario.duration_s * rate) + 1
    t = np.arange(n) / rate
    if scenario.imu.stamp_jitter_s > 0:
        t[1:] += rng.normal(0.0, scenario.imu.stamp_jitter_s, n - 1)
    return t


def simulate(scenario: Scenario | None = None, observe_frames: bool = True) -> Simulation:
    """Simulate ``scenario`` (default: the built-in default scenario)."""
    scenario = scenario if scenario is not None else Scenario()
    seeds = np.random.SeedSequence(scenario.seed).spawn(4)
    rng_time, rng_imu, rng_pix, _ = (np.random.default_rng(s) for s in seeds)
    camera, runway, earth = build_camera(scenario), build_runway(scenario), build_earth(scenario)
    R_cb, lever = camera_mounting(scenario)
    path = ApproachTrajectory(scenario)

    t_imu = _imu_times(scenario, rng_time)
    truth = path.evaluate(t_imu)
    imu_true = ideal_imu(truth, earth)
    grade = preset(scenario.imu.grade)
    if scenario.imu.bias_correlation_time_s is not None:
        grade = replace(grade, bias_correlation_time=scenario.imu.bias_correlation_time_s)
    fixed = (scenario.imu.gyro_turn_on_sigmas or None, scenario.imu.accel_turn_on_sigmas or None)
    imu_meas, errors = corrupt(imu_true, grade, rng_imu, fixed)
    traj = Trajectory(t_imu, truth.position_w, truth.velocity_w, truth.rotation.as_quat())

    c = scenario.camera
    t_exp = np.arange(0.0, scenario.duration_s + 1e-9, 1.0 / c.rate_hz)
    cam_truth = path.evaluate(t_exp)
    R_cw_all = R_cb @ cam_truth.rotation.inv().as_matrix()
    p_cam_all = cam_truth.position_w + cam_truth.rotation.apply(lever)
    end_truth = path.evaluate(t_exp + scenario.render.exposure_s)
    R_cw_end_all = R_cb @ end_truth.rotation.inv().as_matrix()
    p_cam_end_all = end_truth.position_w + end_truth.rotation.apply(lever)
    frames = []
    for k, (t_e, R_cw, p_cam) in enumerate(zip(t_exp, R_cw_all, p_cam_all, strict=True)):
        corners = camera.project(runway.corners_w, R_cw, p_cam, distort=True)
        depth = ((runway.corners_w - p_cam) @ R_cw.T)[:, 2]
        lines = lines_from_pose(camera, runway, R_cw, p_cam) if np.all(depth[:2] > 0) else None
        inside = ((corners[:2, 0] >= 0) & (corners[:2, 0] <= camera.width - 1)
                  & (corners[:2, 1] >= 0) & (corners[:2, 1] <= camera.height - 1))
        visible = bool(np.all(depth > 0) and np.all(inside))
        obs = None
        # observed while the runway is ahead: once the threshold leaves the bottom of the image
        # only the edges are seen (NoisyObservation.lines.threshold is None)
        if observe_frames and np.all(depth > 0):
            obs = observe(camera, runway, R_cw, p_cam, c.pixel_noise_px, rng_pix,
                          clip_to_image=True)
        frames.append(CameraFrame(k, float(t_e), float(t_e + c.latency_s), R_cw, p_cam, corners,
                                  lines, obs, visible, R_cw_end_all[k], p_cam_end_all[k]))
    return Simulation(scenario, camera, runway, earth, R_cb, lever, traj, errors.gyro_bias,
                      errors.accel_bias, imu_true, imu_meas, errors, frames)


def attitude_fixes(sim: Simulation, rate_hz: float = 10.0, sigma_rad: float = 2e-4,
                   rng: np.random.Generator | None = None) -> AttitudeSeries:
    """An external INS/AHRS attitude ``C_b^w`` at ``rate_hz``: the truth turned by white,
    isotropic errors of ``sigma_rad`` (world frame), with that covariance.

    A real AHRS error is time-correlated; white errors are what a filter that takes its
    covariance at face value assumes, so this is the consistent case.
    """
    rng = rng if rng is not None else np.random.default_rng([sim.scenario.seed, 7])
    t = np.arange(sim.truth.t[0], sim.truth.t[-1], 1.0 / rate_hz)
    truth = Slerp(sim.truth.t, sim.truth.rotation)(t)
    errors = Rotation.from_rotvec(rng.normal(0.0, sigma_rad, (len(t), 3)))
    return AttitudeSeries(t, (errors * truth).as_quat(),
                          np.repeat(np.eye(3)[None] * sigma_rad**2, len(t), axis=0))
