"""Error-state Kalman filter on the strapdown INS (Solà 2017 §7; Groves 2013 §14.2-14.3).

The nominal state (:class:`fusion.error_state.NominalState`) is propagated by the INS
mechanization of :mod:`fusion.ins` (one compiled step, :mod:`fusion._integrate`); the 15-state
error covariance rides along on ``Φ = I + F dt`` per IMU sample. An update takes the matrices of a
:class:`fusion.measurements.Measurement`, gates the innovation on its NIS against a χ² quantile,
applies the Joseph form, injects the error into the nominal state and resets it
(``P ← G P Gᵀ``, :func:`fusion.error_state.reset_jacobian`). The code follows the textbook names:
``x, P, F, Q, H, R, y, S, K``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from fusion import _integrate
from fusion.earth import EarthModel
from fusion.error_state import ATT, N_ERROR, ImuNoise, NominalState, gravity_jacobian, inject, reset_jacobian
from fusion.errors import FusionError
from fusion.measurements import MeasurementMatrices


@lru_cache(maxsize=64)
def gate_threshold(probability: float, dof: int) -> float:
    """NIS above which an innovation of ``dof`` components is rejected (χ² quantile)."""
    return math.inf if probability >= 1.0 else float(chi2.ppf(probability, dof))


@dataclass(frozen=True)
class UpdateOutcome:
    """What one update did: NIS and its degrees of freedom, whether it passed the gate, the
    applied correction ``δx`` (zero when rejected), whether ``P`` needed repair, and
    ``log det S`` of the innovation covariance (for the innovation likelihood of tuning)."""

    nis: float
    dof: int
    accepted: bool
    correction: NDArray[np.float64]
    repaired: bool
    log_det_S: float = math.nan


def symmetric_positive_definite(P: NDArray[np.float64], floor: float = 1e-18
                                ) -> tuple[NDArray[np.float64], bool]:
    """``P`` symmetrised; if not positive definite, eigenvalues clipped to ``floor`` (repaired)."""
    P = 0.5 * (P + P.T)
    try:
        np.linalg.cholesky(P)
        return P, False
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(P)
        return (V * np.maximum(w, floor)) @ V.T, True


class ErrorStateKalmanFilter:
    """The filter's state: nominal vector ``x`` (:data:`fusion.error_state.N_NOMINAL`), error
    covariance ``P`` (15x15) at ``time``."""

    def __init__(self, state: NominalState, covariance: NDArray[np.float64], noise: ImuNoise,
                 earth: EarthModel) -> None:
        P = np.array(covariance, float)
        if P.shape != (N_ERROR, N_ERROR) or not np.all(np.isfinite(P)):
            raise FusionError(f"the initial covariance must be a finite {N_ERROR}x{N_ERROR} matrix")
        P, repaired = symmetric_positive_definite(P)
        if repaired:
            raise FusionError("the initial covariance is not positive definite")
        self.x = state.vector()
        self.P = P
        self.time = state.time
        self.noise = noise
        self.earth = earth
        self._q_psd = noise.psd()
        self._earth_params = earth.parameters()
        self._omega_ie = earth.omega_ie_w

    @property
    def state(self) -> NominalState:
        return NominalState.from_vector(self.time, self.x)

    def propagate(self, t: NDArray, gyro: NDArray, accel: NDArray, pos: NDArray, vel: NDArray,
                  quat: NDArray, p_diag: NDArray) -> NDArray[np.float64]:
        """Propagate over raw IMU samples ``t[0] = self.time .. t[-1]`` (interpolated at the ends
        as needed); fills the per-sample outputs and returns the transition matrix ``Φ``."""
        if t[0] != self.time:
            raise FusionError(f"propagation starts at t = {t[0]!r}, the filter is at {self.time!r}")
        b_a, b_g = self.x[10:13], self.x[13:16]
        Phi = np.eye(N_ERROR)
        _integrate.propagate(t, gyro - b_g, accel - b_a, self.x[0:3], self.x[3:6], self.x[6:10],
                             self._earth_params, self._omega_ie,
                             gravity_jacobian(self.earth, self.x[0:3]), self._q_psd, self.P, Phi,
                             pos, vel, quat, p_diag)
        self.x[0:3], self.x[3:6], self.x[6:10] = pos[-1], vel[-1], quat[-1]
        self.time = float(t[-1])
        return Phi

    def update(self, m: MeasurementMatrices, gate_probability: float = 1.0) -> UpdateOutcome:
        """Gate on the NIS, then the Joseph-form update, injection and reset."""
        y, H, R = m.innovation, m.H, m.R
        P = self.P
        HP = H @ P
        S = HP @ H.T + R
        try:
            # one solve for both S⁻¹ y and S⁻¹ H P
            solved = np.linalg.solve(S, np.column_stack([y, HP]))
        except np.linalg.LinAlgError:
            return UpdateOutcome(math.inf, len(y), False, np.zeros(N_ERROR), False)
        nis = float(y @ solved[:, 0])
        sign, log_det = np.linalg.slogdet(S)
        log_det = float(log_det) if sign > 0 else math.inf
        if not (math.isfinite(nis) and nis <= gate_threshold(gate_probability, len(y))):
            return UpdateOutcome(nis, len(y), False, np.zeros(N_ERROR), False, log_det)
        K = solved[:, 1:].T  # P Hᵀ S⁻¹ (S symmetric)
        dx = K @ y
        I_KH = np.eye(N_ERROR) - K @ H
        P = I_KH @ P @ I_KH.T + K @ R @ K.T
        self.x = inject(self.x, dx)
        G = reset_jacobian(dx[ATT])
        self.P, repaired = symmetric_positive_definite(G @ P @ G.T)
        return UpdateOutcome(nis, len(y), True, dx, repaired, log_det)
