"""The position solve with a known attitude (eqs. 19-21) and its Jacobians, compiled (numba).

One frame, scalar code: the error-state filter calls it at every frame, where numpy's per-call
cost on 3-vectors was most of the time. :func:`vision.uncertainty.position_jacobians` is its
public face; the derivation is in its docstring. Everything here is in the runway's rectangle
frame ``r`` (``R_cr = C_r^c``); the callers rotate to ``w``.

Status codes are :class:`vision.pose.Status`'s, first failure first, as :func:`vision.pose._position`
reports them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SINGULAR_POSITION = 7
RUNWAY_BEHIND_CAMERA = 8
CAMERA_BELOW_RUNWAY = 9


@njit(cache=True)
def solve_position_jacobians(fx, fy, cx, cy, R_cr, coeffs, half_length, half_width,
                             paper_anchor, p_r, J_lines_r, J_att_r):
    """Camera centre ``p_r`` from the lines ``coeffs`` (3x3: left, right, threshold, unit normals)
    and ``R_cr``, with ``J_lines_r = ∂p_r/∂(θ, ρ)`` (3x6) and ``J_att_r`` (3x3, the attitude input
    perturbed as ``C_c^r -> exp([ε_r]x) C_c^r``); fills the three outputs, returns the status."""
    L, hw = half_length, half_width
    anchors = np.array([[-hw, L, 0.0], [hw, L, 0.0], [0.0, L, 0.0]])
    A = np.empty((3, 3))
    n_full = np.empty((3, 3))
    dn = np.empty((3, 2, 3))
    h = np.empty(3)
    for i in range(3):
        a, b, c = coeffs[i, 0], coeffs[i, 1], coeffs[i, 2]
        # n_c = Kᵀ l and its derivatives along θ (l = (cos θ, sin θ, -ρ)) and ρ
        nc = (fx * a, fy * b, cx * a + cy * b + c)
        dt = (-fx * b, fy * a, -cx * b + cy * a)
        for k in range(3):
            n_full[i, k] = R_cr[0, k] * nc[0] + R_cr[1, k] * nc[1] + R_cr[2, k] * nc[2]
            dn[i, 0, k] = R_cr[0, k] * dt[0] + R_cr[1, k] * dt[1] + R_cr[2, k] * dt[2]
            dn[i, 1, k] = -R_cr[2, k]
    scale = 1.0
    for i in range(3):
        scale *= n_full[i, 0] ** 2 + n_full[i, 1] ** 2 + n_full[i, 2] ** 2
    scale = math.sqrt(scale)
    keep = np.ones((3, 3))
    if paper_anchor:
        # eqs. (19)-(20) take n_y of the edges and n_x of the threshold as zero
        keep[0, 1] = keep[1, 1] = keep[2, 0] = 0.0
    for i in range(3):
        h[i] = 0.0
        for k in range(3):
            A[i, k] = keep[i, k] * n_full[i, k]
            h[i] += A[i, k] * anchors[i, k]
    c00, c01, c02 = (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1], A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2],
                     A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if not abs(det) > 1e-12 * scale:
        return SINGULAR_POSITION
    inv = np.empty((3, 3))
    inv[0, 0], inv[1, 0], inv[2, 0] = c00, c01, c02
    inv[0, 1] = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    inv[0, 2] = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    inv[1, 1] = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    inv[1, 2] = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    inv[2, 1] = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    inv[2, 2] = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    inv /= det
    for k in range(3):
        p_r[k] = inv[k, 0] * h[0] + inv[k, 1] * h[1] + inv[k, 2] * h[2]
    # d g_i = dn_i · (p - X0_i) (masked); the attitude turns the unmasked n by ε x n
    rows = np.zeros((3, 6))
    M = np.empty((3, 3))
    for i in range(3):
        d0 = keep[i, 0] * (p_r[0] - anchors[i, 0])
        d1 = keep[i, 1] * (p_r[1] - anchors[i, 1])
        d2 = keep[i, 2] * (p_r[2] - anchors[i, 2])
        for j in range(2):
            rows[i, 2 * i + j] = dn[i, j, 0] * d0 + dn[i, j, 1] * d1 + dn[i, j, 2] * d2
        n0, n1, n2 = n_full[i, 0], n_full[i, 1], n_full[i, 2]
        M[i, 0], M[i, 1], M[i, 2] = n1 * d2 - n2 * d1, n2 * d0 - n0 * d2, n0 * d1 - n1 * d0
    for r in range(3):
        for j in range(6):
            J_lines_r[r, j] = -(inv[r, 0] * rows[0, j] + inv[r, 1] * rows[1, j]
                                + inv[r, 2] * rows[2, j])
        for j in range(3):
            J_att_r[r, j] = -(inv[r, 0] * M[0, j] + inv[r, 1] * M[1, j] + inv[r, 2] * M[2, j])
    # the threshold corners in front of the camera, the camera above the runway
    for corner_x in (-hw, hw):
        depth = (R_cr[2, 0] * (corner_x - p_r[0]) + R_cr[2, 1] * (L - p_r[1])
                 - R_cr[2, 2] * p_r[2])
        if not depth > 0:
            return RUNWAY_BEHIND_CAMERA
    if not p_r[2] < 0:
        return CAMERA_BELOW_RUNWAY
    return 0
