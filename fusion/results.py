"""What a filter run returns: states and covariances as arrays, every update with its NIS."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class StateHistory:
    """Nominal states at times ``t`` (n,): IMU position/velocity in ``w``, ``quaternion`` ``C_b^w``
    (scalar last), biases (body frame), and the error covariance: ``std`` (n, 15) always, the full
    ``covariance`` (n, 15, 15) where it was kept. With the camera-IMU time offset estimated
    (:mod:`fusion.time_offset`), ``time_offset`` (n,) s where the nominal vectors carried it, and
    ``std`` and ``covariance`` have its 16th component."""

    t: NDArray[np.float64]
    position_w: NDArray[np.float64]
    velocity_w: NDArray[np.float64]
    quaternion: NDArray[np.float64]
    accel_bias: NDArray[np.float64]
    gyro_bias: NDArray[np.float64]
    std: NDArray[np.float64]
    covariance: NDArray[np.float64] | None = None
    time_offset: NDArray[np.float64] | None = None

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_quat(self.quaternion)

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def from_vectors(cls, t: NDArray, x: NDArray, covariance: NDArray) -> StateHistory:
        """From nominal vectors (n, 16) (:data:`fusion.error_state.N_NOMINAL` layout; (n, 17)
        with the time offset)."""
        std = np.sqrt(np.maximum(np.diagonal(covariance, axis1=1, axis2=2), 0.0))
        return cls(t, x[:, 0:3], x[:, 3:6], x[:, 6:10], x[:, 10:13], x[:, 13:16], std, covariance,
                   x[:, 16].copy() if x.shape[1] > 16 else None)


@dataclass(frozen=True)
class UpdateLog:
    """One row per measurement epoch: ``time``, ``kind`` (measurement type), ``status``
    ("accepted", "gated" or "unavailable"), ``nis`` and ``dof`` (NaN/0 when unavailable),
    ``reason`` (why unavailable), the ``innovation`` vectors, the applied corrections and
    ``log det S`` of each innovation covariance."""

    time: NDArray[np.float64]
    kind: list[str]
    status: list[str]
    nis: NDArray[np.float64]
    dof: NDArray[np.int64]
    reason: list[str]
    innovation: list[NDArray[np.float64]]
    correction: NDArray[np.float64]
    log_det_S: NDArray[np.float64] | None = None

    def negative_log_likelihood(self, nis_cap: float = 100.0) -> float:
        """Mean over the updates (accepted and gated) of the Gaussian innovation negative
        log-likelihood ``½ (yᵀS⁻¹y + log det 2πS)``, each NIS capped at ``nis_cap`` so that a few
        outliers the gate would reject do not decide a tuning. Needs no ground truth."""
        if self.log_det_S is None:
            raise ValueError("this update log has no log det S")
        used = np.isfinite(self.nis) & np.isfinite(self.log_det_S) & (self.dof > 0)
        if not used.any():
            return math.inf
        nis = np.minimum(self.nis[used], nis_cap)
        return float(np.mean(0.5 * (nis + self.log_det_S[used]
                                    + self.dof[used] * math.log(2 * math.pi))))

    @property
    def accepted(self) -> NDArray[np.bool_]:
        return np.array([s == "accepted" for s in self.status], bool)

    def counts(self) -> dict[str, dict[str, int]]:
        """Per measurement kind: how many epochs were accepted, gated, unavailable."""
        out: dict[str, dict[str, int]] = {}
        for kind, status in zip(self.kind, self.status, strict=True):
            out.setdefault(kind, Counter())[status] += 1
        return {k: dict(v) for k, v in out.items()}

    def reasons(self) -> dict[str, int]:
        return dict(Counter(r for r in self.reason if r))


@dataclass(frozen=True)
class FilterResult:
    """A filter run: the filter's states at every IMU sample (and measurement instant), the states
    after each epoch with full covariance, the smoothed states at the epochs (if asked), the
    update log, and counters. ``restarts``: the exposure times of the frames the filter
    restarted from, each after its state and the frames had disagreed for
    ``FilterConfig.restart_after_s`` (the run before a restart is not in the result)."""

    filtered: StateHistory
    epochs: StateHistory
    smoothed: StateHistory | None
    updates: UpdateLog
    covariance_repairs: int
    timings: dict[str, float] = field(default_factory=dict)
    restarts: list[float] = field(default_factory=list)
