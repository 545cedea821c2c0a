"""The ``line-position`` measurement of one frame, compiled (numba).

:class:`fusion.measurements.LinePosition` is its public face and documents the model; this is its
arithmetic in scalar code, which the filter runs at every frame (in numpy the same steps were
~40 small calls, 0.7 ms a frame). Lines are the frame's measured lines, unpacked once per log
into arrays by the class: unit coefficients (3x3: left, right, threshold), their ``(θ, ρ)``
covariances (3x2x2), and per line the reference point ``c`` where angle and offset errors decouple
with their σ (:meth:`vision.lines.ImageLine.local_uncertainty`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion._jit_cache import drop_stale_caches
from vision import _position_kernel
from vision._position_kernel import solve_position_jacobians

drop_stale_caches(__file__, [_position_kernel.__file__])


@njit(cache=True)
def _camera_pose(x, R_cb, lever_b, C_bw, R_cw, p_cam):
    """``C_b^w`` of the nominal quaternion, ``R_cw = R_cb C_bwᵀ`` and the camera centre in w."""
    qx, qy, qz, qw = x[6], x[7], x[8], x[9]
    C_bw[0, 0], C_bw[0, 1], C_bw[0, 2] = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz),
                                          2 * (qx * qz + qw * qy))
    C_bw[1, 0], C_bw[1, 1], C_bw[1, 2] = (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz),
                                          2 * (qy * qz - qw * qx))
    C_bw[2, 0], C_bw[2, 1], C_bw[2, 2] = (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx),
                                          1 - 2 * (qx * qx + qy * qy))
    R_cw[:, :] = R_cb @ C_bw.T
    for k in range(3):
        p_cam[k] = x[k] + C_bw[k, 0] * lever_b[0] + C_bw[k, 1] * lever_b[1] + C_bw[k, 2] * lever_b[2]


@njit(cache=True)
def _predicted(to_image, corners_w, pairs, p_cam, measured, seen, out):
    """The runway's lines under the predicted pose, unit normals oriented like the measured."""
    for i in range(3):
        a = corners_w[pairs[i, 0]] - p_cam
        b = corners_w[pairs[i, 1]] - p_cam
        n = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                      a[0] * b[1] - a[1] * b[0]])
        l = to_image @ n
        norm = math.hypot(l[0], l[1])
        if not norm > 0.0:
            return False
        l /= norm
        if seen[i] and l[0] * measured[i, 0] + l[1] * measured[i, 1] < 0.0:
            l = -l
        out[i] = l
    return True


@njit(cache=True)
def matrices(x, R_cb, lever_b, intrinsics, K_inv_T, corners_w, pairs, R_wr, origin_w,
             half_length, half_width, measured, measured_cov, reference, sigmas, seen,
             use_measured, closed_form, y, H, R, H_lines):
    """``y, H, R`` of one frame into the outputs (3 rows; ``H`` 3x15), and ``H_lines`` (3x6):
    how the solved position moves with each line's angle and offset error in units of its σ
    (the components of :mod:`fusion.line_bias`: ``J_i diag(σ_angle, σ_offset)``). Returns
    ``(status, rows)``: the status of :mod:`vision._position_kernel` (0 when solved), ``rows``
    3, or 2 for an edges-only frame (cross-track and height, the first two rows of the
    outputs)."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    C_bw, R_cw, p_cam = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    _camera_pose(x, R_cb, lever_b, C_bw, R_cw, p_cam)
    predicted = np.empty((3, 3))
    if not _predicted(K_inv_T @ R_cw, corners_w, pairs, p_cam, measured, seen, predicted):
        return 7, 0
    triangle = seen[2]
    R_cr = R_cw @ R_wr
    p_r, J_lr, J_ar = np.empty(3), np.empty((3, 6)), np.empty((3, 3))
    status = solve_position_jacobians(fx, fy, cx, cy, R_cr,
                                      measured if use_measured and triangle else predicted,
                                      half_length, half_width, False, p_r, J_lr, J_ar)
    if status != 0:
        return status, 0
    J_lines = R_wr @ J_lr
    J_att = R_wr @ J_ar @ R_wr.T
    y[:] = 0.0
    R[:, :] = 0.0
    if closed_form and triangle:
        # eqs. 19-21 on the measured lines as printed
        q_r, J_unused, A_unused = np.empty(3), np.empty((3, 6)), np.empty((3, 3))
        status = solve_position_jacobians(fx, fy, cx, cy, R_cr, measured, half_length,
                                          half_width, False, q_r, J_unused, A_unused)
        if status != 0:
            return status, 0
        y[:] = R_wr @ q_r + origin_w - p_cam
        Sigma = np.zeros((6, 6))
        for i in range(3):
            Sigma[2 * i:2 * i + 2, 2 * i:2 * i + 2] = measured_cov[i]
        R[:, :] = J_lines @ Sigma @ J_lines.T
    else:
        # the solve's Gauss-Newton step about the predicted lines, in each line's decoupled
        # angle and offset at its reference point c: ∂(θ, ρ)/∂(θ, s) = [[1, 0], [t·c, 1]]
        for i in range(3):
            if not seen[i]:
                continue
            a, b, c = predicted[i, 0], predicted[i, 1], predicted[i, 2]
            u, v = reference[i, 0], reference[i, 1]
            tangent_c = -b * u + a * v
            angle = math.atan2(measured[i, 1], measured[i, 0]) - math.atan2(b, a)
            angle -= 2.0 * math.pi * np.rint(angle / (2.0 * math.pi))
            offset = a * u + b * v + c
            va, vo = sigmas[i, 0] ** 2, sigmas[i, 1] ** 2
            for r in range(3):
                j0 = J_lines[r, 2 * i] + J_lines[r, 2 * i + 1] * tangent_c
                j1 = J_lines[r, 2 * i + 1]
                y[r] += j0 * angle + j1 * offset
                for s in range(3):
                    k0 = J_lines[s, 2 * i] + J_lines[s, 2 * i + 1] * tangent_c
                    R[r, s] += j0 * va * k0 + j1 * vo * J_lines[s, 2 * i + 1]
    H_lines[:, :] = 0.0
    for i in range(3):
        if not seen[i]:
            continue
        tangent_c = -predicted[i, 1] * reference[i, 0] + predicted[i, 0] * reference[i, 1]
        for r in range(3):
            H_lines[r, 2 * i] = (J_lines[r, 2 * i] + J_lines[r, 2 * i + 1] * tangent_c) * sigmas[i, 0]
            H_lines[r, 2 * i + 1] = J_lines[r, 2 * i + 1] * sigmas[i, 1]
    # H = [I, 0, -([C r]x + J_att), 0, 0]
    lever_w = C_bw @ lever_b
    H[:, :] = 0.0
    for r in range(3):
        H[r, r] = 1.0
    H[0, 7], H[0, 8] = lever_w[2], -lever_w[1]
    H[1, 6], H[1, 8] = -lever_w[2], lever_w[0]
    H[2, 6], H[2, 7] = lever_w[1], -lever_w[0]
    for r in range(3):
        for s in range(3):
            H[r, 6 + s] -= J_att[r, s]
    if triangle:
        return 0, 3
    # edges only: cross-track and height, P = [x_r z_r]ᵀ (the threshold's columns move only the
    # along-track component)
    P = np.empty((2, 3))
    P[0], P[1] = R_wr[:, 0], R_wr[:, 2]
    y2, H2, R2, L2 = P @ y, P @ H, P @ R @ P.T, P @ H_lines
    y[:2], H[:2], R[:2, :2], H_lines[:2] = y2, H2, R2, L2
    return 0, 2
