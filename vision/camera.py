"""Pinhole camera with OpenCV distortion, and its two intrinsic-matrix forms.

The paper writes the projection (eq. 6-7) with a 3x4 matrix ``K~`` whose rows produce the image
*row* first, ``(r, c, 1)``, and assumes square pixels (one ``f/d``). OpenCV writes the same camera as
the 3x3 ``K`` producing ``(u, v, 1) = (col, row, 1)``. Both are provided; everything else in the
package uses OpenCV's pixel order ``(u, v)`` for point arrays, because every OpenCV call does.
Pixel centres are at integer coordinates, the centre of the top-left pixel is (0, 0).

Straight world lines are straight only in *undistorted* pixel coordinates: detect edge points in
the raw image, :meth:`Camera.undistort` them, then fit lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.errors import InvalidInputError

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)


@dataclass(frozen=True)
class Camera:
    """Intrinsics of a pinhole camera, optionally distorted (OpenCV model).

    Parameters
    ----------
    fx, fy
        Focal lengths in pixels (``f/d`` in the paper; they may differ: non-square pixels).
    cx, cy
        Principal point in pixels, column and row (the paper's ``c_c`` and ``c_r``).
    width, height
        Image size in pixels.
    dist
        OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, ...]]])``; empty for
        none. ROS ``plumb_bob`` is the 5-vector, ``rational_polynomial`` the 8-vector.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError(f"camera intrinsics must be finite, got {values}")
        if self.fx <= 0 or self.fy <= 0:
            raise InvalidInputError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise InvalidInputError(f"image size must be positive, got {self.width}x{self.height}")
        dist = np.asarray(self.dist, float).ravel()
        if dist.size not in _DIST_LENGTHS:
            raise InvalidInputError(
                f"OpenCV takes {', '.join(map(str, _DIST_LENGTHS[1:]))} distortion coefficients, "
                f"got {dist.size}"
            )
        if not np.all(np.isfinite(dist)):
            raise InvalidInputError("distortion coefficients must be finite")
        object.__setattr__(self, "dist", dist)

    @classmethod
    def from_fov(
        cls, width: int, height: int, hfov_deg: float, dist: ArrayLike | None = None
    ) -> Camera:
        """Square-pixel camera with the principal point at the image centre."""
        if not 0.0 < hfov_deg < 180.0:
            raise InvalidInputError(f"horizontal field of view must be in (0, 180) deg, got {hfov_deg}")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height,
                   np.zeros(0) if dist is None else np.asarray(dist, float))

    @classmethod
    def from_paper(cls, f: float, d: float, c_r: float, c_c: float, width: int, height: int) -> Camera:
        """Camera from the paper's eq. (7) parameters: principal distance ``f`` and pixel pitch ``d``
        (same units), principal point ``(c_r, c_c)`` as (row, column)."""
        return cls(f / d, f / d, c_c, c_r, width, height)

    @classmethod
    def from_matrix(cls, K: ArrayLike, width: int, height: int, dist: ArrayLike | None = None) -> Camera:
        """Camera from an OpenCV 3x3 ``K`` (zero skew)."""
        K = np.asarray(K, float)
        if K.shape != (3, 3):
            raise InvalidInputError(f"K must be 3x3, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9 * K[0, 0]:
            raise InvalidInputError("skewed intrinsics (K[0,1] != 0) are not supported")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height,
                   np.zeros(0) if dist is None else np.asarray(dist, float))

    @classmethod
    def from_calibration(cls, K: ArrayLike, width: int, height: int, D: ArrayLike = (),
                         distortion_model: str = "plumb_bob") -> Camera:
        """From a ROS ``CameraInfo`` / Foxglove ``CameraCalibration``: ``plumb_bob`` takes OpenCV's
        5 coefficients, ``rational_polynomial`` its 8; an empty ``D`` means no distortion."""
        D = np.asarray(D, float).ravel()
        if distortion_model not in ("plumb_bob", "rational_polynomial", "") and D.any():
            raise InvalidInputError(f"distortion model {distortion_model!r} is not supported "
                                    "(plumb_bob, rational_polynomial)")
        if not D.any():
            D = np.zeros(0)
        return cls.from_matrix(np.asarray(K, float).reshape(3, 3), width, height, D)

    @property
    def K(self) -> NDArray[np.float64]:
        """OpenCV intrinsic matrix, ``(u, v, 1)^T ~ K X_c``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K_paper(self) -> NDArray[np.float64]:
        """The paper's 3x4 ``K~`` (eq. 7), ``(r, c, 1)^T ~ K~ [X_c; 1]``, generalised to fx != fy."""
        return np.array(
            [[0.0, self.fy, self.cy, 0.0], [self.fx, 0.0, self.cx, 0.0], [0.0, 0.0, 1.0, 0.0]]
        )

    @property
    def is_distorted(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def ideal(self) -> Camera:
        """The same camera without distortion (the model the line solver works in)."""
        return Camera(self.fx, self.fy, self.cx, self.cy, self.width, self.height)

    def project_camera(self, points_c: ArrayLike, distort: bool = True) -> NDArray[np.float64]:
        """Project points given in the camera frame to pixels ``(u, v)``.

        Points at or behind the camera (z <= 0) give NaN rather than a mirrored image.
        """
        pts = np.asarray(points_c, float).reshape(-1, 3)
        z = pts[:, 2]
        out = np.full((len(pts), 2), np.nan)
        front = z > 0
        if not np.any(front):
            return out
        if distort and self.is_distorted:
            proj, _ = cv2.projectPoints(pts[front], np.zeros(3), np.zeros(3), self.K, self.dist)
            out[front] = proj.reshape(-1, 2)
        else:
            p = pts[front]
            out[front, 0] = self.fx * p[:, 0] / p[:, 2] + self.cx
            out[front, 1] = self.fy * p[:, 1] / p[:, 2] + self.cy
        return out

    def project(
        self, points_w: ArrayLike, R_cw: ArrayLike, position_w: ArrayLike, distort: bool = True
    ) -> NDArray[np.float64]:
        """Project runway-frame points with the camera pose ``(R_cw, position_w)``.

        ``R_cw`` = C_w^c maps runway to camera coordinates; ``position_w`` is the camera centre in
        the runway frame (the paper's ``-T'``, eq. 8).
        """
        pts = np.asarray(points_w, float).reshape(-1, 3)
        points_c = (pts - np.asarray(position_w, float)) @ np.asarray(R_cw, float).T
        return self.project_camera(points_c, distort=distort)

    def in_image(self, pixels: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which pixels ``(..., 2)`` (raw) lie inside the image, ``margin`` px from its border
        at least (pixel centres 0 to width - 1; NaN is outside)."""
        px = np.asarray(pixels, float)
        return ((px[..., 0] >= margin) & (px[..., 0] <= self.width - 1 - margin)
                & (px[..., 1] >= margin) & (px[..., 1] <= self.height - 1 - margin))

    def undistort(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Distorted pixels to ideal (pinhole) pixels of the same ``K``."""
        px = np.asarray(pixels, float).reshape(-1, 2)
        if not self.is_distorted or len(px) == 0:
            return px.copy()
        # OpenCV's default stops after 5 fixed-point iterations (~0.1 px at the image corners)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        out = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.dist, None, None, self.K,
                                  criteria)
        return out.reshape(-1, 2)

    def rays(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Camera-frame directions ``(x/z, y/z, 1)`` of (distorted) pixels."""
        ideal = self.undistort(pixels)
        return np.column_stack(
            [(ideal[:, 0] - self.cx) / self.fx, (ideal[:, 1] - self.cy) / self.fy, np.ones(len(ideal))]
        )
