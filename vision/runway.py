"""Runway model in the runway frame ``w`` (paper §1.1.1, §2.2, Fig. 1).

A runway is a rectangle of half-length ``L`` and half-width ``l`` centred on the origin of ``w``:
left edge ``x = -l``, right edge ``x = +l``, threshold (start) line ``y = +L``, far end ``y = -L``,
all at ``z = 0`` (paper §4; §2.2 swaps the signs of the edges, see ``docs/paper-notes.md``).

Surveyed runways are four corner coordinates and are rarely a flat rectangle. :meth:`from_corners`
keeps the surveyed corners and fits the least-squares rectangle to them; the closed-form solver
works in that rectangle's frame ``r`` and maps its result back to ``w``, the refinement uses the real
corners.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vision.errors import InvalidInputError

#: Corner order used everywhere: threshold-left, threshold-right, far-right, far-left.
CORNER_NAMES = ("threshold_left", "threshold_right", "far_right", "far_left")
#: Lines as (start corner, end corner): the edges run from the threshold to the far end.
LINE_CORNERS = {"left": (0, 3), "right": (1, 2), "threshold": (0, 1), "far_end": (3, 2)}


#: ICAO Annex 14 (5.2.4) threshold markings: the number of stripes by runway width (m)
THRESHOLD_STRIPES = {18: 4, 23: 6, 30: 8, 45: 12, 60: 16}
THRESHOLD_STRIPE_LENGTH_M = 30.0


def threshold_stripes(width_m: float) -> NDArray[np.float64]:
    """The threshold stripes of a runway ``width_m`` wide (ICAO Annex 14, 5.2.4), as
    ``(start, end)`` pairs of metres across it from its left edge: stripes and spaces of equal
    width from 3 m inside each edge, the space between the two middle stripes double. The
    number of stripes is the standard's for the nearest tabulated width (or in proportion to
    45 m for 12, at least 4)."""
    n = THRESHOLD_STRIPES.get(round(width_m), max(4, int(width_m / 45.0 * 12) // 2 * 2))
    stripe = (width_m - 6.0) / (2 * n)  # n stripes, n - 2 spaces and a double one
    left = 3.0 + 2.0 * stripe * np.arange(n // 2)
    right = width_m - 3.0 - 2.0 * stripe * np.arange(n // 2)[::-1] - stripe
    starts = np.concatenate([left, right])
    return np.column_stack([starts, starts + stripe])


def rectangle_corners(half_length: float, half_width: float) -> NDArray[np.float64]:
    L, l = half_length, half_width
    return np.array([[-l, L, 0.0], [l, L, 0.0], [l, -L, 0.0], [-l, -L, 0.0]])


@dataclass(frozen=True)
class Runway:
    """A runway: its best-fit rectangle (``half_length``, ``half_width``) and surveyed corners.

    ``R_wr`` and ``origin_w`` place the rectangle frame ``r`` in ``w``: ``X_w = R_wr X_r + origin_w``;
    both are the identity/zero for a runway made from its dimensions.
    """

    half_length: float
    half_width: float
    corners_w: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    R_wr: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    origin_w: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    #: True when the rectangle frame is ``w`` itself (a flat rectangle centred on the origin).
    is_canonical: bool = field(init=False, repr=False, default=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.half_length) and np.isfinite(self.half_width)):
            raise InvalidInputError("runway dimensions must be finite")
        if self.half_length <= 0 or self.half_width <= 0:
            raise InvalidInputError(
                f"runway half-length and half-width must be positive, got "
                f"L={self.half_length}, l={self.half_width}"
            )
        if self.corners_w is None:
            corners = self.R_wr @ rectangle_corners(self.half_length, self.half_width).T
            object.__setattr__(self, "corners_w", corners.T + self.origin_w)
        else:
            object.__setattr__(self, "corners_w", np.asarray(self.corners_w, float).reshape(4, 3))
        rect = rectangle_corners(self.half_length, self.half_width)
        canonical = (np.allclose(self.corners_w, rect, rtol=0.0, atol=1e-9)
                     and np.allclose(self.R_wr, np.eye(3), rtol=0.0, atol=1e-15)
                     and not np.any(self.origin_w))
        object.__setattr__(self, "is_canonical", bool(canonical))

    @classmethod
    def from_dimensions(cls, length: float, width: float) -> Runway:
        """Flat rectangular runway of full ``length`` x ``width`` metres."""
        return cls(length / 2.0, width / 2.0)

    @classmethod
    def from_corners(cls, corners_w: ArrayLike) -> Runway:
        """Runway from four surveyed corners in ``w`` (order of :data:`CORNER_NAMES`).

        Fits the rectangle minimising the summed squared corner distances: alternating a Kabsch
        rotation (``Rotation.align_vectors``) with the closed-form half-sizes; it converges in a
        few iterations because the corners are nearly a rectangle.
        """
        c = np.asarray(corners_w, float)
        if c.shape != (4, 3) or not np.all(np.isfinite(c)):
            raise InvalidInputError(f"surveyed corners must be a finite 4x3 array, got shape {c.shape}")
        # a consistent order has both sides pointing the same way and x_w x y_w = z_w (down)
        x_axis = (c[1] - c[0]) + (c[2] - c[3])
        y_axis = (c[0] - c[3]) + (c[1] - c[2])
        width_sum = np.linalg.norm(c[1] - c[0]) + np.linalg.norm(c[2] - c[3])
        length_sum = np.linalg.norm(c[0] - c[3]) + np.linalg.norm(c[1] - c[2])
        if (np.linalg.norm(x_axis) < 0.9 * width_sum or np.linalg.norm(y_axis) < 0.9 * length_sum
                or np.cross(x_axis, y_axis)[2] <= 0):
            raise InvalidInputError(
                "surveyed corners are not in the order threshold-left, threshold-right, far-right, "
                "far-left (x right, y back toward the approach, z down)"
            )
        origin = c.mean(axis=0)
        d = c - origin
        length = 0.5 * (np.linalg.norm(c[0] - c[3]) + np.linalg.norm(c[1] - c[2]))
        width = 0.5 * (np.linalg.norm(c[1] - c[0]) + np.linalg.norm(c[2] - c[3]))
        if width <= 0 or length <= 0:
            raise InvalidInputError("surveyed corners coincide")
        L, l = length / 2, width / 2
        rot = Rotation.identity()
        for _ in range(20):
            rot, _ = Rotation.align_vectors(d, rectangle_corners(L, l))
            local = rot.inv().apply(d)
            # least-squares half sizes for fixed rotation: mean of |x| and |y|
            new_l, new_L = np.mean(np.abs(local[:, 0])), np.mean(np.abs(local[:, 1]))
            if abs(new_l - l) < 1e-12 and abs(new_L - L) < 1e-12:
                break
            l, L = new_l, new_L
        return cls(float(L), float(l), c, rot.as_matrix(), origin)

    @property
    def rectangle_corners_w(self) -> NDArray[np.float64]:
        """Corners of the best-fit rectangle in ``w``."""
        return self.points_to_w(rectangle_corners(self.half_length, self.half_width))

    def points_to_w(self, points_r: ArrayLike) -> NDArray[np.float64]:
        """Points (..., 3) given in the rectangle frame ``r`` expressed in ``w``."""
        return np.asarray(points_r, float) @ self.R_wr.T + self.origin_w

    def line_endpoints(self, name: str) -> NDArray[np.float64]:
        """The surveyed endpoints (2x3, in ``w``) of line ``name`` in :data:`LINE_CORNERS`."""
        i, j = LINE_CORNERS[name]
        return self.corners_w[[i, j]]

    def to_rectangle_frame(self, R_cw: ArrayLike, position_w: ArrayLike) -> tuple[NDArray, NDArray]:
        """Express a camera pose given in ``w`` (``R_cw = C_w^c``, camera centre in ``w``) in the
        rectangle frame ``r``: returns ``(C_r^c, camera centre in r)``."""
        R_cr = np.asarray(R_cw, float) @ self.R_wr
        p_r = (np.asarray(position_w, float) - self.origin_w) @ self.R_wr
        return R_cr, p_r

    def from_rectangle_frame(self, R_cr: ArrayLike, position_r: ArrayLike) -> tuple[NDArray, NDArray]:
        """Inverse of :meth:`to_rectangle_frame`: ``(C_r^c, centre in r)`` to ``(C_w^c, centre
        in w)``, for single poses or stacks."""
        return np.asarray(R_cr, float) @ self.R_wr.T, self.points_to_w(position_r)
