"""A simple synthetic camera image of the runway, for simulated logs.

Sky above the horizon, ground below, the runway as a darker surface with bright edge and
threshold stripes, drawn through the camera's distortion (OpenCV). Enough for logs, viewers and
the line-detection work to start from; a realistic renderer comes with the detection issue.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera import Camera
from vision.runway import LINE_CORNERS, Runway

_SKY, _GROUND, _RUNWAY, _PAINT = 200, 95, 60, 235


def _polyline(camera: Camera, R_cw: NDArray, p: NDArray, a: NDArray, b: NDArray,
              n: int = 64) -> NDArray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = camera.project(a + s * (b - a), R_cw, p, distort=True)
    return pts[np.all(np.isfinite(pts), axis=1)]


def render(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray,
           rng: np.random.Generator | None = None, noise: float = 2.0) -> NDArray[np.uint8]:
    """Grey-level image (height, width) of the runway seen from ``(R_cw, position_w)``."""
    h, w = camera.height, camera.width
    img = np.full((h, w), _GROUND, np.uint8)
    # horizon: image of far points in the level plane, through the distortion
    far = 1e6
    ahead = np.stack([position_w + far * np.array([np.sin(a), -np.cos(a), 0.0])
                      for a in np.linspace(-1.5, 1.5, 121)])
    ahead[:, 2] = position_w[2]
    horizon = camera.project(ahead, R_cw, position_w, distort=True)
    horizon = horizon[np.all(np.isfinite(horizon), axis=1)]
    if len(horizon) >= 2:
        sky = np.vstack([horizon, [[horizon[-1, 0], -10 * h], [horizon[0, 0], -10 * h]]])
        cv2.fillPoly(img, [np.round(sky).astype(np.int32)], _SKY)
    c = runway.corners_w
    outline = np.vstack([_polyline(camera, R_cw, position_w, c[i], c[(i + 1) % 4])
                         for i in range(4)])
    if len(outline) >= 3:
        cv2.fillPoly(img, [np.round(outline * 16).astype(np.int32)], _RUNWAY, cv2.LINE_AA, 4)
    for i, j in LINE_CORNERS.values():
        pts = _polyline(camera, R_cw, position_w, c[i], c[j])
        if len(pts) >= 2:
            cv2.polylines(img, [np.round(pts * 16).astype(np.int32)], False, _PAINT, 2,
                          cv2.LINE_AA, 4)
    if rng is not None and noise > 0:
        img = np.clip(img + rng.normal(0.0, noise, img.shape), 0, 255).astype(np.uint8)
    return img
