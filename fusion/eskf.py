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

from fusion import _filter_loop, _update
from fusion.earth import EarthModel
from fusion.error_state import N_ERROR, TIME_OFFSET, ImuNoise, NominalState
from fusion.errors import FusionError
from fusion.line_bias import N_LINE_BIAS, CorrelatedLineErrors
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


@dataclass(frozen=True)
class ImuGrid:
    """IMU samples ``t, gyro, accel`` on the filter's grid (measurement epochs inserted) and the
    per-sample outputs that propagation fills: nominal position, velocity, quaternion, biases and
    the covariance diagonal.

    An interval of the *recorded* samples longer than ``gap_s`` is an IMU gap; ``gap_from[k],
    gap_to[k]`` say how far into its gap grid step ``k`` (from sample ``k - 1`` to ``k``) starts
    and ends (zero outside gaps), and ``gap`` = (rate σ rad/s, acceleration σ m/s²) of the
    motion that the gap left unmeasured (:func:`fusion._filter_loop.propagate_span`).
    """

    t: NDArray[np.float64]
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]
    gap_from: NDArray[np.float64]
    gap_to: NDArray[np.float64]
    gap: NDArray[np.float64]
    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    quat: NDArray[np.float64]
    p_diag: NDArray[np.float64]
    b_a: NDArray[np.float64]
    b_g: NDArray[np.float64]

    @classmethod
    def on(cls, recorded: NDArray, t: NDArray, gyro: NDArray, accel: NDArray, gap_s: float,
           rate_sigma: float, accel_sigma: float, n_error: int = N_ERROR) -> ImuGrid:
        """The grid ``t`` (with its rate and specific force) of the ``recorded`` sample times,
        outputs not yet filled (``n_error`` components of the covariance diagonal)."""
        t = np.ascontiguousarray(t, float)
        n = len(t)
        # the recorded interval each grid step lies in: [recorded[j - 1], recorded[j]]
        j = np.clip(np.searchsorted(recorded, t, side="left"), 1, len(recorded) - 1)
        start = recorded[j - 1]
        in_gap = np.zeros(n, bool)
        in_gap[1:] = (recorded[j] - start)[1:] > gap_s
        gap_to = np.where(in_gap, t - start, 0.0)
        gap_from = np.zeros(n)
        gap_from[1:] = np.where(in_gap[1:], t[:-1] - start[1:], 0.0)
        return cls(t, np.ascontiguousarray(gyro, float), np.ascontiguousarray(accel, float),
                   gap_from, gap_to, np.array([rate_sigma, accel_sigma], float),
                   np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4)), np.empty((n, n_error)),
                   np.empty((n, 3)), np.empty((n, 3)))


class ErrorStateKalmanFilter:
    """The filter's state: nominal vector ``x`` (:data:`fusion.error_state.N_NOMINAL`), error
    covariance ``P`` (15x15, and the optional trailing states: time offset, line errors) at
    ``time``."""

    def __init__(self, state: NominalState, covariance: NDArray[np.float64], noise: ImuNoise,
                 earth: EarthModel, time_offset: tuple[float, float] | None = None,
                 line_bias: tuple[float, float] | None = None) -> None:
        """``time_offset = (t_d, σ)`` adds the camera-IMU time offset to the state
        (:mod:`fusion.time_offset`), uncorrelated with the rest at the start; ``line_bias =
        (σ, τ)`` the lines' correlated errors after it (:mod:`fusion.line_bias`, in
        :attr:`line_errors`)."""
        P = np.array(covariance, float)
        if P.shape != (N_ERROR, N_ERROR) or not np.all(np.isfinite(P)):
            raise FusionError(f"the initial covariance must be a finite {N_ERROR}x{N_ERROR} matrix")
        self.x = state.vector()
        q_psd = noise.psd()
        if time_offset is not None:
            value, sigma = (float(v) for v in time_offset)
            if not (math.isfinite(value) and math.isfinite(sigma) and sigma > 0):
                raise FusionError(f"the time offset prior must be finite with σ > 0, got "
                                  f"{time_offset!r}")
            P = np.pad(P, ((0, 1), (0, 1)))
            P[TIME_OFFSET, TIME_OFFSET] = sigma**2
            self.x = np.append(self.x, value)
            q_psd = np.append(q_psd, 0.0)  # a constant
        self.line_errors: CorrelatedLineErrors | None = None
        if line_bias is not None:
            sigma, time_s = line_bias
            self.line_errors = CorrelatedLineErrors(sigma, float(time_s), start=len(P))
            b0, B0 = self.line_errors.prior()
            P = np.block([[P, np.zeros((len(P), N_LINE_BIAS))],
                          [np.zeros((N_LINE_BIAS, len(P))), B0]])
            self.x = np.append(self.x, b0)
            q_psd = np.append(q_psd, np.zeros(N_LINE_BIAS))  # driven in line_errors.propagate
        P = np.ascontiguousarray(P)
        if _update.symmetric_positive_definite(P, 1e-18):
            raise FusionError("the initial covariance is not positive definite")
        self.P = P
        self.time = state.time
        self.noise = noise
        self.earth = earth
        #: what the compiled propagation takes: packed gravity model, Earth rate in w, and the
        #: diagonal of the process noise density (time offset included)
        self.kernel_model = (earth.parameters(), earth.omega_ie_w, q_psd)

    @property
    def state(self) -> NominalState:
        return NominalState.from_vector(self.time, self.x)

    def propagate(self, grid: ImuGrid, i0: int, i1: int, with_phi: bool = True
                  ) -> tuple[NDArray[np.float64], int]:
        """Propagate from grid sample ``i0`` (the filter's time) to ``i1``; fills the grid's
        per-sample outputs and returns the transition matrix ``Φ`` and the number of IMU gaps begun
        (over which ``P`` grows by the unmeasured motion: :class:`ImuGrid`). Without ``with_phi``
        ``Φ`` is not accumulated (the identity is returned): only the smoother needs it."""
        if grid.t[i0] != self.time:
            raise FusionError(f"propagation starts at t = {grid.t[i0]!r}, the filter is at "
                              f"{self.time!r}")
        Phi = np.empty(self.P.shape)
        gaps = _filter_loop.propagate_span(
            grid.t, grid.gyro, grid.accel, grid.gap_from, grid.gap_to, i0, i1, self.x, self.P, Phi,
            with_phi, *self.kernel_model, grid.gap, grid.pos, grid.vel,
            grid.quat, grid.p_diag, grid.b_a, grid.b_g)
        if self.line_errors is not None:
            self.line_errors.propagate(self.x, self.P, Phi if with_phi else None,
                                       float(grid.t[i1] - grid.t[i0]))
        self.time = float(grid.t[i1])
        return Phi, gaps

    def update(self, m: MeasurementMatrices, gate_probability: float = 1.0) -> UpdateOutcome:
        """Gate on the NIS, then the Joseph-form update, injection and reset (compiled:
        :func:`fusion._update.update`).

        ``S = H P Hᵀ + R``; rejected when ``S`` is not positive definite or
        ``NIS = yᵀ S⁻¹ y`` exceeds the gate. Otherwise ``K = P Hᵀ S⁻¹``, ``δx = K y``,
        ``P ← (I - K H) P (I - K H)ᵀ + K R Kᵀ``, ``x ← x ⊞ δx`` and ``P ← G P Gᵀ`` with the reset
        Jacobian ``G`` (:func:`fusion.error_state.reset_jacobian`), kept symmetric positive
        definite (repairs counted).
        """
        y = np.ascontiguousarray(m.innovation, float)
        dx = np.empty(len(self.P))
        nis, log_det, accepted, repaired = _update.update(
            self.x, self.P, y, np.ascontiguousarray(m.H, float), np.ascontiguousarray(m.R, float),
            gate_threshold(gate_probability, len(y)), dx)
        return UpdateOutcome(nis, len(y), accepted, dx, repaired, log_det)
