"""Write a :class:`tools.sim.simulator.Simulation` as an MCAP log, as a ROS 2 system would record it.

Topics (frame ids and the runway frame: ``docs/messages.md``):

| topic | type | content |
|---|---|---|
| ``/imu`` | sensor_msgs/Imu | corrupted IMU, frame ``imu_link`` (FRD) |
| ``/camera/image/compressed`` | sensor_msgs/CompressedImage | JPEG (or ``/camera/image_raw``, raw mono8) |
| ``/camera/camera_info`` | sensor_msgs/CameraInfo | intrinsics and distortion, each frame |
| ``/runway/lines`` | runway_nav/RunwayLines | the simulated detector's lines with covariances |
| ``/ground_truth/runway_lines`` | runway_nav/RunwayLines | true lines, undistorted pixels |
| ``/ground_truth/runway_corners`` | foxglove.ImageAnnotations | true corners, raw (distorted) pixels |
| ``/tf_static`` | tf2_msgs/TFMessage | base_link→imu_link, base_link→camera_optical, map→runway |
| ``/ground_truth/odometry`` | nav_msgs/Odometry | truth pose of imu_link in runway, twist in imu_link |
| ``/ground_truth/pose`` | geometry_msgs/PoseStamped | truth pose of imu_link in runway |

Stamps are the simulation time plus ``epoch`` (seconds since 1970), so that ROS tools show a
plausible date; the log time of each message is its stamp.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from data.mcap_writer import BASE_FRAME, CAMERA_FRAME, IMU_FRAME, RUNWAY_FRAME, LogWriter
from tools.sim.render import frame_truth
from tools.sim.simulator import Simulation

if TYPE_CHECKING:  # the product's command sits above the simulator
    from tools.process import ProcessConfig, ProcessResult

DEFAULT_EPOCH = 1_765_000_000.0  # 2025-12-06, an arbitrary recording date

#: body FRD (imu_link) in base_link FLU (REP-103): a half turn about x
R_FLU_FRD = Rotation.from_rotvec([np.pi, 0.0, 0.0])


def runway_to_enu(heading_deg: float) -> Rotation:
    """``C_w^ENU`` for a runway whose landing direction (-y_w) has true heading ``heading_deg``."""
    h = np.radians(heading_deg)
    x_w = np.array([np.cos(h), -np.sin(h), 0.0])  # right of the landing direction, in ENU
    y_w = -np.array([np.sin(h), np.cos(h), 0.0])  # back toward the approach
    z_w = np.array([0.0, 0.0, -1.0])  # down
    return Rotation.from_matrix(np.column_stack([x_w, y_w, z_w]))


def write_simulation(sim: Simulation, path: str | os.PathLike,
                     images: Literal["jpeg", "raw", "none"] = "jpeg",
                     epoch: float = DEFAULT_EPOCH, jpeg_quality: int | None = None,
                     simulated_lines: bool = True) -> None:
    """Write ``sim`` to ``path`` (atomically). Images are rendered (:meth:`Simulation.image`)
    unless ``images`` is ``"none"`` or the scenario's ``[render]`` is disabled; JPEG quality
    defaults to the scenario's. ``simulated_lines`` writes the simulated detector's lines
    (``/runway/lines``), which a log from a real camera does not have."""
    if not sim.scenario.render.enabled:
        images = "none"
    quality = jpeg_quality if jpeg_quality is not None else sim.scenario.render.jpeg_quality
    C_cb = Rotation.from_matrix(sim.R_cb.T)  # camera in body
    with LogWriter(path) as log:
        log.transforms("/tf_static", epoch, [
            (BASE_FRAME, IMU_FRAME, [0.0, 0.0, 0.0], R_FLU_FRD.as_quat()),
            (BASE_FRAME, CAMERA_FRAME, R_FLU_FRD.apply(sim.lever_arm_b),
             (R_FLU_FRD * C_cb).as_quat()),
            ("map", RUNWAY_FRAME, [0.0, 0.0, 0.0],
             runway_to_enu(sim.earth.runway_heading_deg).as_quat()),
        ])
        frames = iter(sim.frames)
        frame = next(frames, None)
        # ground truth at about 50 Hz; body-frame twist as nav_msgs/Odometry defines it
        truth_every = max(1, round(len(sim.truth.t) / max(sim.truth.t[-1], 1e-9) / 50.0))
        to_body = sim.truth.rotation.inv()
        v_body = to_body.apply(sim.truth.velocity_w)
        w_body = sim.imu_ideal.gyro - to_body.apply(np.tile(sim.earth.omega_ie_w,
                                                            (len(sim.truth.t), 1)))
        for i, t in enumerate(sim.imu.t):
            # camera frames whose stamp has come, in stamp order with the IMU
            while frame is not None and frame.stamp <= t:
                _write_frame(log, sim, frame, epoch, images, quality, simulated_lines)
                frame = next(frames, None)
            stamp = epoch + t
            log.imu("/imu", stamp, IMU_FRAME, sim.imu.gyro[i], sim.imu.accel[i])
            if i % truth_every == 0:
                q = sim.truth.quaternion[i]
                log.odometry("/ground_truth/odometry", stamp, RUNWAY_FRAME, IMU_FRAME,
                             sim.truth.position_w[i], q, v_body[i], w_body[i])
                log.pose_stamped("/ground_truth/pose", stamp, RUNWAY_FRAME,
                                 sim.truth.position_w[i], q)
        while frame is not None:
            _write_frame(log, sim, frame, epoch, images, quality, simulated_lines)
            frame = next(frames, None)


def _write_frame(log: LogWriter, sim: Simulation, frame, epoch: float, images: str,
                 jpeg_quality: int, simulated_lines: bool) -> None:
    cam = sim.camera
    stamp = epoch + frame.stamp
    log.camera_info("/camera/camera_info", stamp, CAMERA_FRAME, cam.K, cam.dist, cam.width,
                    cam.height)
    if images != "none":
        img = sim.image(frame)
        if images == "jpeg":
            log.compressed_image("/camera/image/compressed", stamp, CAMERA_FRAME, img,
                                 quality=jpeg_quality)
        else:
            log.raw_image("/camera/image_raw", stamp, CAMERA_FRAME, img)
    truth = frame_truth(cam, sim.runway, frame.R_cw, frame.position_w)
    if truth.lines is not None:
        log.runway_lines("/ground_truth/runway_lines", stamp, CAMERA_FRAME,
                         {name: (line.coeffs, None, 0) for name, line in truth.lines.items()})
    corners = truth.corners_raw[np.all(np.isfinite(truth.corners_raw), axis=1)]
    if len(corners):
        log.point_annotations("/ground_truth/runway_corners", stamp, corners)
    obs = frame.observation
    if simulated_lines and obs is not None and obs.lines is not None:
        lines = {name: (line.coeffs, line.cov, len(obs.edge_points.get(name, ())))
                 for name, line in obs.lines.items()}
        log.runway_lines("/runway/lines", stamp, CAMERA_FRAME, lines)


def process_simulation(sim: Simulation, config: ProcessConfig | None = None) -> ProcessResult:
    """``sim`` written as a log as a camera records one (JPEG images, no lines) in a temporary
    folder and processed as ``runway-nav process`` does (:func:`tools.process.process_log`),
    with ``config`` (a :class:`tools.process.ProcessConfig`; None: the default) and the
    simulation's runway: the benchmarks' way to the lines and filters a real log would get."""
    import dataclasses
    import tempfile
    from pathlib import Path

    from tools.process import ProcessConfig, RunwaySpec, process_log

    r = sim.runway
    config = dataclasses.replace(config if config is not None else ProcessConfig(),
                                 runway=RunwaySpec(2 * r.half_length, 2 * r.half_width))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "approach.mcap"
        write_simulation(sim, path, simulated_lines=False)
        return process_log(path, config)

