"""The filter update, compiled (numba): NIS gate, Joseph form, injection and reset.

:meth:`fusion.eskf.ErrorStateKalmanFilter.update` is its public face (and documents the steps);
``docs/conventions.md`` § "Error-state filter" derives the injection and the reset Jacobian. A
per-frame update on 15 states is a few thousand flops: in numpy its ~20 small calls cost 0.3 ms,
compiled it costs microseconds. The results match filterpy's Joseph-form update
(``tests/test_eskf.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import _integrate
from fusion._integrate import _quat_mul, _rotvec_quat
from fusion._jit_cache import drop_stale_caches

drop_stale_caches(__file__, [_integrate.__file__])


@njit(cache=True, inline="always")
def _cholesky(A, Lower):
    """Lower Cholesky factor of the symmetric ``A`` into ``Lower``; False if not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= Lower[j, k] * Lower[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        Lower[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= Lower[i, k] * Lower[j, k]
            Lower[i, j] = s / d
        for i in range(j):
            Lower[i, j] = 0.0
    return True


@njit(cache=True, inline="always")
def _cho_solve(Lower, B):
    """``A⁻¹ B`` in place for ``A = L Lᵀ``."""
    n, m = B.shape
    for c in range(m):
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= Lower[i, k] * B[k, c]
            B[i, c] = s / Lower[i, i]
        for i in range(n - 1, -1, -1):
            s = B[i, c]
            for k in range(i + 1, n):
                s -= Lower[k, i] * B[k, c]
            B[i, c] = s / Lower[i, i]


@njit(cache=True)
def symmetric_positive_definite(P, floor):
    """``P`` symmetrised in place; if not positive definite, its eigenvalues clipped to ``floor``.
    Returns True when it needed that repair."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    if _cholesky(P, np.empty((n, n))):
        return False
    w, V = np.linalg.eigh(P)
    for k in range(n):
        w[k] = max(w[k], floor)
    P[:, :] = (V * w) @ V.T
    return True


@njit(cache=True)
def update(x, P, y, H, R, gate, dx):
    """One update of the nominal vector ``x`` (16, or 17 with the time offset) and covariance ``P``
    (15x15 or 16x16) in place.

    Returns ``(nis, log det S, accepted, repaired)``; ``dx`` receives the correction (zero when
    the NIS is above ``gate`` or ``S`` is not positive definite, and then nothing changes).
    The Joseph form ``(I - K H) P (I - K H)ᵀ + K R Kᵀ`` is evaluated as its two products, each a
    rank-``m`` correction (``A = P - K (H P)``, then ``A - (A Hᵀ) Kᵀ``): the same products,
    grouped so that they cost O(n² m) instead of O(n³).
    """
    n, m = P.shape[0], y.shape[0]
    dx[:] = 0.0
    HP = np.zeros((m, n))
    for r in range(m):
        for k in range(n):
            h = H[r, k]
            if h != 0.0:
                for j in range(n):
                    HP[r, j] += h * P[k, j]
    S = R.copy()
    for r in range(m):
        for c in range(m):
            s = 0.0
            for k in range(n):
                s += HP[r, k] * H[c, k]
            S[r, c] += s
    Lower = np.empty((m, m))
    if not _cholesky(S, Lower):
        return math.inf, math.inf, False, False
    # one solve for S⁻¹ y and S⁻¹ H P
    B = np.empty((m, n + 1))
    B[:, 0] = y
    B[:, 1:] = HP
    _cho_solve(Lower, B)
    nis = 0.0
    log_det = 0.0
    for i in range(m):
        nis += y[i] * B[i, 0]
        log_det += 2.0 * math.log(Lower[i, i])
    if not (math.isfinite(nis) and nis <= gate):
        return nis, log_det, False, False
    K = np.empty((n, m))  # P Hᵀ S⁻¹
    for i in range(n):
        s = 0.0
        for k in range(m):
            K[i, k] = B[k, 1 + i]
            s += K[i, k] * y[k]
        dx[i] = s
    A = P.copy()
    for i in range(n):
        for k in range(m):
            kk = K[i, k]
            for j in range(n):
                A[i, j] -= kk * HP[k, j]
    AHt = np.zeros((n, m))
    for i in range(n):
        for c in range(m):
            s = 0.0
            for k in range(n):
                s += A[i, k] * H[c, k]
            AHt[i, c] = s
    KR = K @ R
    for i in range(n):
        for j in range(n):
            s = A[i, j]
            for k in range(m):
                s += (KR[i, k] - AHt[i, k]) * K[j, k]
            P[i, j] = s
    # x ⊞ δx, then P ← G P Gᵀ with G = I + [δθ/2]x on the attitude block (global error)
    for i in range(6):
        x[i] += dx[i]
    for i in range(n - 9):  # biases, and the time offset when it is estimated
        x[10 + i] += dx[9 + i]
    b0, b1, b2, b3 = _rotvec_quat(dx[6], dx[7], dx[8])
    q0, q1, q2, q3 = _quat_mul(b0, b1, b2, b3, x[6], x[7], x[8], x[9])
    norm = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    x[6], x[7], x[8], x[9] = q0 * norm, q1 * norm, q2 * norm, q3 * norm
    h0, h1, h2 = 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8]
    G = np.array([[1.0, -h2, h1], [h2, 1.0, -h0], [-h1, h0, 1.0]])
    _reset(P, G)
    repaired = symmetric_positive_definite(P, 1e-18)
    return nis, log_det, True, repaired


@njit(cache=True, inline="always")
def _reset(P, G):
    """``P ← G P Gᵀ`` for ``G`` the identity but for the attitude block (rows/columns 6-8)."""
    n = P.shape[0]
    rows = np.empty((3, n))
    for a in range(3):
        for j in range(n):
            rows[a, j] = G[a, 0] * P[6, j] + G[a, 1] * P[7, j] + G[a, 2] * P[8, j]
    P[6:9, :] = rows
    cols = np.empty((n, 3))
    for i in range(n):
        for a in range(3):
            cols[i, a] = P[i, 6] * G[a, 0] + P[i, 7] * G[a, 1] + P[i, 8] * G[a, 2]
    P[:, 6:9] = cols
