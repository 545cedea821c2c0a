"""Decoded messages -> typed events, one adapter per message type (ROS 2 and Foxglove).

The adapter table is keyed by schema name; :data:`KINDS` says which event kind each schema
yields, which is how topics are found by type.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from data.decoders import normalize_ros_type
from data.events import (
    CameraInfoEvent,
    ImageEvent,
    ImuEvent,
    LineData,
    PoseEvent,
    RunwayLinesEvent,
    TransformEvent,
)


class NonFiniteSample(ValueError):
    """A message whose numbers are NaN or Inf: the reader counts and drops it."""

    def __init__(self, stamp: float) -> None:
        super().__init__(f"non-finite sample at t = {stamp!r}")
        self.stamp = stamp


def ros_time(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def foxglove_time(ts: Any) -> float:
    return ts.seconds + ts.nanos * 1e-9


def _vec(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], float)


def _quat(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], float)


def _imu(m: Any, topic: str) -> ImuEvent:
    w, f = m.angular_velocity, m.linear_acceleration
    stamp = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
    gx, gy, gz, ax, ay, az = w.x, w.y, w.z, f.x, f.y, f.z
    if not math.isfinite(gx + gy + gz + ax + ay + az):  # NaN and Inf propagate through a sum
        raise NonFiniteSample(stamp)
    orientation = orientation_cov = None
    cov = m.orientation_covariance
    if cov[0] != -1.0:
        q = m.orientation
        orientation = np.array((q.x, q.y, q.z, q.w))
        orientation_cov = np.asarray(cov, float).reshape(3, 3)
        norm = float(np.linalg.norm(orientation))
        if not (np.all(np.isfinite(orientation_cov)) and math.isfinite(norm) and norm > 0.5):
            # an attitude that cannot be used: keep the rates, drop the attitude
            orientation = orientation_cov = None
        else:
            orientation = orientation / norm
    return ImuEvent(stamp, topic, m.header.frame_id, np.array((gx, gy, gz)),
                    np.array((ax, ay, az)), orientation, orientation_cov)


def _finite_pose(adapter: Callable[[Any, str], PoseEvent]) -> Callable[[Any, str], PoseEvent]:
    def checked(m: Any, topic: str) -> PoseEvent:
        event = adapter(m, topic)
        if not (np.all(np.isfinite(event.position)) and np.all(np.isfinite(event.orientation))):
            raise NonFiniteSample(event.stamp)
        return event
    return checked


def _compressed(m: Any, topic: str) -> ImageEvent:
    fmt = m.format.lower()
    # ROS formats look like "jpeg", "png" or "bgr8; jpeg compressed bgr8"
    enc = "png" if "png" in fmt else "jpeg"
    return ImageEvent(ros_time(m.header.stamp), topic, m.header.frame_id, enc, m.data)


def _raw(m: Any, topic: str) -> ImageEvent:
    return ImageEvent(ros_time(m.header.stamp), topic, m.header.frame_id, m.encoding, m.data,
                      int(m.width), int(m.height), int(m.step), bool(m.is_bigendian))


class InvalidCalibration(ValueError):
    """A camera calibration no camera model can be built from: the reader drops it, with a
    warning that names the topic."""


def _checked(event: CameraInfoEvent) -> CameraInfoEvent:
    K, D = event.K, event.D
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
        raise InvalidCalibration("K or D holds NaN or Inf")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1.0):
        raise InvalidCalibration(f"K has no positive focal lengths (fx={K[0, 0]}, fy={K[1, 1]}, "
                                 f"K[2,2]={K[2, 2]}): an unset calibration")
    if event.width <= 0 or event.height <= 0:
        raise InvalidCalibration(f"image size {event.width}x{event.height}")
    return event


def _camera_info(m: Any, topic: str) -> CameraInfoEvent:
    return _checked(CameraInfoEvent(ros_time(m.header.stamp), topic, m.header.frame_id,
                                    int(m.width), int(m.height),
                                    np.asarray(m.k, float).reshape(3, 3), np.asarray(m.d, float),
                                    m.distortion_model))


def _tf(m: Any, topic: str) -> list[TransformEvent]:
    static = topic.endswith("tf_static")
    return [TransformEvent(ros_time(t.header.stamp), topic, t.header.frame_id, t.child_frame_id,
                           _vec(t.transform.translation), _quat(t.transform.rotation), static)
            for t in m.transforms]


def _pose_stamped(m: Any, topic: str) -> PoseEvent:
    return PoseEvent(ros_time(m.header.stamp), topic, m.header.frame_id, _vec(m.pose.position),
                     _quat(m.pose.orientation))


def _pose_cov(m: Any, topic: str) -> PoseEvent:
    p = m.pose
    return PoseEvent(ros_time(m.header.stamp), topic, m.header.frame_id, _vec(p.pose.position),
                     _quat(p.pose.orientation), covariance=np.asarray(p.covariance).reshape(6, 6))


def _odometry(m: Any, topic: str) -> PoseEvent:
    p, tw = m.pose, m.twist.twist
    return PoseEvent(ros_time(m.header.stamp), topic, m.header.frame_id, _vec(p.pose.position),
                     _quat(p.pose.orientation), m.child_frame_id,
                     np.asarray(p.covariance).reshape(6, 6), _vec(tw.linear), _vec(tw.angular))


def _line(line: Any) -> LineData:
    cov = np.asarray(line.covariance, float).reshape(2, 2)
    return LineData(np.array([line.a, line.b, line.c]), cov if cov.any() else None,
                    int(line.num_points))


def _runway_lines(m: Any, topic: str) -> RunwayLinesEvent:
    seen = m.threshold.a != 0.0 or m.threshold.b != 0.0 or m.threshold.c != 0.0
    return RunwayLinesEvent(ros_time(m.header.stamp), topic, m.header.frame_id, _line(m.left),
                            _line(m.right), _line(m.threshold) if seen else None,
                            _line(m.far_end) if m.has_far_end else None, float(m.quality))


def _fg_compressed(m: Any, topic: str) -> ImageEvent:
    enc = "png" if "png" in m.format.lower() else "jpeg"
    return ImageEvent(foxglove_time(m.timestamp), topic, m.frame_id, enc, m.data)


def _fg_raw(m: Any, topic: str) -> ImageEvent:
    return ImageEvent(foxglove_time(m.timestamp), topic, m.frame_id, m.encoding, m.data,
                      int(m.width), int(m.height), int(m.step), False)


def _fg_calibration(m: Any, topic: str) -> CameraInfoEvent:
    return _checked(CameraInfoEvent(foxglove_time(m.timestamp), topic, m.frame_id, int(m.width),
                                    int(m.height), np.asarray(m.K, float).reshape(3, 3),
                                    np.asarray(m.D, float), m.distortion_model))


def _fg_transform(t: Any, topic: str) -> TransformEvent:
    return TransformEvent(foxglove_time(t.timestamp), topic, t.parent_frame_id, t.child_frame_id,
                          _vec(t.translation), _quat(t.rotation), topic.endswith("tf_static"))


def _fg_transforms(m: Any, topic: str) -> list[TransformEvent]:
    return [_fg_transform(t, topic) for t in m.transforms]


def _fg_pose(m: Any, topic: str) -> PoseEvent:
    return PoseEvent(foxglove_time(m.timestamp), topic, m.frame_id, _vec(m.pose.position),
                     _quat(m.pose.orientation))


Adapter = Callable[[Any, str], Any]

#: schema name -> (event kind, adapter)
ADAPTERS: dict[str, tuple[str, Adapter]] = {
    "sensor_msgs/msg/Imu": ("imu", _imu),
    "sensor_msgs/msg/CompressedImage": ("image", _compressed),
    "sensor_msgs/msg/Image": ("image", _raw),
    "sensor_msgs/msg/CameraInfo": ("camera_info", _camera_info),
    "tf2_msgs/msg/TFMessage": ("transform", _tf),
    "geometry_msgs/msg/PoseStamped": ("pose", _finite_pose(_pose_stamped)),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", _finite_pose(_pose_cov)),
    "nav_msgs/msg/Odometry": ("pose", _finite_pose(_odometry)),
    "runway_nav/msg/RunwayLines": ("runway_lines", _runway_lines),
    "foxglove.CompressedImage": ("image", _fg_compressed),
    "foxglove.RawImage": ("image", _fg_raw),
    "foxglove.CameraCalibration": ("camera_info", _fg_calibration),
    "foxglove.FrameTransform": ("transform", _fg_transform),
    "foxglove.FrameTransforms": ("transform", _fg_transforms),
    "foxglove.PoseInFrame": ("pose", _finite_pose(_fg_pose)),
}

KINDS = ("imu", "image", "camera_info", "transform", "pose", "runway_lines")


def adapter_for(schema_name: str) -> tuple[str, Adapter] | None:
    return ADAPTERS.get(schema_name) or ADAPTERS.get(normalize_ros_type(schema_name))
