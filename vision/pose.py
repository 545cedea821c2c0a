"""Runway-relative camera pose from the three runway lines (Liu et al. 2018, §3-§4).

Two attitude methods:

* ``"seed"`` — the paper's eqs. (16)-(18) as written (with the sign of eq. 18 corrected, see
  ``docs/paper-notes.md``): roll from the threshold slope, heading and pitch from the offset of the
  edges' vanishing point from the principal point. They treat the three angles as decoupled and
  are exact only for a level camera aligned with the runway.
* ``"exact"`` — the full rotation. Each image line ``l`` back-projects to the plane through the
  camera centre with normal ``n_c = K^T l`` (the first three entries of ``A^i`` in eq. 9, expressed
  in the camera frame). Both edges are parallel to the runway direction, so that direction is
  ``n_left x n_right`` (the vanishing point ``C`` of Fig. 2); the threshold direction lies in the
  threshold plane and is perpendicular to it. These two directions are the camera-frame images of
  ``-y_w`` and ``x_w``; the signs are fixed by requiring that the far end lies ahead of the camera
  and that world down points down the image (|roll| < 90°); the threshold corners must then lie
  below the horizon and the left edge left of the right edge, or the frame is rejected.

Position (eqs. 19-21) given any attitude ``R_cw`` (from the lines or from an INS): with the
normals rotated into the runway frame, ``n_w = R_cw^T n_c``, each line gives one linear equation in
the camera position ``p``: the plane through ``p`` must contain the runway line, i.e. a point ``X0``
of it, ``n_w . p = n_w . X0``.

* ``anchor="threshold"`` (default) anchors every line at the threshold, where it is seen: the edges
  at their threshold corners ``(∓l, L, 0)``, the threshold line at its midpoint ``(0, L, 0)``.
* ``anchor="paper"`` is eqs. (19)-(20) verbatim: it drops ``n_w,y`` of the edges and ``n_w,x`` of
  the threshold, which are exactly zero for the true attitude. For a slightly wrong attitude this
  anchors each edge at the point abeam the camera, *behind* it, and so multiplies attitude error
  by the range (see ``docs/paper-notes.md``).

With the exact attitude both formulations agree and are exact. The camera position ``p`` is the
paper's ``-T'`` (eq. 8).

The closed form is written once, component by component, so that the same code runs on Python
floats (one frame, :func:`solve_pose`) and on numpy arrays (many frames, :func:`solve_pose_batch`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vision.camera import Camera
from vision.errors import DegenerateGeometryError, InvalidInputError
from vision.frames import relative_angles, world_to_camera_matrix
from vision.lines import ImageLine, RunwayLines
from vision.runway import LINE_CORNERS, Runway

AttitudeMethod = Literal["exact", "seed"]
Anchor = Literal["threshold", "paper"]

# Relative tolerances of the degeneracy tests (dimensionless: sines of angles between directions).
_EPS_COINCIDE = 1e-12
_EPS_PARALLEL = 1e-9
_EPS_HORIZON = 1e-9


class Status(IntEnum):
    """Outcome of one frame's solve; every non-zero value names why the frame has no pose."""

    OK = 0
    NOT_FINITE = 1
    EDGES_COINCIDE = 2
    EDGES_PARALLEL = 3
    NO_TRIANGLE = 4
    CORNER_AT_HORIZON = 5
    EDGES_SWAPPED = 6
    SINGULAR_POSITION = 7
    RUNWAY_BEHIND_CAMERA = 8
    CAMERA_BELOW_RUNWAY = 9


MESSAGES = {
    Status.NOT_FINITE: "input contains NaN or Inf",
    Status.EDGES_COINCIDE: "the left and right edges are the same image line",
    Status.EDGES_PARALLEL: (
        "the left and right edges are parallel in the image: their vanishing point is at "
        "infinity, so the runway direction is parallel to the image plane"
    ),
    Status.NO_TRIANGLE: (
        "the lines do not form the runway triangle: the threshold passes through the edges' "
        "vanishing point, is parallel to an edge, or is seen edge-on (camera above it)"
    ),
    Status.CORNER_AT_HORIZON: (
        "a threshold corner lies on or above the horizon the edges define: the lines are not "
        "the image of a runway below the camera"
    ),
    Status.EDGES_SWAPPED: (
        "the edge labelled left lies right of the edge labelled right: the edges are swapped, "
        "or the edges' vanishing point lies behind the camera (camera facing away from the runway)"
    ),
    Status.SINGULAR_POSITION: (
        "the three line equations (eqs. 19-20) are singular for this attitude: the position is "
        "not determined (camera in the runway plane?)"
    ),
    Status.RUNWAY_BEHIND_CAMERA: "the threshold corners lie behind the camera",
    Status.CAMERA_BELOW_RUNWAY: "the solved camera position is below the runway plane",
}


def raise_for_status(status: int) -> None:
    """Raise the typed error for a non-OK :class:`Status`."""
    if status == Status.OK:
        return
    status = Status(int(status))
    if status == Status.NOT_FINITE:
        raise InvalidInputError(MESSAGES[status])
    raise DegenerateGeometryError(MESSAGES[status], reason=status.name.lower())


@dataclass(frozen=True)
class CameraPose:
    """Camera pose relative to the runway.

    ``R_cw`` is ``C_w^c``: it maps runway-frame vectors to camera-frame vectors. ``position_w`` is
    the camera centre in the runway frame (the paper's ``-T'``).
    """

    R_cw: NDArray[np.float64]
    position_w: NDArray[np.float64]

    @property
    def rotation(self) -> Rotation:
        """``C_c^w`` (camera to runway) as a scipy rotation."""
        return Rotation.from_matrix(self.R_cw.T)

    @property
    def angles(self) -> NDArray[np.float64]:
        """Relative (roll, heading, pitch) of eq. (3), radians."""
        return relative_angles(self.R_cw)

    @property
    def T_prime(self) -> NDArray[np.float64]:
        """The paper's ``T'`` (eq. 7-8): ``X_c = C_w^c (X_w + T')``."""
        return -self.position_w

    @property
    def tvec(self) -> NDArray[np.float64]:
        """OpenCV's translation, ``X_c = R_cw X_w + tvec`` (the paper's ``T_w^c``, eq. 8)."""
        return -self.R_cw @ self.position_w


# --- the closed form, generic over float and ndarray components -------------------------------

def _nz(d: Any) -> Any:
    """``d`` with exact zeros replaced by 1, so a flagged division cannot raise or warn."""
    return d + (d == 0)


def _sign(x: Any) -> Any:
    return (x >= 0) * 2.0 - 1.0


def _cross(a0: Any, a1: Any, a2: Any, b0: Any, b1: Any, b2: Any) -> tuple[Any, Any, Any]:
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def _flag(status: Any, condition: Any, code: int) -> Any:
    """Record ``code`` where ``condition`` holds and no earlier failure was recorded."""
    return status + (status == 0) * condition * code


def _attitude_exact(fx, fy, cx, cy, ll, lr, ls):
    """Full rotation from the three lines. Returns (R_cw as 9 row-major components, status)."""
    status = 0
    nl = (fx * ll[0], fy * ll[1], cx * ll[0] + cy * ll[1] + ll[2])
    nr = (fx * lr[0], fy * lr[1], cx * lr[0] + cy * lr[1] + lr[2])
    ns = (fx * ls[0], fy * ls[1], cx * ls[0] + cy * ls[1] + ls[2])
    # runway direction (vanishing point C) as a camera-frame vector
    u0, u1, u2 = _cross(*nl, *nr)
    un = (u0 * u0 + u1 * u1 + u2 * u2) ** 0.5
    scale = ((nl[0] ** 2 + nl[1] ** 2 + nl[2] ** 2) * (nr[0] ** 2 + nr[1] ** 2 + nr[2] ** 2)) ** 0.5
    status = _flag(status, un <= _EPS_COINCIDE * scale, Status.EDGES_COINCIDE)
    status = _flag(status, abs(u2) <= _EPS_PARALLEL * un, Status.EDGES_PARALLEL)
    # the far end lies ahead: the runway direction -y_w points into the camera's front half-space
    k = _sign(u2) / _nz(un)
    u0, u1, u2 = u0 * k, u1 * k, u2 * k
    # threshold direction: in the threshold plane, perpendicular to the runway direction
    e0, e1, e2 = _cross(*ns, u0, u1, u2)
    en = (e0 * e0 + e1 * e1 + e2 * e2) ** 0.5
    nsn = (ns[0] ** 2 + ns[1] ** 2 + ns[2] ** 2) ** 0.5
    # the threshold plane contains the runway direction: the threshold passes through C
    status = _flag(status, abs(ns[0] * u0 + ns[1] * u1 + ns[2] * u2) <= _EPS_PARALLEL * nsn,
                   Status.NO_TRIANGLE)
    # its normal is the runway direction: the camera is above the threshold line itself
    status = _flag(status, en <= _EPS_PARALLEL * nsn, Status.NO_TRIANGLE)
    e0, e1, e2 = e0 / _nz(en), e1 / _nz(en), e2 / _nz(en)
    z0, z1, z2 = _cross(u0, u1, u2, e0, e1, e2)
    # threshold corners A = ls x ll, B = ls x lr as camera rays
    a0, a1, a2 = _cross(*ls, *ll)
    b0, b1, b2 = _cross(*ls, *lr)
    status = _flag(status, (abs(a2) <= _EPS_PARALLEL * (a0 * a0 + a1 * a1) ** 0.5)
                   | (abs(b2) <= _EPS_PARALLEL * (b0 * b0 + b1 * b1) ** 0.5), Status.NO_TRIANGLE)
    ra0, ra1 = (a0 / _nz(a2) - cx) / fx, (a1 / _nz(a2) - cy) / fy
    rb0, rb1 = (b0 / _nz(b2) - cx) / fx, (b1 / _nz(b2) - cy) / fy
    da = ra0 * z0 + ra1 * z1 + z2
    db = rb0 * z0 + rb1 * z1 + z2
    # world down must point image-down (|roll| < 90°); that fixes the sign of x_w and z_w. Near the
    # horizon the ray to a corner cannot: noisy lines then admit an upside-down twin that passes
    # every cheirality test, so a corner that ends up above the horizon rejects the frame instead
    s = _sign(z1)
    da, db = da * s, db * s
    z0, z1, z2, e0, e1, e2 = z0 * s, z1 * s, z2 * s, e0 * s, e1 * s, e2 * s
    ra_n = (ra0 * ra0 + ra1 * ra1 + 1.0) ** 0.5
    rb_n = (rb0 * rb0 + rb1 * rb1 + 1.0) ** 0.5
    status = _flag(status, (da <= _EPS_HORIZON * ra_n) | (db <= _EPS_HORIZON * rb_n),
                   Status.CORNER_AT_HORIZON)
    # left/right: B must lie at larger x_w than A on the ground plane
    ga = (ra0 * e0 + ra1 * e1 + e2) / _nz(da)
    gb = (rb0 * e0 + rb1 * e1 + e2) / _nz(db)
    status = _flag(status, gb <= ga, Status.EDGES_SWAPPED)
    # columns of C_w^c are x_w, y_w = -u, z_w in camera coordinates
    R = (e0, -u0, z0, e1, -u1, z1, e2, -u2, z2)
    return R, status


def _position(fx, fy, cx, cy, R, ll, lr, ls, L, hw, paper_anchor: bool):
    """Camera position from the lines given ``R_cw`` (eqs. 19-21). Returns (p, status)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    eqs = []
    for line in (ll, lr, ls):
        n0, n1, n2 = fx * line[0], fy * line[1], cx * line[0] + cy * line[1] + line[2]
        # runway-frame normal n_w = R_cw^T n_c
        eqs.append((r00 * n0 + r10 * n1 + r20 * n2,
                    r01 * n0 + r11 * n1 + r21 * n2,
                    r02 * n0 + r12 * n1 + r22 * n2))
    (l0, l1, l2), (q0, q1, q2), (t0, t1, t2) = eqs
    scale = ((l0 * l0 + l1 * l1 + l2 * l2) * (q0 * q0 + q1 * q1 + q2 * q2)
             * (t0 * t0 + t1 * t1 + t2 * t2)) ** 0.5
    if paper_anchor:
        # eq. (19)-(20): n_w,y of the edges and n_w,x of the threshold are taken as zero
        l1 = q1 = t0 = 0.0 * l1
    # right-hand sides n_w . X0 with the anchor points (-l, L, 0), (l, L, 0), (0, L, 0)
    hl = -hw * l0 + L * l1
    hq = hw * q0 + L * q1
    ht = L * t1
    # Cramer's rule on [[l0 l1 l2], [q0 q1 q2], [t0 t1 t2]] p = [hl hq ht]
    c00, c01, c02 = q1 * t2 - q2 * t1, q2 * t0 - q0 * t2, q0 * t1 - q1 * t0
    det = l0 * c00 + l1 * c01 + l2 * c02
    status = _flag(0, abs(det) <= 1e-12 * scale, Status.SINGULAR_POSITION)
    inv = 1.0 / _nz(det)
    px = (hl * c00 + hq * (l2 * t1 - l1 * t2) + ht * (l1 * q2 - l2 * q1)) * inv
    py = (hl * c01 + hq * (l0 * t2 - l2 * t0) + ht * (l2 * q0 - l0 * q2)) * inv
    pz = (hl * c02 + hq * (l1 * t0 - l0 * t1) + ht * (l0 * q1 - l1 * q0)) * inv
    # the threshold corners must be in front of the camera, and the camera above the runway
    depth_a = r20 * (-hw - px) + r21 * (L - py) - r22 * pz
    depth_b = r20 * (hw - px) + r21 * (L - py) - r22 * pz
    status = _flag(status, (depth_a <= 0) | (depth_b <= 0), Status.RUNWAY_BEHIND_CAMERA)
    status = _flag(status, pz >= 0, Status.CAMERA_BELOW_RUNWAY)
    return (px, py, pz), status


def _attitude_seed(fx, fy, cx, cy, ll, lr, ls):
    """Eqs. (16)-(18): roll from the threshold slope, heading/pitch from the vanishing point."""
    c0, c1, c2 = _cross(*ll, *lr)
    cn = (c0 * c0 + c1 * c1) ** 0.5
    status = _flag(0, abs(c2) <= _EPS_PARALLEL * cn, Status.EDGES_PARALLEL)
    delta_c = c0 / _nz(c2) - cx
    delta_r = c1 / _nz(c2) - cy
    # eq. (16): k_s = a/b of r + k c + q = 0; arctan keeps the slope's (-90°, 90°) range
    roll = np.arctan2(ls[0] * _sign(ls[1]), abs(ls[1]))
    heading = -np.arctan(delta_c / fx)  # eq. (17)
    pitch = np.arctan(delta_r / fy)  # eq. (18), sign corrected
    R = world_to_camera_matrix(roll, heading, pitch)
    return tuple(R[..., i, j] for i in range(3) for j in range(3)), status


_ATTITUDE = {"exact": _attitude_exact, "seed": _attitude_seed}


def _attitude_function(method: str):
    try:
        return _ATTITUDE[method]
    except KeyError:
        raise InvalidInputError(f"unknown attitude method {method!r}: use 'exact' or 'seed'") from None


def _split(lines: NDArray) -> tuple:
    """(..., 3, 3) line array -> three tuples of components (float or array)."""
    return tuple(tuple(lines[..., i, j] for j in range(3)) for i in range(3))


# --- single-frame API -----------------------------------------------------------------------

def _line_tuples(lines: RunwayLines) -> tuple:
    lines.require_triangle()
    return tuple(tuple(float(v) for v in line.coeffs)
                 for line in (lines.left, lines.right, lines.threshold))


def _intrinsics(camera: Camera) -> tuple[float, float, float, float]:
    return float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)


def solve_attitude(lines: RunwayLines, camera: Camera, method: AttitudeMethod = "exact",
                   runway: Runway | None = None) -> NDArray[np.float64]:
    """``R_cw = C_w^c`` (runway to camera) from the three lines (undistorted pixels).

    With a surveyed ``runway`` the attitude is relative to its best-fit rectangle and is returned
    relative to ``w``.
    """
    R, status = _attitude_function(method)(*_intrinsics(camera), *_line_tuples(lines))
    raise_for_status(status)
    R_cr = np.array(R, float).reshape(3, 3)
    return R_cr if runway is None else R_cr @ runway.R_wr.T


def solve_position(lines: RunwayLines, camera: Camera, runway: Runway, R_cw: ArrayLike,
                   anchor: Anchor = "threshold") -> NDArray[np.float64]:
    """Camera centre in ``w`` from the three lines and an attitude ``R_cw = C_w^c`` (eqs. 19-21).

    The attitude may come from the lines (:func:`solve_attitude`) or from outside (an INS).
    """
    R_cw = np.asarray(R_cw, float)
    if R_cw.shape != (3, 3) or not np.all(np.isfinite(R_cw)):
        raise InvalidInputError("R_cw must be a finite 3x3 rotation matrix")
    if anchor not in ("threshold", "paper"):
        raise InvalidInputError(f"unknown anchor {anchor!r}: use 'threshold' or 'paper'")
    R_cr = R_cw @ runway.R_wr
    ll, lr, ls = _line_tuples(lines)
    p, status = _position(*_intrinsics(camera), tuple(R_cr.ravel().tolist()), ll, lr, ls,
                          runway.half_length, runway.half_width, anchor == "paper")
    raise_for_status(status)
    return runway.points_to_w(p)


def solve_pose(lines: RunwayLines, camera: Camera, runway: Runway,
               method: AttitudeMethod = "exact", anchor: Anchor = "threshold") -> CameraPose:
    """Attitude then position from the three runway lines: the paper's unique P3P solution.

    ``lines`` are in undistorted pixel coordinates of ``camera``. The result's ``R_cw`` maps
    runway to camera coordinates and ``position_w`` is the camera centre in ``w``.
    """
    fx, fy, cx, cy = _intrinsics(camera)
    ll, lr, ls = _line_tuples(lines)
    R, status = _attitude_function(method)(fx, fy, cx, cy, ll, lr, ls)
    raise_for_status(status)
    R = tuple(float(v) for v in R)
    p, status = _position(fx, fy, cx, cy, R, ll, lr, ls, runway.half_length, runway.half_width,
                          anchor == "paper")
    raise_for_status(status)
    R_cr = np.array(R).reshape(3, 3)
    if runway.is_canonical:
        return CameraPose(R_cr, np.array(p))
    R_cw, p_w = runway.from_rectangle_frame(R_cr, np.array(p))
    return CameraPose(R_cw, p_w)


# --- many frames ----------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseBatch:
    """Poses of many frames; rows whose ``status`` is not ``Status.OK`` are NaN."""

    R_cw: NDArray[np.float64]
    position_w: NDArray[np.float64]
    status: NDArray[np.int64]

    @property
    def ok(self) -> NDArray[np.bool_]:
        return self.status == Status.OK

    def reasons(self) -> dict[str, int]:
        """Count of frames per failure reason."""
        values, counts = np.unique(self.status, return_counts=True)
        return {Status(int(v)).name: int(c) for v, c in zip(values, counts, strict=True)}


def _batch_lines(lines: ArrayLike) -> tuple[NDArray, NDArray]:
    arr = np.asarray(lines, float)
    if arr.ndim != 3 or arr.shape[1:] != (3, 3):
        raise InvalidInputError(f"batch lines must have shape (N, 3, 3), got {arr.shape}")
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    arr = np.where(finite[:, None, None], arr, 1.0)
    return arr, finite


def solve_attitude_batch(lines: ArrayLike, camera: Camera, method: AttitudeMethod = "exact"):
    """Vectorized attitude: ``lines`` (N, 3, 3) rows left, right, threshold. Returns (R_cr, status),
    relative to the runway's best-fit rectangle frame."""
    arr, finite = _batch_lines(lines)
    fn = _attitude_function(method)
    with np.errstate(divide="ignore", invalid="ignore"):
        R, status = fn(*_intrinsics(camera), *_split(arr))
    R = np.stack(np.broadcast_arrays(*R), axis=-1).reshape(-1, 3, 3)
    status = np.where(finite, np.broadcast_to(status, finite.shape), Status.NOT_FINITE)
    return R, status.astype(np.int64)


def position_batch(lines: ArrayLike, camera: Camera, runway: Runway, R_cw: ArrayLike,
                   anchor: Anchor = "threshold") -> tuple[NDArray, NDArray]:
    """Vectorized :func:`solve_position`: camera centres in ``w`` (N, 3) from ``lines`` (N, 3, 3)
    and attitudes ``R_cw = C_w^c`` (N, 3, 3) (eqs. 19-21). Returns ``(position_w, status)``; a bad
    frame's row is NaN and ``status`` says why."""
    R_cw = np.asarray(R_cw, float)
    p_r, status = _position_batch_r(lines, camera, runway, R_cw @ runway.R_wr, anchor)
    p_w = runway.points_to_w(p_r)
    p_w[status != Status.OK] = np.nan
    return p_w, status


def _position_batch_r(lines: ArrayLike, camera: Camera, runway: Runway, R_cr: NDArray,
                      anchor: Anchor) -> tuple[NDArray, NDArray]:
    """:func:`position_batch` in the rectangle frame: ``R_cr = C_r^c`` in, centres in ``r`` out."""
    arr, finite = _batch_lines(lines)
    finite &= np.all(np.isfinite(R_cr.reshape(len(R_cr), 9)), axis=1)
    R_safe = np.where(finite[:, None, None], R_cr, np.eye(3))
    comps = tuple(R_safe[:, i, j] for i in range(3) for j in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        p, status = _position(*_intrinsics(camera), comps, *_split(arr),
                              runway.half_length, runway.half_width, anchor == "paper")
    status = np.where(finite, status, Status.NOT_FINITE).astype(np.int64)
    return np.stack(p, axis=-1), status


def solve_pose_batch(lines: ArrayLike, camera: Camera, runway: Runway,
                     method: AttitudeMethod = "exact", anchor: Anchor = "threshold") -> PoseBatch:
    """Vectorized :func:`solve_pose` over ``lines`` of shape (N, 3, 3) (left, right, threshold).

    Never raises for a bad frame: its row is NaN and ``status`` says why.
    """
    R_cr, status = solve_attitude_batch(lines, camera, method)
    p_r, pstatus = _position_batch_r(lines, camera, runway, R_cr, anchor)
    status = np.where(status == Status.OK, pstatus, status)
    R_cw, p_w = runway.from_rectangle_frame(R_cr, p_r)
    bad = status != Status.OK
    R_cw[bad] = np.nan
    p_w[bad] = np.nan
    return PoseBatch(R_cw, p_w, status)


def lines_from_pose_batch(camera: Camera, runway: Runway, R_cw: ArrayLike, position_w: ArrayLike,
                          names: tuple[str, ...] = ("left", "right", "threshold")) -> NDArray:
    """Ideal (undistorted) image lines of the surveyed runway, shape (N, len(names), 3).

    ``R_cw`` (N, 3, 3) are ``C_w^c``, ``position_w`` (N, 3) the camera centres in ``w``; the lines
    are those through the projected surveyed corners (:data:`vision.runway.LINE_CORNERS`).
    """
    R_cw = np.asarray(R_cw, float).reshape(-1, 3, 3)
    p = np.asarray(position_w, float).reshape(-1, 3)
    Xc = np.einsum("nij,nkj->nki", R_cw, runway.corners_w[None, :, :] - p[:, None, :])
    h = Xc @ camera.K.T  # homogeneous pixels of the corners, (N, 4, 3)
    lines = np.stack([np.cross(h[:, LINE_CORNERS[n][0]], h[:, LINE_CORNERS[n][1]]) for n in names],
                     axis=1)
    return lines / np.linalg.norm(lines[..., :2], axis=-1, keepdims=True)


def lines_from_pose(camera: Camera, runway: Runway, R_cw: ArrayLike,
                    position_w: ArrayLike) -> RunwayLines:
    """Ideal (undistorted) image of the surveyed runway lines, far end included.

    ``R_cw = C_w^c``; ``position_w`` is the camera centre in ``w``. The threshold corners must be in
    front of the camera.
    """
    R_cw = np.asarray(R_cw, float)
    p = np.asarray(position_w, float)
    if not (np.all(np.isfinite(R_cw)) and np.all(np.isfinite(p))):
        raise InvalidInputError("pose contains NaN or Inf")
    depth = ((runway.corners_w[:2] - p) @ R_cw.T)[:, 2]
    if np.any(depth <= 0):
        raise DegenerateGeometryError(MESSAGES[Status.RUNWAY_BEHIND_CAMERA], "runway_behind_camera")
    names = ("left", "right", "threshold", "far_end")
    arr = lines_from_pose_batch(camera, runway, R_cw, p, names)[0]
    return RunwayLines(*(ImageLine(row) for row in arr))


def rotation_error(R_est: ArrayLike, R_true: ArrayLike) -> NDArray[np.float64]:
    """World-frame attitude error ``δθ`` with ``C_c^w,true = exp([δθ]x) C_c^w,est`` (radians).

    ``R_est`` and ``R_true`` are ``C_w^c`` (single or stacked). This is the attitude-error
    definition the covariances and the filter use (``docs/conventions.md``).
    """
    R_est = np.asarray(R_est, float)
    R_true = np.asarray(R_true, float)
    delta = np.swapaxes(R_true, -1, -2) @ R_est
    return Rotation.from_matrix(delta).as_rotvec()

