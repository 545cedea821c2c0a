"""The strapdown hot loop, compiled with numba.

Kept apart, as pyins keeps ``_numba_integrate.py``, so that everything else stays readable numpy.
The algorithm is documented in :mod:`fusion.ins`; quaternions are Hamilton, scalar last
``(x, y, z, w)`` like scipy's, and represent ``C_b^w``.

One mechanization step (:func:`_step`) serves two loops: :func:`integrate` (the free INS) and
:func:`propagate` (the error-state filter's prediction, which also carries the error covariance
on the transition matrix of ``docs/conventions.md`` § "Error-state filter").
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _quat_mul(a0, a1, a2, a3, b0, b1, b2, b3):
    # Hamilton product a ⊗ b, scalar last
    return (a3 * b0 + a0 * b3 + a1 * b2 - a2 * b1,
            a3 * b1 - a0 * b2 + a1 * b3 + a2 * b0,
            a3 * b2 + a0 * b1 - a1 * b0 + a2 * b3,
            a3 * b3 - a0 * b0 - a1 * b1 - a2 * b2)


@njit(cache=True, inline="always")
def _rotvec_quat(x, y, z):
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-8:
        # series of sin(a/2)/a and cos(a/2); exact to double precision here
        s = 0.5 - angle * angle / 48.0
        return x * s, y * s, z * s, 1.0 - angle * angle / 8.0
    s = math.sin(0.5 * angle) / angle
    return x * s, y * s, z * s, math.cos(0.5 * angle)


@njit(cache=True, inline="always")
def _gravity(px, py, pz, earth):
    g0, grad, spherical, radius = earth[0], earth[1], earth[2], earth[3]
    if spherical == 0.0:
        return 0.0, 0.0, g0 + grad * pz
    rx, ry, rz = -px, -py, radius - pz
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = g0 * radius * radius / (r * r * r)
    return k * rx, k * ry, k * rz


@njit(cache=True)
def gravity_jacobian(px, py, pz, earth):
    """``∂g/∂p`` (3x3) of :func:`_gravity` (derivation: :func:`fusion.error_state.gravity_jacobian`)."""
    J = np.zeros((3, 3))
    g0, grad, spherical, radius = earth[0], earth[1], earth[2], earth[3]
    if spherical == 0.0:
        J[2, 2] = grad
        return J
    rx, ry, rz = -px, -py, radius - pz
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    u = (rx / r, ry / r, rz / r)
    k = g0 * radius * radius / (r * r * r)
    for i in range(3):
        for j in range(3):
            J[i, j] = -k * ((1.0 if i == j else 0.0) - 3.0 * u[i] * u[j])
    return J


@njit(cache=True, inline="always")
def _step(dt, g0, g1, a0, a1, p, v, q, earth, w_ie):
    """One step from sample ``g0, a0`` to ``g1, a1`` (3-tuples); returns (p, v, q, f_w).

    ``f_w`` is the mean specific force of the step in ``w`` (for the error model's ``F``).
    """
    px, py, pz = p
    vx, vy, vz = v
    q0_, q1_, q2_, q3_ = q
    wx, wy, wz = w_ie
    # linear model of rate and specific force over the step: f(τ) = a + b τ/dt
    agx, agy, agz = g0
    bgx, bgy, bgz = g1[0] - agx, g1[1] - agy, g1[2] - agz
    aax, aay, aaz = a0
    bax, bay, baz = a1[0] - aax, a1[1] - aay, a1[2] - aaz
    dt2 = dt * dt / 12.0
    # rotation vector with coning, exact for a constant rate
    gix, giy, giz = (agx + 0.5 * bgx) * dt, (agy + 0.5 * bgy) * dt, (agz + 0.5 * bgz) * dt
    thx = gix + (agy * bgz - agz * bgy) * dt2
    thy = giy + (agz * bgx - agx * bgz) * dt2
    thz = giz + (agx * bgy - agy * bgx) * dt2
    # velocity increment in b(k-1) with the rotation term ½ θ x Δv of the trapezoidal increments;
    # the linear model's own dt²/12 sculling cross terms are left out: for instantaneous samples
    # of smooth signals they are of the order of that model's curvature error and make the
    # increment worse (docs in fusion.ins; tests/test_ins.py::test_sculling_motion)
    aix, aiy, aiz = (aax + 0.5 * bax) * dt, (aay + 0.5 * bay) * dt, (aaz + 0.5 * baz) * dt
    dvx = aix + 0.5 * (giy * aiz - giz * aiy)
    dvy = aiy + 0.5 * (giz * aix - gix * aiz)
    dvz = aiz + 0.5 * (gix * aiy - giy * aix)
    # to the navigation frame with C_b^w(k-1)
    xx, yy, zz = q0_ * q0_, q1_ * q1_, q2_ * q2_
    xy, xz, yz = q0_ * q1_, q0_ * q2_, q1_ * q2_
    wx_, wy_, wz_ = q3_ * q0_, q3_ * q1_, q3_ * q2_
    ux = (1 - 2 * (yy + zz)) * dvx + 2 * (xy - wz_) * dvy + 2 * (xz + wy_) * dvz
    uy = 2 * (xy + wz_) * dvx + (1 - 2 * (xx + zz)) * dvy + 2 * (yz - wx_) * dvz
    uz = 2 * (xz - wy_) * dvx + 2 * (yz + wx_) * dvy + (1 - 2 * (xx + yy)) * dvz
    # the navigation frame turns by ω_ie dt during the step: half of it applies on average
    ex, ey, ez = wx * dt, wy * dt, wz * dt
    ux, uy, uz = (ux - 0.5 * (ey * uz - ez * uy), uy - 0.5 * (ez * ux - ex * uz),
                  uz - 0.5 * (ex * uy - ey * ux))
    # gravity and Coriolis at the predicted mid-step state
    mx, my, mz = px + 0.5 * vx * dt, py + 0.5 * vy * dt, pz + 0.5 * vz * dt
    gx, gy, gz = _gravity(mx, my, mz, earth)
    hx, hy, hz = vx + 0.5 * (ux + gx * dt), vy + 0.5 * (uy + gy * dt), vz + 0.5 * (uz + gz * dt)
    ccx = 2.0 * (wy * hz - wz * hy)
    ccy = 2.0 * (wz * hx - wx * hz)
    ccz = 2.0 * (wx * hy - wy * hx)
    nvx, nvy, nvz = vx + ux + (gx - ccx) * dt, vy + uy + (gy - ccy) * dt, vz + uz + (gz - ccz) * dt
    # trapezoidal position
    px += 0.5 * (vx + nvx) * dt
    py += 0.5 * (vy + nvy) * dt
    pz += 0.5 * (vz + nvz) * dt
    # attitude: q_k = q(-ω_ie dt) ⊗ q_(k-1) ⊗ q(θ)
    b0, b1, b2, b3 = _rotvec_quat(thx, thy, thz)
    q0_, q1_, q2_, q3_ = _quat_mul(q0_, q1_, q2_, q3_, b0, b1, b2, b3)
    if wx != 0.0 or wy != 0.0 or wz != 0.0:
        e0, e1, e2, e3 = _rotvec_quat(-ex, -ey, -ez)
        q0_, q1_, q2_, q3_ = _quat_mul(e0, e1, e2, e3, q0_, q1_, q2_, q3_)
    norm = 1.0 / math.sqrt(q0_ * q0_ + q1_ * q1_ + q2_ * q2_ + q3_ * q3_)
    inv_dt = 1.0 / dt
    return ((px, py, pz), (nvx, nvy, nvz),
            (q0_ * norm, q1_ * norm, q2_ * norm, q3_ * norm),
            (ux * inv_dt, uy * inv_dt, uz * inv_dt))


@njit(cache=True)
def integrate(t, gyro, accel, p0, v0, q0, earth, w_ie, pos, vel, quat):
    """Integrate rate-type IMU samples from the state at ``t[0]``; fills ``pos, vel, quat``."""
    n = t.shape[0]
    p = (p0[0], p0[1], p0[2])
    v = (v0[0], v0[1], v0[2])
    q = (q0[0], q0[1], q0[2], q0[3])
    w = (w_ie[0], w_ie[1], w_ie[2])
    pos[0, 0], pos[0, 1], pos[0, 2] = p
    vel[0, 0], vel[0, 1], vel[0, 2] = v
    quat[0, 0], quat[0, 1], quat[0, 2], quat[0, 3] = q
    for k in range(1, n):
        p, v, q, _ = _step(t[k] - t[k - 1], (gyro[k - 1, 0], gyro[k - 1, 1], gyro[k - 1, 2]),
                           (gyro[k, 0], gyro[k, 1], gyro[k, 2]),
                           (accel[k - 1, 0], accel[k - 1, 1], accel[k - 1, 2]),
                           (accel[k, 0], accel[k, 1], accel[k, 2]), p, v, q, earth, w)
        pos[k, 0], pos[k, 1], pos[k, 2] = p
        vel[k, 0], vel[k, 1], vel[k, 2] = v
        quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3] = q


@njit(cache=True, inline="always")
def _apply_F(C, f_w, grav_jac, w, X, out, full_gravity, rotating):
    """``out = F X`` for the error state [δp, δv, δθ, δb_a, δb_g, ...] (docs/conventions.md).

    F is sparse: the products are written block by block (about 1/4 of a dense product). Flat
    gravity has only ``∂g_z/∂z`` (``full_gravity`` False) and a runway without latitude no Earth
    rate (``rotating`` False): their terms are then skipped, not multiplied by zero.
    """
    n = X.shape[1]
    for j in range(n):
        # δp' = δv
        out[0, j] = X[3, j]
        out[1, j] = X[4, j]
        out[2, j] = X[5, j]
        t0, t1, t2 = X[6, j], X[7, j], X[8, j]
        # δv' = -[f_w]x δθ - C δb_a + (∂g/∂p) δp - 2 [ω_ie]x δv
        a0, a1, a2 = X[9, j], X[10, j], X[11, j]
        out[3, j] = -(f_w[1] * t2 - f_w[2] * t1) - (C[0, 0] * a0 + C[0, 1] * a1 + C[0, 2] * a2)
        out[4, j] = -(f_w[2] * t0 - f_w[0] * t2) - (C[1, 0] * a0 + C[1, 1] * a1 + C[1, 2] * a2)
        out[5, j] = -(f_w[0] * t1 - f_w[1] * t0) - (C[2, 0] * a0 + C[2, 1] * a1 + C[2, 2] * a2)
        if full_gravity:
            for r in range(3):
                out[3 + r, j] += (grav_jac[r, 0] * X[0, j] + grav_jac[r, 1] * X[1, j]
                                  + grav_jac[r, 2] * X[2, j])
        else:
            out[5, j] += grav_jac[2, 2] * X[2, j]
        # δθ' = -[ω_ie]x δθ - C δb_g
        g0, g1, g2 = X[12, j], X[13, j], X[14, j]
        out[6, j] = -(C[0, 0] * g0 + C[0, 1] * g1 + C[0, 2] * g2)
        out[7, j] = -(C[1, 0] * g0 + C[1, 1] * g1 + C[1, 2] * g2)
        out[8, j] = -(C[2, 0] * g0 + C[2, 1] * g1 + C[2, 2] * g2)
        if rotating:
            v0, v1, v2 = X[3, j], X[4, j], X[5, j]
            out[3, j] -= 2.0 * (w[1] * v2 - w[2] * v1)
            out[4, j] -= 2.0 * (w[2] * v0 - w[0] * v2)
            out[5, j] -= 2.0 * (w[0] * v1 - w[1] * v0)
            out[6, j] -= w[1] * t2 - w[2] * t1
            out[7, j] -= w[2] * t0 - w[0] * t2
            out[8, j] -= w[0] * t1 - w[1] * t0
        for r in range(9, out.shape[0]):
            out[r, j] = 0.0


@njit(cache=True)
def propagate(t, gyro, accel, p0, v0, q0, earth, w_ie, grav_jac, q_psd, P, Phi, with_phi,
              pos, vel, quat, p_diag):
    """Nominal state and error covariance over ``t`` (bias-corrected samples).

    Per step ``Φ = I + F dt`` and ``Q = diag(q_psd) dt`` (white noise densities and bias random
    walks, docs/conventions.md); ``P`` is updated in place (``P ← Φ P Φᵀ + Q``) and, with
    ``with_phi``, the accumulated ``Phi ← Φ Phi`` that the smoother needs. ``pos, vel, quat`` and
    ``p_diag`` (diagonal of P) receive every sample's values, row 0 being the start.
    """
    n = t.shape[0]
    m = P.shape[0]
    p = (p0[0], p0[1], p0[2])
    v = (v0[0], v0[1], v0[2])
    q = (q0[0], q0[1], q0[2], q0[3])
    w = (w_ie[0], w_ie[1], w_ie[2])
    C = np.empty((3, 3))
    A = np.empty((m, m))
    B = np.empty((m, m))
    At = np.empty((m, m))
    pos[0, 0], pos[0, 1], pos[0, 2] = p
    vel[0, 0], vel[0, 1], vel[0, 2] = v
    quat[0, 0], quat[0, 1], quat[0, 2], quat[0, 3] = q
    for i in range(m):
        p_diag[0, i] = P[i, i]
    full_gravity = False
    for i in range(3):
        for j in range(3):
            if (i != 2 or j != 2) and grav_jac[i, j] != 0.0:
                full_gravity = True
    rotating = w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        # C_b^w at the start of the step, with the step's mean specific force
        x, y, z, s = q
        C[0, 0], C[0, 1], C[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - s * z), 2 * (x * z + s * y)
        C[1, 0], C[1, 1], C[1, 2] = 2 * (x * y + s * z), 1 - 2 * (x * x + z * z), 2 * (y * z - s * x)
        C[2, 0], C[2, 1], C[2, 2] = 2 * (x * z - s * y), 2 * (y * z + s * x), 1 - 2 * (x * x + y * y)
        p, v, q, f_w = _step(dt, (gyro[k - 1, 0], gyro[k - 1, 1], gyro[k - 1, 2]),
                             (gyro[k, 0], gyro[k, 1], gyro[k, 2]),
                             (accel[k - 1, 0], accel[k - 1, 1], accel[k - 1, 2]),
                             (accel[k, 0], accel[k, 1], accel[k, 2]), p, v, q, earth, w)
        # P ← (I + F dt) P (I + F dt)ᵀ + Q dt = P + dt (A + Aᵀ) + dt² F Aᵀ + Q dt, A = F P;
        # F Aᵀ = F P Fᵀ is symmetric, as is the sum: the upper triangle is computed and mirrored
        _apply_F(C, f_w, grav_jac, w, P, A, full_gravity, rotating)
        for i in range(m):
            for j in range(m):
                At[i, j] = A[j, i]
        _apply_F(C, f_w, grav_jac, w, At, B, full_gravity, rotating)
        for i in range(m):
            for j in range(i, m):
                value = P[i, j] + dt * (A[i, j] + A[j, i]) + dt * dt * B[i, j]
                P[i, j] = value
                P[j, i] = value
            P[i, i] += q_psd[i] * dt
        if with_phi:
            # Phi ← (I + F dt) Phi
            _apply_F(C, f_w, grav_jac, w, Phi, A, full_gravity, rotating)
            for i in range(m):
                for j in range(m):
                    Phi[i, j] += dt * A[i, j]
        pos[k, 0], pos[k, 1], pos[k, 2] = p
        vel[k, 0], vel[k, 1], vel[k, 2] = v
        quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3] = q
        for i in range(m):
            p_diag[k, i] = P[i, i]


def warm_up() -> None:
    """Compile (or load from the cache) once, outside any timing."""
    t = np.array([0.0, 0.005])
    z3 = np.zeros((2, 3))
    earth = np.array([9.8, 0.0, 0.0, 6.4e6])
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    integrate(t, z3, z3, np.zeros(3), np.zeros(3), q0, earth, np.zeros(3), np.zeros((2, 3)),
              np.zeros((2, 3)), np.zeros((2, 4)))
    propagate(t, z3, z3, np.zeros(3), np.zeros(3), q0, earth, np.zeros(3), np.zeros((3, 3)),
              np.zeros(15), np.eye(15), np.eye(15), True, np.zeros((2, 3)), np.zeros((2, 3)),
              np.zeros((2, 4)), np.zeros((2, 15)))
