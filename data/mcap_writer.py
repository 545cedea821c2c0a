"""Write MCAP logs: simulated sensor logs and the product's results.

ROS 2 channels use ``ros2msg`` schemas (rosbags' definitions) and CDR messages (rosbags'
serializer); Foxglove channels use protobuf (``foxglove-schemas-protobuf``, schema registration by
mcap-protobuf-support); both go through one ``mcap.writer.Writer`` so a log can mix them.

Messages are built from rosbags' message dataclasses: a missing or misspelled field raises
instead of being written as a silent default. Frame ids and the runway frame are documented in
``docs/messages.md``. The file is written to a temporary name and renamed when complete
(:mod:`data.atomic`).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from numpy.typing import ArrayLike

from data.atomic import atomic_path
from data.errors import LogError
from data.ros_types import msg_class, msgdef, typestore

#: Frame ids written by runway-nav (docs/messages.md).
RUNWAY_FRAME = "runway"
IMU_FRAME = "imu_link"
BASE_FRAME = "base_link"
CAMERA_FRAME = "camera_optical"

_ZERO9 = np.zeros(9)


def _ns(stamp: float) -> int:
    if not (math.isfinite(stamp) and stamp >= 0):
        raise LogError(f"stamps must be finite and >= 0 s to be written, got {stamp!r}")
    return round(stamp * 1e9)


def ros_stamp(stamp: float) -> Any:
    ns = _ns(stamp)
    return msg_class("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000,
                                                     nanosec=ns % 1_000_000_000)


def header(stamp: float, frame_id: str) -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=ros_stamp(stamp), frame_id=frame_id)


def vector3(v: ArrayLike) -> Any:
    x, y, z = (float(c) for c in np.asarray(v, float).ravel())
    return msg_class("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def point(v: ArrayLike) -> Any:
    x, y, z = (float(c) for c in np.asarray(v, float).ravel())
    return msg_class("geometry_msgs/msg/Point")(x=x, y=y, z=z)


def quaternion(q: ArrayLike) -> Any:
    x, y, z, w = (float(c) for c in np.asarray(q, float).ravel())
    return msg_class("geometry_msgs/msg/Quaternion")(x=x, y=y, z=z, w=w)


def pose(position: ArrayLike, orientation: ArrayLike) -> Any:
    return msg_class("geometry_msgs/msg/Pose")(position=point(position),
                                               orientation=quaternion(orientation))


def _cov(cov: ArrayLike | None, n: int) -> np.ndarray:
    if cov is None:
        return np.zeros(n * n)
    c = np.asarray(cov, float)
    if c.shape != (n, n):
        raise LogError(f"covariance must be {n}x{n}, got {c.shape}")
    return c.ravel().copy()


#: Chunk size: a damaged chunk loses its messages, so it bounds what one flipped byte costs:
#: about 1 s of a 200 Hz IMU-only log and one frame (50 ms) of a 20 Hz 720p JPEG log, against
#: 60 s and 1.4 s with 4 MiB chunks, for 1 % more bytes (IMU only) and 0.2 ms more read time
#: per frame (docs/BENCHMARKS.md, "Log I/O": ``python -m tools.bench_io chunks``).
CHUNK_SIZE = 64 * 1024


class LogWriter:
    """An MCAP log being written; use as a context manager.

    >>> with LogWriter("out.mcap") as log:           # doctest: +SKIP
    ...     log.imu("/imu", t, "imu_link", gyro, accel)
    """

    def __init__(self, path: str | os.PathLike, chunk_size: int = CHUNK_SIZE,
                 compression: str = "zstd", profile: str = "ros2") -> None:
        self.path = Path(path)
        self._compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                             "none": CompressionType.NONE}[compression]
        self._chunk_size = chunk_size
        self._profile = profile
        self._stack: contextlib.ExitStack | None = None
        self._file = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._store = typestore()

    def __enter__(self) -> LogWriter:
        # the file closes before the atomic rename, which happens only if everything succeeded
        with contextlib.ExitStack() as stack:
            tmp = stack.enter_context(atomic_path(self.path))
            self._file = stack.enter_context(tmp.open("wb"))
            self._writer = Writer(self._file, chunk_size=self._chunk_size,
                                  compression=self._compression)
            self._writer.start(profile=self._profile, library="runway-nav")
            self._stack = stack.pop_all()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self._writer.finish()  # the summary and footer: a full disk fails here
            except BaseException:
                # close the handle, delete the partial file, keep any previous one
                if not self._stack.__exit__(*sys.exc_info()):
                    raise
                return
        self._stack.__exit__(exc_type, exc, tb)

    # --- channels -----------------------------------------------------------------------------

    def _channel(self, topic: str, schema_key: str, register) -> int:
        found = self._channels.get(topic)
        if found is not None:
            if found[1] != schema_key:
                raise LogError(f"topic {topic!r} carries {found[1]}, cannot write {schema_key}")
            return found[0]
        if schema_key not in self._schemas:
            self._schemas[schema_key] = register()
        encoding = "protobuf" if schema_key.startswith("protobuf:") else "cdr"
        cid = self._writer.register_channel(topic, encoding, self._schemas[schema_key])
        self._channels[topic] = (cid, schema_key)
        return cid

    def write_ros(self, topic: str, typename: str, message: Any, stamp: float,
                  log_time: float | None = None) -> None:
        """Write a rosbags message object at ``log_time`` (s; default ``stamp``, the time the
        message's header carries)."""
        cid = self._channel(topic, typename, lambda: self._writer.register_schema(
            typename, "ros2msg", msgdef(typename).encode()))
        data = self._store.serialize_cdr(message, typename)
        ns = _ns(stamp if log_time is None else log_time)
        self._writer.add_message(cid, log_time=ns, data=bytes(data), publish_time=ns)

    def write_protobuf(self, topic: str, message: Any, stamp: float) -> None:
        """Write a protobuf message (e.g. a ``foxglove_schemas_protobuf`` class)."""
        name = type(message).DESCRIPTOR.full_name
        cid = self._channel(topic, f"protobuf:{name}",
                            lambda: register_schema(self._writer, type(message)))
        ns = _ns(stamp)
        self._writer.add_message(cid, log_time=ns, data=message.SerializeToString(),
                                 publish_time=ns)

    # --- sensor messages ----------------------------------------------------------------------

    def imu(self, topic: str, stamp: float, frame_id: str, gyro: ArrayLike, accel: ArrayLike,
            gyro_cov: ArrayLike | None = None, accel_cov: ArrayLike | None = None,
            orientation: ArrayLike | None = None, orientation_cov: ArrayLike | None = None,
            log_time: float | None = None) -> None:
        """``sensor_msgs/Imu``; without ``orientation`` (x, y, z, w) its covariance[0] is -1, as
        REP-145 asks, else ``orientation_cov`` (3x3) is written with it. ``log_time`` as in
        :meth:`write_ros`."""
        if orientation is None:
            orientation_cov = _ZERO9.copy()
            orientation_cov[0] = -1.0
            orientation = [0.0, 0.0, 0.0, 1.0]
        else:
            if orientation_cov is None:
                raise LogError("an IMU orientation needs its covariance (orientation_cov)")
            orientation_cov = _cov(orientation_cov, 3)
        msg = msg_class("sensor_msgs/msg/Imu")(
            header=header(stamp, frame_id), orientation=quaternion(orientation),
            orientation_covariance=orientation_cov, angular_velocity=vector3(gyro),
            angular_velocity_covariance=_cov(gyro_cov, 3), linear_acceleration=vector3(accel),
            linear_acceleration_covariance=_cov(accel_cov, 3))
        self.write_ros(topic, "sensor_msgs/msg/Imu", msg, stamp, log_time)

    def compressed_image(self, topic: str, stamp: float, frame_id: str, image: np.ndarray,
                         fmt: str = "jpeg", quality: int = 90) -> None:
        ext = {"jpeg": ".jpg", "png": ".png"}.get(fmt)
        if ext is None:
            raise LogError(f"compressed image format must be jpeg or png, got {fmt!r}")
        params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == "jpeg" else []
        ok, buf = cv2.imencode(ext, image, params)
        if not ok:
            raise LogError(f"{topic}: could not encode the image as {fmt}")
        msg = msg_class("sensor_msgs/msg/CompressedImage")(
            header=header(stamp, frame_id), format=fmt, data=buf.ravel())
        self.write_ros(topic, "sensor_msgs/msg/CompressedImage", msg, stamp)

    def raw_image(self, topic: str, stamp: float, frame_id: str, image: np.ndarray,
                  encoding: str = "mono8") -> None:
        channels = {"mono8": 1, "mono16": 1, "rgb8": 3, "bgr8": 3}.get(encoding)
        if channels is None:
            raise LogError(f"raw encoding must be mono8, mono16, rgb8 or bgr8, got {encoding!r}")
        img = np.ascontiguousarray(image)
        h, w = img.shape[:2]
        msg = msg_class("sensor_msgs/msg/Image")(
            header=header(stamp, frame_id), height=h, width=w, encoding=encoding,
            is_bigendian=0, step=w * channels * img.dtype.itemsize,
            data=img.view(np.uint8).ravel())
        self.write_ros(topic, "sensor_msgs/msg/Image", msg, stamp)

    def camera_info(self, topic: str, stamp: float, frame_id: str, K: ArrayLike, D: ArrayLike,
                    width: int, height: int) -> None:
        """``sensor_msgs/CameraInfo``: ``plumb_bob`` for up to 5 coefficients, else
        ``rational_polynomial`` (8)."""
        D = np.asarray(D, float).ravel()
        if D.size > 8:
            raise LogError("CameraInfo holds at most 8 distortion coefficients")
        model = "plumb_bob" if D.size <= 5 else "rational_polynomial"
        D = np.pad(D, (0, (5 if model == "plumb_bob" else 8) - D.size))
        K = np.asarray(K, float).reshape(3, 3)
        P = np.hstack([K, np.zeros((3, 1))])
        roi = msg_class("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0,
                                                            width=0, do_rectify=False)
        msg = msg_class("sensor_msgs/msg/CameraInfo")(
            header=header(stamp, frame_id), height=int(height), width=int(width),
            distortion_model=model, d=D, k=K.ravel().copy(), r=np.eye(3).ravel(),
            p=P.ravel().copy(), binning_x=0, binning_y=0, roi=roi)
        self.write_ros(topic, "sensor_msgs/msg/CameraInfo", msg, stamp)

    def transforms(self, topic: str, stamp: float,
                   transforms: Iterable[tuple[str, str, ArrayLike, ArrayLike]]) -> None:
        """``tf2_msgs/TFMessage``: (parent, child, translation, quaternion xyzw), tf2 sense."""
        items = [msg_class("geometry_msgs/msg/TransformStamped")(
            header=header(stamp, parent), child_frame_id=child,
            transform=msg_class("geometry_msgs/msg/Transform")(translation=vector3(t),
                                                               rotation=quaternion(q)))
            for parent, child, t, q in transforms]
        self.write_ros(topic, "tf2_msgs/msg/TFMessage",
                       msg_class("tf2_msgs/msg/TFMessage")(transforms=items), stamp)

    def pose_stamped(self, topic: str, stamp: float, frame_id: str, position: ArrayLike,
                     orientation: ArrayLike) -> None:
        msg = msg_class("geometry_msgs/msg/PoseStamped")(header=header(stamp, frame_id),
                                                          pose=pose(position, orientation))
        self.write_ros(topic, "geometry_msgs/msg/PoseStamped", msg, stamp)

    def pose_with_covariance(self, topic: str, stamp: float, frame_id: str, position: ArrayLike,
                             orientation: ArrayLike, covariance: ArrayLike) -> None:
        """``PoseWithCovarianceStamped``; ``covariance`` 6x6 in ROS order (x, y, z, rx, ry, rz),
        rotation part about the axes of ``frame_id``."""
        pwc = msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=pose(position, orientation), covariance=_cov(covariance, 6))
        msg = msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
            header=header(stamp, frame_id), pose=pwc)
        self.write_ros(topic, "geometry_msgs/msg/PoseWithCovarianceStamped", msg, stamp)

    def odometry(self, topic: str, stamp: float, frame_id: str, child_frame_id: str,
                 position: ArrayLike, orientation: ArrayLike, linear_velocity_child: ArrayLike,
                 angular_velocity_child: ArrayLike, pose_cov: ArrayLike | None = None,
                 twist_cov: ArrayLike | None = None) -> None:
        """``nav_msgs/Odometry``: pose in ``frame_id``, twist in ``child_frame_id`` (ROS rule)."""
        pwc = msg_class("geometry_msgs/msg/PoseWithCovariance")(
            pose=pose(position, orientation), covariance=_cov(pose_cov, 6))
        twc = msg_class("geometry_msgs/msg/TwistWithCovariance")(
            twist=msg_class("geometry_msgs/msg/Twist")(linear=vector3(linear_velocity_child),
                                                       angular=vector3(angular_velocity_child)),
            covariance=_cov(twist_cov, 6))
        msg = msg_class("nav_msgs/msg/Odometry")(header=header(stamp, frame_id),
                                                 child_frame_id=child_frame_id, pose=pwc,
                                                 twist=twc)
        self.write_ros(topic, "nav_msgs/msg/Odometry", msg, stamp)

    def runway_lines(self, topic: str, stamp: float, frame_id: str,
                     lines: dict[str, tuple[ArrayLike, ArrayLike | None, int]],
                     quality: float = 1.0) -> None:
        """``runway_nav/msg/RunwayLines``: ``lines`` maps left/right[/threshold][/far_end] to
        (coefficients a, b, c; 2x2 (theta, rho) covariance or None; number of points). A
        threshold not given (out of view) is written as the zero line."""
        cls = msg_class("runway_nav/msg/RunwayLine")

        def line(name: str) -> Any:
            if name not in lines:
                return cls(a=0.0, b=0.0, c=0.0, covariance=np.zeros(4), num_points=0)
            coeffs, cov, n = lines[name]
            a, b, c = (float(v) for v in np.asarray(coeffs, float))
            return cls(a=a, b=b, c=c, covariance=_cov(cov, 2), num_points=int(n))

        missing = {"left", "right"} - set(lines)
        if missing:
            raise LogError(f"runway lines need left and right; missing {sorted(missing)}")
        msg = msg_class("runway_nav/msg/RunwayLines")(
            header=header(stamp, frame_id), left=line("left"), right=line("right"),
            threshold=line("threshold"), has_far_end="far_end" in lines, far_end=line("far_end"),
            quality=float(quality))
        self.write_ros(topic, "runway_nav/msg/RunwayLines", msg, stamp)

    def filter_diagnostics(self, topic: str, stamp: float, measurement: str,
                           innovation: Sequence[float], innovation_variance: Sequence[float],
                           nis: float, accepted: bool, reason: str = "") -> None:
        msg = msg_class("runway_nav/msg/FilterDiagnostics")(
            header=header(stamp, RUNWAY_FRAME), measurement=measurement,
            innovation=np.asarray(innovation, float), innovation_variance=np.asarray(
                innovation_variance, float), nis=float(nis), dof=len(innovation),
            accepted=bool(accepted), reason=reason)
        self.write_ros(topic, "runway_nav/msg/FilterDiagnostics", msg, stamp)

    def point_annotations(self, topic: str, stamp: float, points: ArrayLike,
                          color: tuple[float, float, float, float] = (0.2, 1.0, 0.2, 1.0),
                          size: float = 6.0) -> None:
        """``foxglove.ImageAnnotations``: points (pixels ``(u, v)``) drawn over the image."""
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
        from foxglove_schemas_protobuf.Point2_pb2 import Point2
        from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
        from google.protobuf.timestamp_pb2 import Timestamp

        ns = _ns(stamp)
        ts = Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)
        pts = np.asarray(points, float).reshape(-1, 2)
        c = Color(r=color[0], g=color[1], b=color[2], a=color[3])
        ann = PointsAnnotation(timestamp=ts, type=PointsAnnotation.Type.POINTS,
                               points=[Point2(x=float(u), y=float(v)) for u, v in pts],
                               outline_color=c, fill_color=c, thickness=size)
        self.write_protobuf(topic, ImageAnnotations(points=[ann]), stamp)

    def line_annotations(self, topic: str, stamp: float, segments: Sequence[tuple[ArrayLike, ArrayLike]],
                         color: tuple[float, float, float, float] = (1.0, 0.2, 0.2, 1.0),
                         thickness: float = 2.0) -> None:
        """``foxglove.ImageAnnotations``: line segments (pixel end points) Foxglove draws over
        the image with the same stamp."""
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
        from foxglove_schemas_protobuf.Point2_pb2 import Point2
        from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
        from google.protobuf.timestamp_pb2 import Timestamp

        ns = _ns(stamp)
        ts = Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)
        points = [PointsAnnotation(timestamp=ts, type=PointsAnnotation.Type.LINE_LIST,
                                   points=[Point2(x=float(p[0]), y=float(p[1]))
                                           for seg in segments for p in seg],
                                   outline_color=Color(r=color[0], g=color[1], b=color[2],
                                                       a=color[3]),
                                   thickness=thickness)]
        self.write_protobuf(topic, ImageAnnotations(points=points), stamp)
