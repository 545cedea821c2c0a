"""Accuracy and consistency of a filter run against ground truth.

Errors follow ``docs/conventions.md``: position and velocity ``true - estimate`` in ``w``, attitude
``δθ = log(C_true Cᵀ)`` (world frame). In the runway frame the axes are already the approach's:
``x`` cross-track (right), ``y`` along-track (back toward the approach), ``z`` down, so height error
is ``-e_z``. NEES uses the blocks of the estimate's own covariance; its expectation is the block's
dimension (3) for a consistent filter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from fusion.error_state import ATT, POS, VEL
from fusion.ins import Trajectory
from fusion.results import StateHistory, UpdateLog


@dataclass(frozen=True)
class Errors:
    """Errors of a :class:`StateHistory` at its own times (n, 3 each), and NEES (n,) per block
    where full covariances exist (NaN otherwise)."""

    t: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    attitude: NDArray[np.float64]
    nees_position: NDArray[np.float64]
    nees_velocity: NDArray[np.float64]
    nees_attitude: NDArray[np.float64]


@dataclass(frozen=True)
class Metrics:
    """Summary over a time window: RMSE per axis (x cross-track, y along-track, z down), mean NEES
    per block, mean NIS over accepted updates and its mean dof."""

    window: tuple[float, float]
    rmse_position: NDArray[np.float64]
    rmse_velocity: NDArray[np.float64]
    rmse_attitude: NDArray[np.float64]
    nees_position: float
    nees_velocity: float
    nees_attitude: float
    nis: float
    nis_dof: float

    def as_dict(self) -> dict[str, float | list[float]]:
        return {
            "window_s": list(self.window),
            "rmse_cross_track_m": float(self.rmse_position[0]),
            "rmse_along_track_m": float(self.rmse_position[1]),
            "rmse_height_m": float(self.rmse_position[2]),
            "rmse_velocity_mps": self.rmse_velocity.tolist(),
            "rmse_attitude_deg": np.degrees(self.rmse_attitude).tolist(),
            "nees_position": self.nees_position, "nees_velocity": self.nees_velocity,
            "nees_attitude": self.nees_attitude, "nis": self.nis, "nis_dof": self.nis_dof,
        }


def truth_at(truth: Trajectory, t: NDArray) -> tuple[NDArray, NDArray, Rotation]:
    """Truth position, velocity and ``C_b^w`` at times ``t`` (linear / slerp between samples)."""
    pos = np.column_stack([np.interp(t, truth.t, truth.position_w[:, i]) for i in range(3)])
    vel = np.column_stack([np.interp(t, truth.t, truth.velocity_w[:, i]) for i in range(3)])
    rot = Slerp(truth.t, truth.rotation)(np.clip(t, truth.t[0], truth.t[-1]))
    return pos, vel, rot


def nees(e: NDArray, cov: NDArray | None, block: slice) -> NDArray:
    """Per row, the normalized squared error ``e_n^T P_n^-1 e_n`` of errors ``e`` (n, k) with
    ``P_n`` the ``block`` of covariances ``cov`` (n, m, m); NaN where there is no covariance."""
    if cov is None:
        return np.full(len(e), np.nan)
    P = cov[:, block, block]
    return np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])


def errors(history: StateHistory, truth: Trajectory) -> Errors:
    """Errors of ``history`` against ``truth`` (the IMU's true states)."""
    pos, vel, rot = truth_at(truth, history.t)
    e_p = pos - history.position_w
    e_v = vel - history.velocity_w
    e_a = (rot * history.rotation.inv()).as_rotvec()
    cov = history.covariance
    return Errors(history.t, e_p, e_v, e_a, nees(e_p, cov, POS), nees(e_v, cov, VEL),
                  nees(e_a, cov, ATT))


def summarize(history: StateHistory, truth: Trajectory, updates: UpdateLog | None = None,
              window: tuple[float, float] | None = None) -> Metrics:
    """RMSE and mean NEES of ``history`` over ``window`` (default: all), NIS from ``updates``."""
    err = errors(history, truth)
    lo, hi = window if window is not None else (history.t[0], history.t[-1])
    sel = (err.t >= lo) & (err.t <= hi)

    def rms(a: NDArray) -> NDArray:
        return np.sqrt(np.mean(a[sel] ** 2, axis=0))

    nis, dof = np.nan, np.nan
    if updates is not None:
        used = updates.accepted & (updates.time >= lo) & (updates.time <= hi)
        if used.any():
            nis, dof = float(np.mean(updates.nis[used])), float(np.mean(updates.dof[used]))
    return Metrics((float(lo), float(hi)), rms(err.position), rms(err.velocity),
                   rms(err.attitude), float(np.mean(err.nees_position[sel])),
                   float(np.mean(err.nees_velocity[sel])), float(np.mean(err.nees_attitude[sel])),
                   nis, dof)
