"""Typed, time-stamped events read from a log: what the rest of the product consumes.

Every event carries ``stamp`` (sensor time, seconds: the message's ``header.stamp`` or Foxglove
``timestamp``, not the log time), ``topic`` and ``frame_id``. Images keep their encoded bytes and
decode only when asked (:meth:`ImageEvent.gray`), one frame at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from data.errors import LogError


@dataclass(frozen=True, slots=True)
class ImuEvent:
    """``sensor_msgs/Imu``: angular rate (rad/s) and specific force (m/s²) in ``frame_id``.

    ``orientation`` (x, y, z, w) and its 3x3 ``orientation_cov`` (rad², about the fixed frame's
    axes) are set only where the message carries an attitude: ``orientation_covariance[0] != -1``
    (REP-145), as an aircraft INS/AHRS does; the fixed frame is the publisher's (often ENU).
    """

    stamp: float
    topic: str
    frame_id: str
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]
    orientation: NDArray[np.float64] | None = None
    orientation_cov: NDArray[np.float64] | None = None


#: Encodings of raw images we decode, with their numpy dtype and channel count.
RAW_ENCODINGS = {"mono8": (np.uint8, 1), "mono16": (np.uint16, 1), "rgb8": (np.uint8, 3),
                 "bgr8": (np.uint8, 3), "8UC1": (np.uint8, 1), "16UC1": (np.uint16, 1)}
COMPRESSED_FORMATS = ("jpeg", "png")


@dataclass(frozen=True, slots=True)
class ImageEvent:
    """A camera image, compressed (``encoding`` 'jpeg' or 'png') or raw (``RAW_ENCODINGS``)."""

    stamp: float
    topic: str
    frame_id: str
    encoding: str
    data: bytes | memoryview | NDArray[np.uint8]
    width: int = 0  # raw images only
    height: int = 0
    step: int = 0
    big_endian: bool = False

    @property
    def compressed(self) -> bool:
        return self.encoding in COMPRESSED_FORMATS

    def gray(self) -> NDArray:
        """Decode to a single-channel image (uint8, or uint16 for 16-bit raw)."""
        buf = np.frombuffer(self.data, np.uint8)
        if self.compressed:
            img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise LogError(f"{self.topic} at t = {self.stamp:.6f}: {self.encoding} image does "
                               "not decode")
            return img
        if self.encoding not in RAW_ENCODINGS:
            raise LogError(f"{self.topic} at t = {self.stamp:.6f}: raw encoding {self.encoding!r} "
                           f"is not one we decode ({', '.join(RAW_ENCODINGS)}; or jpeg, png)")
        dtype, channels = RAW_ENCODINGS[self.encoding]
        itemsize = np.dtype(dtype).itemsize
        row = self.width * channels * itemsize
        if self.step < row or len(buf) < self.step * self.height:
            raise LogError(f"{self.topic} at t = {self.stamp:.6f}: {self.width}x{self.height} "
                           f"{self.encoding} image needs {row * self.height} bytes, has {len(buf)}")
        rows = buf[: self.step * self.height].reshape(self.height, self.step)[:, :row]
        img = np.ascontiguousarray(rows).view(
            np.dtype(dtype).newbyteorder(">" if self.big_endian else "<")
        ).reshape(self.height, self.width, channels)
        if channels == 1:
            return img[:, :, 0].astype(dtype, copy=False)
        code = cv2.COLOR_RGB2GRAY if self.encoding == "rgb8" else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(img, code)


@dataclass(frozen=True, slots=True)
class CameraInfoEvent:
    """``sensor_msgs/CameraInfo`` / ``foxglove.CameraCalibration``."""

    stamp: float
    topic: str
    frame_id: str
    width: int
    height: int
    K: NDArray[np.float64]
    D: NDArray[np.float64]
    distortion_model: str


@dataclass(frozen=True, slots=True)
class TransformEvent:
    """One transform: ``child`` expressed in ``parent`` (translation m, quaternion x, y, z, w),
    i.e. ``X_parent = R X_child + t``, as in tf2."""

    stamp: float
    topic: str
    parent: str
    child: str
    translation: NDArray[np.float64]
    rotation: NDArray[np.float64]
    static: bool

    @property
    def frame_id(self) -> str:
        return self.parent


@dataclass(frozen=True, slots=True)
class PoseEvent:
    """Ground truth or an estimate: pose of ``child_frame_id`` in ``frame_id``; optional 6x6
    covariance (ROS order x, y, z, rot x, rot y, rot z) and twist (in the child frame)."""

    stamp: float
    topic: str
    frame_id: str
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    child_frame_id: str = ""
    covariance: NDArray[np.float64] | None = None
    linear_velocity: NDArray[np.float64] | None = None
    angular_velocity: NDArray[np.float64] | None = None


@dataclass(frozen=True, slots=True)
class LineData:
    """One image line of ``runway_nav/msg/RunwayLine``: ``coeffs`` (a, b, c), ``cov`` 2x2 of
    (theta, rho) or None, ``num_points``."""

    coeffs: NDArray[np.float64]
    cov: NDArray[np.float64] | None
    num_points: int = 0


@dataclass(frozen=True, slots=True)
class RunwayLinesEvent:
    """``runway_nav/msg/RunwayLines``: the lines of one image (``threshold`` is None where it is
    out of view, ``far_end`` where it is not seen).
    ``vision.lines.RunwayLines.from_event`` turns it into the solver's input."""

    stamp: float
    topic: str
    frame_id: str
    left: LineData
    right: LineData
    threshold: LineData | None
    far_end: LineData | None
    quality: float


Event = ImuEvent | ImageEvent | CameraInfoEvent | TransformEvent | PoseEvent | RunwayLinesEvent
