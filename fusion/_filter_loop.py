"""The filter loop of the ``line-position`` mode, compiled (numba).

:class:`fusion.pipeline._FilterLoop` runs every mode through the measurement interface in Python;
for the paper's design (the default mode) it hands the same arrays to :func:`run` instead, which
does the same steps with the compiled propagation (:mod:`fusion._integrate`), measurement
(:mod:`fusion._line_position`) and update (:mod:`fusion._update`). In Python the loop's own
bookkeeping cost ~0.1 ms a frame, five times the arithmetic. ``tests/test_filter.py`` checks that
both loops give the same result.

Epoch status codes (``status`` output): 0 accepted, 1 gated, 2 no measurement for a reason of the
frame's own (``reason`` of :class:`fusion.measurements._UnpackedLines`), ``10 + s`` unsolvable
with :class:`vision.pose.Status` ``s``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import _integrate, _line_position, _update
from fusion._jit_cache import drop_stale_caches
from vision import _position_kernel

drop_stale_caches(__file__, [m.__file__ for m in (_integrate, _line_position, _update,
                                                  _position_kernel)])

ACCEPTED, GATED, UNAVAILABLE, UNSOLVABLE = 0, 1, 2, 10


@njit(cache=True)
def propagate_span(t, gyro, accel, gap_from, gap_to, i0, i1, x, P, Phi, with_phi, earth, w_ie,
                   q_psd, gap, pos, vel, quat, p_diag, b_a, b_g):
    """Propagate ``x, P`` from grid index ``i0`` to ``i1`` (inclusive), ``Phi`` the transition
    matrix (the identity unless ``with_phi``: only the smoother needs it).

    Step ``k`` of the grid that lies in an IMU gap runs from ``gap_from[k]`` to ``gap_to[k]``
    seconds into it (zero elsewhere): over a gap the rate and acceleration were not measured
    (``gap[0]`` rad/s, ``gap[1]`` m/s², 1σ, constant over the gap), so the attitude, velocity and
    position variances grow to ``(σ_ω τ)²``, ``(σ_a τ)²`` and ``(σ_a τ²/2)²`` at ``τ`` into it,
    however the measurement epochs split it. Returns the number of gaps begun.
    """
    n = P.shape[0]
    Phi[:, :] = 0.0
    for i in range(n):
        Phi[i, i] = 1.0
    if i1 == i0:
        return 0
    s0, s1 = i0, i1 + 1
    g = gyro[s0:s1].copy()
    a = accel[s0:s1].copy()
    for k in range(s1 - s0):
        for c in range(3):
            g[k, c] -= x[13 + c]
            a[k, c] -= x[10 + c]
    _integrate.propagate(t[s0:s1], g, a, x[0:3].copy(), x[3:6].copy(), x[6:10].copy(), earth,
                         w_ie, _integrate.gravity_jacobian(x[0], x[1], x[2], earth), q_psd, P,
                         Phi, with_phi, pos[s0:s1], vel[s0:s1], quat[s0:s1], p_diag[s0:s1])
    x[0:3], x[3:6], x[6:10] = pos[i1], vel[i1], quat[i1]
    gaps = 0
    for k in range(s0 + 1, s1):
        t1 = gap_to[k]
        if t1 > 0.0:
            t0 = gap_from[k]
            gaps += t0 == 0.0
            for c in range(3):
                P[6 + c, 6 + c] += gap[0] ** 2 * (t1 * t1 - t0 * t0)
                P[3 + c, 3 + c] += gap[1] ** 2 * (t1 * t1 - t0 * t0)
                P[c, c] += gap[1] ** 2 * (t1**4 - t0**4) / 4.0
    for k in range(s0, s1):
        b_a[k] = x[10:13]
        b_g[k] = x[13:16]
    return gaps


@njit(cache=True)
def _decay(x, P, Phi, with_phi, start, sigma, tau, dt):
    """The lines' correlated error states over ``dt`` (``fusion.line_bias.CorrelatedLineErrors.
    propagate``, the same arithmetic): ``b ← φ b``, ``P ← D P Dᵀ + Q``, ``Φ ← D Φ``."""
    if start < 0 or dt <= 0.0:
        return
    phi = math.exp(-dt / tau)
    n = P.shape[0]
    for i in range(start, start + 6):
        x[i + 1] *= phi
        for j in range(n):
            P[i, j] *= phi
            P[j, i] *= phi
            if with_phi:
                Phi[i, j] *= phi
        P[i, i] += sigma[i - start] ** 2 * (1.0 - phi * phi)


@njit(cache=True)
def _mark(cursor, x, P, pos, vel, quat, p_diag, b_a, b_g):
    pos[cursor], vel[cursor], quat[cursor] = x[0:3], x[3:6], x[6:10]
    b_a[cursor], b_g[cursor] = x[10:13], x[13:16]
    for i in range(P.shape[0]):
        p_diag[cursor, i] = P[i, i]


@njit(cache=True)
def run(t, gyro, accel, gap_from, gap_to, index, frame_of_epoch, x, P, with_phi, earth, w_ie,
        q_psd, gap,
        R_cb, lever_b, intrinsics, K_inv_T, corners_w, pairs, R_wr, origin_w, half_length,
        half_width, coeffs, cov, reference, sigmas, seen, available, use_measured, closed_form,
        noise_var_scale, gates, bias_start, bias_sigma, bias_tau, pos, vel, quat, p_diag, b_a,
        b_g, epoch_x, epoch_P, pred_x, pred_P, Phi, status, nis, dof, log_det_S, innovation,
        correction):
    """The loop over the epochs (module docstring); returns ``(repairs, gaps)``. ``gates[m]`` is
    the NIS gate of ``m`` components; ``innovation`` (epochs, 3) holds ``dof`` entries a row.
    ``bias_start >= 0``: the lines' correlated errors are the six error states from there
    (:mod:`fusion.line_bias`, σ ``bias_sigma`` (6,), correlation time ``bias_tau``)."""
    n_err = P.shape[0]
    y, H, R = np.empty(3), np.empty((3, n_err)), np.empty((3, 3))
    H_lines = np.empty((3, 6))
    dx = np.empty(n_err)
    cursor = index[0]
    epoch_x[0], epoch_P[0] = x, P
    _mark(cursor, x, P, pos, vel, quat, p_diag, b_a, b_g)
    repairs, gaps = 0, 0
    for k in range(frame_of_epoch.shape[0]):
        target = index[k + 1]
        gaps += propagate_span(t, gyro, accel, gap_from, gap_to, cursor, target, x, P,
                               Phi[k + 1], with_phi, earth, w_ie, q_psd, gap, pos, vel, quat, p_diag, b_a,
                               b_g)
        _decay(x, P, Phi[k + 1], with_phi, bias_start, bias_sigma, bias_tau, t[target] - t[cursor])
        cursor = target
        pred_x[k + 1], pred_P[k + 1] = x, P
        i = frame_of_epoch[k]
        if not available[i]:
            status[k] = UNAVAILABLE
            epoch_x[k + 1], epoch_P[k + 1] = x, P
            continue
        code, rows = _line_position.matrices(
            x, R_cb, lever_b, intrinsics, K_inv_T, corners_w, pairs, R_wr, origin_w,
            half_length, half_width, coeffs[i], cov[i], reference[i], sigmas[i], seen[i],
            use_measured, closed_form, y, H, R, H_lines)
        if code != 0:
            status[k] = UNSOLVABLE + code
            epoch_x[k + 1], epoch_P[k + 1] = x, P
            continue
        if bias_start >= 0:  # the line errors' columns, and their estimate out of y
            for r in range(rows):
                for c in range(6):
                    H[r, bias_start + c] = H_lines[r, c]
                    y[r] -= H_lines[r, c] * x[bias_start + 1 + c]
        Rm = R[:rows, :rows] * noise_var_scale
        value, log_det, accepted, repaired = _update.update(
            x, P, y[:rows].copy(), np.ascontiguousarray(H[:rows]), Rm, gates[rows], dx)
        nis[k], dof[k], log_det_S[k] = value, rows, log_det
        innovation[k, :rows] = y[:rows]
        status[k] = ACCEPTED if accepted else GATED
        correction[k] = dx
        repairs += repaired
        epoch_x[k + 1], epoch_P[k + 1] = x, P
        # the next span rewrites this row from the same state; not when it is empty (two
        # epochs on one grid sample, or the last epoch on the last sample)
        _mark(cursor, x, P, pos, vel, quat, p_diag, b_a, b_g)
    Phi_last = np.empty((n_err, n_err))
    last = t.shape[0] - 1
    gaps += propagate_span(t, gyro, accel, gap_from, gap_to, cursor, last, x, P,
                           Phi_last, False, earth, w_ie, q_psd, gap, pos, vel, quat, p_diag, b_a, b_g)
    _decay(x, P, Phi_last, False, bias_start, bias_sigma, bias_tau, t[last] - t[cursor])
    return repairs, gaps
