"""The error state of the filter: its layout, dynamics, noise, and the nominal-state algebra.

Nominal state ``x`` (:class:`NominalState`): IMU position ``p`` and velocity ``v`` in ``w``, attitude
``C_b^w`` (quaternion, scalar last), accelerometer and gyro biases ``b_a``, ``b_g`` in the body
frame. Error state ``δx = [δp, δv, δθ, δb_a, δb_g]`` (15), defined by (``docs/conventions.md``,
§ "Error-state filter"; Solà 2017 §7 "global" angular error; Groves 2013 §14.2):

    p_true = p + δp,   v_true = v + δv,   C_true = exp([δθ]x) C,   b_true = b + δb.

``δθ`` is expressed in ``w`` like every attitude error of the product, so the camera attitude
``C_c^w = C_b^w C_c^b`` has the same error as the IMU's. The continuous error dynamics with
``ω = ω_meas - b_g``, ``f = f_meas - b_a``, ``f_w = C f``:

    δp' = δv
    δv' = -[f_w]x δθ - C δb_a + (∂g/∂p) δp - 2 [ω_ie]x δv - C n_a
    δθ' = -[ω_ie]x δθ - C δb_g - C n_g
    δb' = w_b   (random walks)

The biases are random walks whose densities make their growth over the bias correlation time equal
to the IMU model's (Gauss-Markov: ``2σ²/τ``, the GM process's own driving noise, which its
random-walk approximation matches for ``t << τ``; random walk: ``σ²/τ``). An approach lasts a
minute against a correlation time of minutes, so the decay of a Gauss-Markov state would add
nothing observable and would pull the turn-on bias, which does not decay, toward zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusion import _integrate
from fusion.earth import EarthModel
from fusion.errors import FusionError
from fusion.imu_model import ImuGrade

#: Error-state blocks.
POS, VEL, ATT, BA, BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
N_ERROR = 15
#: Nominal-state vector layout: p (3), v (3), quaternion C_b^w (4, scalar last), b_a (3), b_g (3).
N_NOMINAL = 16
#: With the camera-IMU time offset estimated (``fusion.time_offset``) it is the 16th error
#: component and the 17th nominal one: additive like the biases. Vectors and matrices longer than
#: ``N_ERROR`` / ``N_NOMINAL`` carry it; the algebra below passes such trailing components through.
TIME_OFFSET, NOMINAL_TIME_OFFSET = 15, 16


def skew(v: ArrayLike) -> NDArray[np.float64]:
    """``[v]x``, the matrix of ``v x ·``."""
    x, y, z = np.asarray(v, float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """``a x b`` of two 3-vectors (``np.cross`` costs ~10x more on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def quaternion_matrix(q: NDArray) -> NDArray[np.float64]:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)`` (Hamilton), as scipy's ``as_matrix``
    but without constructing a ``Rotation`` (the per-frame path calls it several times)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class NominalState:
    """Nominal state at ``time``; ``quaternion`` is ``C_b^w`` (Hamilton, scalar last)."""

    time: float
    position_w: NDArray[np.float64]
    velocity_w: NDArray[np.float64]
    quaternion: NDArray[np.float64]
    accel_bias: NDArray[np.float64]
    gyro_bias: NDArray[np.float64]

    @classmethod
    def from_vector(cls, time: float, x: NDArray[np.float64]) -> NominalState:
        return cls(float(time), x[0:3].copy(), x[3:6].copy(), x[6:10].copy(), x[10:13].copy(),
                   x[13:16].copy())

    def vector(self) -> NDArray[np.float64]:
        return np.concatenate([self.position_w, self.velocity_w, self.quaternion, self.accel_bias,
                               self.gyro_bias])

    @property
    def rotation(self) -> Rotation:
        """``C_b^w`` (body to runway frame)."""
        return Rotation.from_quat(self.quaternion)

    @property
    def C_bw(self) -> NDArray[np.float64]:
        """``C_b^w`` as a matrix."""
        return quaternion_matrix(self.quaternion)


def _rotvec_quaternion(v: NDArray) -> NDArray[np.float64]:
    angle = math.sqrt(float(v @ v))
    if angle < 1e-8:
        return np.array([*(0.5 * v), 1.0 - angle * angle / 8.0])
    return np.array([*(math.sin(0.5 * angle) / angle * v), math.cos(0.5 * angle)])


def _quaternion_product(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """Hamilton product ``a ⊗ b``, scalar last (the rotation ``a`` after ``b``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def inject(x: NDArray[np.float64], dx: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x ⊞ δx``: the nominal vector(s) corrected by error state(s) (``C ← exp([δθ]x) C``)."""
    x = np.asarray(x, float)
    dx = np.asarray(dx, float)
    out = x.copy()
    if x.ndim == 1 and dx.ndim == 1:
        # one state (every filter update): the same operation without building Rotations
        out[0:6] += dx[0:6]
        out[10:] += dx[9:]
        q = _quaternion_product(_rotvec_quaternion(dx[6:9]), x[6:10])
        out[6:10] = q / math.sqrt(float(q @ q))
        return out
    out[..., 0:6] += dx[..., 0:6]
    out[..., 10:] += dx[..., 9:]
    q = (Rotation.from_rotvec(dx[..., 6:9]) * Rotation.from_quat(x[..., 6:10])).as_quat()
    out[..., 6:10] = q
    return out


def difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a ⊟ b``: the error state ``δx`` with ``a = b ⊞ δx`` (``δθ = log(C_a C_bᵀ)``)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    shape = np.broadcast_shapes(a.shape, b.shape)[:-1]
    out = np.empty((*shape, a.shape[-1] - 1))
    out[..., 0:6] = a[..., 0:6] - b[..., 0:6]
    out[..., 9:] = a[..., 10:] - b[..., 10:]
    dq = Rotation.from_quat(np.broadcast_to(a[..., 6:10], (*shape, 4)).reshape(-1, 4)) * \
        Rotation.from_quat(np.broadcast_to(b[..., 6:10], (*shape, 4)).reshape(-1, 4)).inv()
    out[..., 6:9] = dq.as_rotvec().reshape(*shape, 3)
    return out


def reset_jacobian(dtheta: ArrayLike, n: int = N_ERROR) -> NDArray[np.float64]:
    """``G = ∂δx⁺/∂δx`` of injecting ``δθ̂ = dtheta`` into the nominal state.

    With ``C⁺ = exp([δθ̂]x) C`` the new error is ``δθ⁺ = log(exp([δθ]x) exp(-[δθ̂]x)) ≈ δθ - δθ̂ +
    ½ [δθ̂]x δθ`` (BCH), so ``G = I + ½ [δθ̂]x`` on the attitude block (Solà 2017, §7.2 for the
    global error); the other blocks are additive and stay the identity.
    """
    G = np.eye(n)
    G[ATT, ATT] += 0.5 * skew(dtheta)
    return G


@dataclass(frozen=True)
class ImuNoise:
    """Noise densities of the error model, SI: ``gyro_arw`` rad/√s, ``accel_vrw`` m/s/√s, bias
    random-walk densities ``gyro_bias_rw`` rad/s/√s and ``accel_bias_rw`` m/s²/√s, and the initial
    bias σ (turn-on plus instability) ``gyro_bias_sigma`` rad/s, ``accel_bias_sigma`` m/s²."""

    gyro_arw: float
    accel_vrw: float
    gyro_bias_rw: float
    accel_bias_rw: float
    gyro_bias_sigma: float
    accel_bias_sigma: float

    def __post_init__(self) -> None:
        for name in ("gyro_arw", "accel_vrw", "gyro_bias_rw", "accel_bias_rw", "gyro_bias_sigma",
                     "accel_bias_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise FusionError(f"IMU noise {name} must be finite and >= 0, got {value}")

    @classmethod
    def from_grade(cls, grade: ImuGrade, noise_scale: float = 1.0,
                   bias_scale: float = 1.0) -> ImuNoise:
        """From an IMU error model (``fusion.imu_model``), white noise scaled by ``noise_scale`` and
        bias terms by ``bias_scale`` (the tuning knobs)."""
        factor = 2.0 if grade.bias_model == "gauss_markov" else 1.0
        rw = math.sqrt(factor / grade.bias_correlation_time)
        return cls(
            gyro_arw=grade.gyro_arw * noise_scale,
            accel_vrw=grade.accel_vrw * noise_scale,
            gyro_bias_rw=grade.gyro_bias_instability * rw * bias_scale,
            accel_bias_rw=grade.accel_bias_instability * rw * bias_scale,
            gyro_bias_sigma=math.hypot(grade.gyro_turn_on_bias, grade.gyro_bias_instability)
            * bias_scale,
            accel_bias_sigma=math.hypot(grade.accel_turn_on_bias, grade.accel_bias_instability)
            * bias_scale,
        )

    def psd(self) -> NDArray[np.float64]:
        """Diagonal of the continuous process noise density ``Q_c`` over the error state.

        The white noises enter through ``-C``; with isotropic densities ``C Q Cᵀ = Q``, so the
        density is diagonal in ``w`` whatever the attitude.
        """
        q = np.zeros(N_ERROR)
        q[VEL] = self.accel_vrw**2
        q[ATT] = self.gyro_arw**2
        q[BA] = self.accel_bias_rw**2
        q[BG] = self.gyro_bias_rw**2
        return q


def gravity_jacobian(earth: EarthModel, position_w: ArrayLike) -> NDArray[np.float64]:
    """``∂g/∂p`` (3x3, 1/s²) of :meth:`EarthModel.gravity` at ``position_w``.

    Flat gravity has only the free-air gradient ``∂g_z/∂z``; spherical gravity
    ``g = g0 R² u / r²`` (``u`` toward the centre, ``∂r_vec/∂p = -I``) gives
    ``-(g0 R²/r³) (I - 3 u uᵀ)`` (Groves eq. 14.48's ``2g/r`` vertical term included). Compiled
    (:func:`fusion._integrate.gravity_jacobian`), as the filter loop calls it.
    """
    p = np.asarray(position_w, float).reshape(3)
    return _integrate.gravity_jacobian(float(p[0]), float(p[1]), float(p[2]), earth.parameters())


def error_dynamics(quaternion: ArrayLike, specific_force_b: ArrayLike, earth: EarthModel,
                   position_w: ArrayLike) -> NDArray[np.float64]:
    """The continuous error-state matrix ``F`` (15x15) at one state (module docstring).

    The compiled propagation applies the same matrix block by block
    (``fusion._integrate._apply_F``); this dense form is the reference the tests check it with.
    """
    C = Rotation.from_quat(quaternion).as_matrix()
    f_w = C @ np.asarray(specific_force_b, float)
    w_ie = earth.omega_ie_w
    F = np.zeros((N_ERROR, N_ERROR))
    F[POS, VEL] = np.eye(3)
    F[VEL, POS] = gravity_jacobian(earth, position_w)
    F[VEL, VEL] = -2.0 * skew(w_ie)
    F[VEL, ATT] = -skew(f_w)
    F[VEL, BA] = -C
    F[ATT, ATT] = -skew(w_ie)
    F[ATT, BG] = -C
    return F
