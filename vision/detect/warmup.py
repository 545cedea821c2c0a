"""Detection's one-off start-up cost paid up front, on a drawn runway.

The first acquisition and the first track in a process load the profiles' compiled kernels
(:mod:`vision.detect.profiles`, numba's on-disk cache) and build their tables: 0.46 s on
the development machine, once per process. Worker processes forked from a process that has
paid it inherit it; forked before, each pays it again, on the critical path of whatever waits
for them. :func:`warm_up` runs acquisition and tracking once on a frame drawn here (the
runway seen 1 km out on a 3° glide: pavement, edge stripes, threshold bars and centreline
dashes, blurred and with noise), so that every kernel they use is loaded.
"""

from __future__ import annotations

import contextlib
import math

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera import Camera
from vision.detect.acquisition import acquire
from vision.detect.detection import DetectorConfig
from vision.detect.tracker import LineTracker
from vision.errors import VisionError
from vision.runway import THRESHOLD_STRIPE_LENGTH_M, Runway, threshold_stripes

#: the drawn frame's camera: this far before the threshold (m), on this glide (deg)
DISTANCE_M = 1000.0
GLIDE_DEG = 3.0


def warm_up(camera: Camera, runway: Runway, config: DetectorConfig | None = None) -> None:
    """Acquire and track the runway once in a drawn frame (module docstring). A frame that
    does not solve (an odd camera or runway) only leaves some of the cost to be paid later:
    its error is not raised."""
    R_cw, position_w = approach_pose(runway)
    with contextlib.suppress(VisionError):
        image = drawn_frame(camera, runway, R_cw, position_w)
        acquire(image, camera, runway, config)
        covariance = np.diag([1e-3**2] * 3 + [1.0] * 3)
        LineTracker(camera, runway, config).track(image, R_cw, position_w, covariance)


def approach_pose(runway: Runway) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(R_cw = C_w^c, camera centre in w)`` on the centreline :data:`DISTANCE_M` before the
    threshold on a :data:`GLIDE_DEG` glide, looking down it along the glide (in the runway's
    rectangle frame: along ``-y``, ``z`` down)."""
    g = math.radians(GLIDE_DEG)
    # rows: the camera's x (right), y (image down) and z (optical axis) in r
    R_cr = np.array([[1.0, 0.0, 0.0], [0.0, math.sin(g), math.cos(g)],
                     [0.0, -math.cos(g), math.sin(g)]])
    p_r = np.array([0.0, runway.half_length + DISTANCE_M, -DISTANCE_M * math.tan(g)])
    return runway.from_rectangle_frame(R_cr, p_r)


def drawn_frame(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray,
                seed: int = 0) -> NDArray[np.uint8]:
    """A raw grey frame of the runway from the pose ``(R_cw, position_w)``: grass, pavement,
    0.9 m edge stripes, the Annex 14 threshold bars and 30 m centreline dashes (each a ground
    rectangle projected through ``camera``, its lens distortion included), blurred by 1 px and
    with noise of 3 DN (seeded)."""
    L, W = runway.half_length, runway.half_width
    image = np.full((camera.height, camera.width), 90.0, np.float32)
    rectangles = [((-W, W), (-L, L), 60.0)]  # (x from, to), (y from, to), grey level
    rectangles += [((x0, x0 + 0.9), (-L, L), 200.0) for x0 in (-W, W - 0.9)]
    rectangles += [((-W + a, -W + b), (L - THRESHOLD_STRIPE_LENGTH_M - 6.0, L - 6.0), 200.0)
                   for a, b in threshold_stripes(2.0 * W)]
    rectangles += [((-0.45, 0.45), (y - 30.0, y), 200.0)
                   for y in np.arange(L - 100.0, -L, -50.0)]
    for (x0, x1), (y0, y1), level in rectangles:
        corners_r = np.array([[x0, y1, 0.0], [x1, y1, 0.0], [x1, y0, 0.0], [x0, y0, 0.0]])
        corners_w = runway.points_to_w(corners_r)
        raw = camera.project(corners_w, R_cw, position_w)
        if np.all(np.isfinite(raw)):
            cv2.fillPoly(image, [np.round(raw * 16).astype(np.int32)], level, cv2.LINE_AA,
                         shift=4)
    image = cv2.GaussianBlur(image, (0, 0), 1.0)
    image += np.random.default_rng(seed).normal(0.0, 3.0, image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)
