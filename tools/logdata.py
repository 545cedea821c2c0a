"""One recorded approach, read once: what ``runway-nav process`` and tuning scripts work on.

:func:`load_log` reads an MCAP log (:class:`data.mcap_reader.LogReader`: topics by type, damage
salvaged and reported) into arrays: the IMU samples, the camera frames (encoded images kept as
bytes, decoded on demand), the camera model from ``CameraInfo``, the camera-IMU mounting from
``/tf_static``, the log's own runway lines if it has them, and its ground truth if it has one.

Frames: the mounting is ``C_b^c`` (body = the IMU's frame, whatever it is: FRD or ROS FLU) and
the camera centre in the body frame; the truth is the IMU's pose in the runway frame ``w``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from data.errors import LogError
from data.events import CameraInfoEvent, ImageEvent, ImuEvent, PoseEvent, RunwayLinesEvent
from data.mcap_reader import (
    GROUND_TRUTH_PREFIX,
    LogReader,
    LogSummary,
    LogWarning,
    ReadReport,
    inspect_files,
)
from data.transforms import TransformTree
from fusion.ins import ImuSamples, Trajectory
from vision.camera import Camera
from vision.lines import RunwayLines


@dataclass
class LogData:
    """The streams of one log, in stamp order."""

    path: Path
    imu: ImuSamples | None
    imu_frame: str
    frame_stamps: NDArray[np.float64]
    images: list[ImageEvent | None]  # per frame; None where the frame has lines only
    log_lines: list[RunwayLines | None] | None  # the log's RunwayLines per frame, if any
    camera: Camera | None
    camera_frame: str
    mounting: tuple[NDArray[np.float64], NDArray[np.float64]] | None  # (C_b^c, lever arm in b)
    truth: Trajectory | None
    report: ReadReport
    selection: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return float(self.imu.t[-1] - self.imu.t[0]) if self.imu is not None and len(self.imu) else 0.0


def _truth_topic(summary: LogSummary, requested: dict[str, str]) -> dict[str, str]:
    """Ground truth: the requested pose topic, else the log's one ``/ground_truth/`` pose topic
    (odometry preferred: it has the same stamps at a higher rate in our logs)."""
    if "pose" in requested:
        return requested
    truth = sorted((t.topic for t in summary.of_kind("pose")
                    if t.topic.startswith(GROUND_TRUTH_PREFIX)),
                   key=lambda name: ("odometry" not in name, name))
    return {**requested, "pose": truth[0]} if truth else requested


def load_log(path: str | Path, topics: dict[str, str] | None = None) -> LogData:
    """Read ``path`` (see the module docstring). A log without IMU is a :class:`LogError`; a
    log without images or lines loads with a warning (the INS alone can run on it)."""
    from data.mcap_reader import resolve_log_path

    path = resolve_log_path(path)
    inspection = inspect_files(path)  # its warning, if it has to scan, reaches the caller
    requested = _truth_topic(inspection.summary, dict(topics or {}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)  # collected in the report
        reader = LogReader(path, topics=requested, required=("imu",), inspection=inspection)
        collected = _collect(reader)
    return _assemble(path, reader, collected)


@dataclass
class _Collected:
    imu: list[ImuEvent] = field(default_factory=list)
    images: list[ImageEvent] = field(default_factory=list)
    lines: list[RunwayLinesEvent] = field(default_factory=list)
    infos: list[CameraInfoEvent] = field(default_factory=list)
    poses: list[PoseEvent] = field(default_factory=list)
    tf: TransformTree = field(default_factory=TransformTree)


def _collect(reader: LogReader) -> _Collected:
    out = _Collected()
    for event in reader:
        if isinstance(event, ImuEvent):
            out.imu.append(event)
        elif isinstance(event, ImageEvent):
            if isinstance(event.data, memoryview):  # workers get a copy they can pickle
                event = _with_bytes(event)
            out.images.append(event)
        elif isinstance(event, RunwayLinesEvent):
            out.lines.append(event)
        elif isinstance(event, CameraInfoEvent):
            if not out.infos:
                out.infos.append(event)
        elif isinstance(event, PoseEvent):
            out.poses.append(event)
        elif hasattr(event, "parent"):
            try:
                out.tf.add(event)
            except LogError as exc:
                reader.report.warn(f"transform {event.parent} -> {event.child} ignored: {exc}")
    return out


def _with_bytes(event: ImageEvent) -> ImageEvent:
    from dataclasses import replace

    return replace(event, data=bytes(event.data))


def _assemble(path: Path, reader: LogReader, c: _Collected) -> LogData:
    notes: list[str] = []
    if not c.imu:
        raise LogError(f"{path}: no IMU samples (topic {reader.selection.get('imu', '?')} is empty)")
    imu = ImuSamples(np.array([e.stamp for e in c.imu]), np.array([e.gyro for e in c.imu]),
                     np.array([e.accel for e in c.imu]))
    imu_frame = c.imu[0].frame_id
    stamps, images, lines = _frames(c)
    if len(stamps) == 0:
        notes.append("the log has no camera images and no runway lines: the INS runs alone")
    camera = _camera(c.infos[0]) if c.infos else None
    if camera is None and images and any(i is not None for i in images):
        notes.append("no CameraInfo: give the intrinsics in the config ([camera])")
    camera_frame = next((e.frame_id for e in c.images), c.infos[0].frame_id if c.infos else "")
    mounting = _mounting(c.tf, imu_frame, camera_frame, notes)
    truth = _truth(c.poses)
    return LogData(path, imu, imu_frame, stamps, images, lines, camera, camera_frame, mounting,
                   truth, reader.report, dict(reader.selection), notes)


def _frames(c: _Collected) -> tuple[NDArray, list, list | None]:
    """Frame stamps (images, else lines), the image per frame and the log's lines per frame
    (matched to the image with the same stamp, within 1 ms)."""
    if c.images:
        stamps = np.array([e.stamp for e in c.images])
        images: list[ImageEvent | None] = list(c.images)
    else:
        stamps = np.array([e.stamp for e in c.lines])
        images = [None] * len(stamps)
    if not c.lines or len(stamps) == 0:
        return stamps, images, None
    line_t = np.array([e.stamp for e in c.lines])
    idx = np.clip(np.searchsorted(line_t, stamps), 0, len(line_t) - 1)
    out: list[RunwayLines | None] = []
    for k, t in enumerate(stamps):
        near = [j for j in (idx[k] - 1, idx[k]) if 0 <= j < len(line_t) and abs(line_t[j] - t) < 1e-3]
        out.append(RunwayLines.from_event(c.lines[near[0]]) if near else None)
    return stamps, images, out


def _camera(info: CameraInfoEvent) -> Camera:
    return Camera.from_calibration(info.K, info.width, info.height, info.D, info.distortion_model)


def _mounting(tf: TransformTree, imu_frame: str, camera_frame: str, notes: list[str]):
    if not camera_frame or not imu_frame:
        return None
    try:
        R_bc, t_b = tf.lookup(imu_frame, camera_frame)  # X_imu = R X_cam + t
    except LogError as exc:
        notes.append(f"no camera mounting from the transforms ({exc}); give it in the config")
        return None
    return R_bc.as_matrix().T, np.asarray(t_b, float)


def _truth(poses: list[PoseEvent]) -> Trajectory | None:
    if len(poses) < 2:
        return None
    t = np.array([p.stamp for p in poses])
    keep = np.concatenate([[True], np.diff(t) > 0])
    pos = np.array([p.position for p in poses])[keep]
    q = np.array([p.orientation for p in poses])[keep]
    t = t[keep]
    vel = np.gradient(pos, t, axis=0)
    return Trajectory(t, pos, vel, q)
