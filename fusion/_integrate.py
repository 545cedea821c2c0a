"""The strapdown hot loop, compiled with numba (the only compiled module of the package).

Kept apart, as pyins keeps ``_numba_integrate.py``, so that everything else stays readable numpy.
The algorithm is documented in :mod:`fusion.ins`; quaternions are Hamilton, scalar last
``(x, y, z, w)`` like scipy's, and represent ``C_b^w``.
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
def integrate(t, gyro, accel, p0, v0, q0, earth, w_ie, pos, vel, quat):
    """Integrate rate-type IMU samples from the state at ``t[0]``; fills ``pos, vel, quat``."""
    n = t.shape[0]
    px, py, pz = p0[0], p0[1], p0[2]
    vx, vy, vz = v0[0], v0[1], v0[2]
    q0_, q1_, q2_, q3_ = q0[0], q0[1], q0[2], q0[3]
    wx, wy, wz = w_ie[0], w_ie[1], w_ie[2]
    pos[0, 0], pos[0, 1], pos[0, 2] = px, py, pz
    vel[0, 0], vel[0, 1], vel[0, 2] = vx, vy, vz
    quat[0, 0], quat[0, 1], quat[0, 2], quat[0, 3] = q0_, q1_, q2_, q3_
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        # linear model of rate and specific force over the step: f(τ) = a + b τ/dt
        agx, agy, agz = gyro[k - 1, 0], gyro[k - 1, 1], gyro[k - 1, 2]
        bgx, bgy, bgz = gyro[k, 0] - agx, gyro[k, 1] - agy, gyro[k, 2] - agz
        aax, aay, aaz = accel[k - 1, 0], accel[k - 1, 1], accel[k - 1, 2]
        bax, bay, baz = accel[k, 0] - aax, accel[k, 1] - aay, accel[k, 2] - aaz
        dt2 = dt * dt / 12.0
        # rotation vector with coning, exact for a constant rate
        gix, giy, giz = (agx + 0.5 * bgx) * dt, (agy + 0.5 * bgy) * dt, (agz + 0.5 * bgz) * dt
        thx = gix + (agy * bgz - agz * bgy) * dt2
        thy = giy + (agz * bgx - agx * bgz) * dt2
        thz = giz + (agx * bgy - agy * bgx) * dt2
        # velocity increment in b(k-1) with rotation and sculling terms
        aix, aiy, aiz = (aax + 0.5 * bax) * dt, (aay + 0.5 * bay) * dt, (aaz + 0.5 * baz) * dt
        dvx = (aix + (agy * baz - agz * bay + aay * bgz - aaz * bgy) * dt2
               + 0.5 * (giy * aiz - giz * aiy))
        dvy = (aiy + (agz * bax - agx * baz + aaz * bgx - aax * bgz) * dt2
               + 0.5 * (giz * aix - gix * aiz))
        dvz = (aiz + (agx * bay - agy * bax + aax * bgy - aay * bgx) * dt2
               + 0.5 * (gix * aiy - giy * aix))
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
        cx = 2.0 * (wy * hz - wz * hy)
        cy = 2.0 * (wz * hx - wx * hz)
        cz = 2.0 * (wx * hy - wy * hx)
        nvx, nvy, nvz = vx + ux + (gx - cx) * dt, vy + uy + (gy - cy) * dt, vz + uz + (gz - cz) * dt
        # trapezoidal position
        px += 0.5 * (vx + nvx) * dt
        py += 0.5 * (vy + nvy) * dt
        pz += 0.5 * (vz + nvz) * dt
        vx, vy, vz = nvx, nvy, nvz
        # attitude: q_k = q(-ω_ie dt) ⊗ q_(k-1) ⊗ q(θ)
        b0, b1, b2, b3 = _rotvec_quat(thx, thy, thz)
        q0_, q1_, q2_, q3_ = _quat_mul(q0_, q1_, q2_, q3_, b0, b1, b2, b3)
        if wx != 0.0 or wy != 0.0 or wz != 0.0:
            e0, e1, e2, e3 = _rotvec_quat(-ex, -ey, -ez)
            q0_, q1_, q2_, q3_ = _quat_mul(e0, e1, e2, e3, q0_, q1_, q2_, q3_)
        norm = 1.0 / math.sqrt(q0_ * q0_ + q1_ * q1_ + q2_ * q2_ + q3_ * q3_)
        q0_, q1_, q2_, q3_ = q0_ * norm, q1_ * norm, q2_ * norm, q3_ * norm
        pos[k, 0], pos[k, 1], pos[k, 2] = px, py, pz
        vel[k, 0], vel[k, 1], vel[k, 2] = vx, vy, vz
        quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3] = q0_, q1_, q2_, q3_


def warm_up() -> None:
    """Compile (or load from the cache) once, outside any timing."""
    t = np.array([0.0, 0.005])
    z3 = np.zeros((2, 3))
    integrate(t, z3, z3, np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]),
              np.array([9.8, 0.0, 0.0, 6.4e6]), np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)),
              np.zeros((2, 4)))
