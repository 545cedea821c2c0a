"""Run the filter (and the smoother) over a recording: the library API of tuning scripts.

:func:`run_filter` takes IMU samples, the per-frame runway lines with their stamps, the camera
rig, the runway and a :class:`fusion.config.FilterConfig`, and returns a
:class:`fusion.results.FilterResult`. It runs on the simulator's output directly
(``tools.sim``) and on what the log reader delivers; nothing in it depends on where the data
came from.

The loop: every measurement epoch (frame exposure ``stamp - latency``, attitude fix) is inserted
into the IMU grid by interpolation (:meth:`fusion.ins.ImuSamples.with_times`), the filter
propagates to it, asks the measurement for ``y, H, R`` and updates; a frame without a usable
measurement, or gated out, is logged with its reason and never stops the filter.
"""

from __future__ import annotations

import time as _time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusion.config import FilterConfig
from fusion.earth import EarthModel
from fusion.error_state import ATT, N_ERROR, N_NOMINAL, POS, VEL, ImuNoise
from fusion.errors import FusionError
from fusion.eskf import ErrorStateKalmanFilter
from fusion.initialisation import Initialisation, imu_fix, initialise_from_lines
from fusion.ins import ImuSamples
from fusion.measurements import (
    AttitudeFixes,
    CameraRig,
    LinePosition,
    Measurement,
    MeasurementUnavailable,
    RunwayLineResiduals,
)
from fusion.results import FilterResult, StateHistory, UpdateLog
from fusion.smoother import NavigationSpace, rts_smooth
from vision.lines import RunwayLines
from vision.runway import Runway


@dataclass(frozen=True)
class AttitudeSeries:
    """External attitude ``C_b^w`` quaternions (n, 4) with world-frame error covariances
    (n, 3, 3) at ``times`` (IMU clock)."""

    times: NDArray[np.float64]
    quaternions: NDArray[np.float64]
    covariances: NDArray[np.float64]


def build_measurements(config: FilterConfig, times: NDArray, lines: Sequence[RunwayLines | None],
                       rig: CameraRig, runway: Runway, attitude: AttitudeSeries | None
                       ) -> list[Measurement]:
    """The measurement models of ``config.mode`` over the frames (and attitude fixes)."""
    if config.mode == "lines":
        return [RunwayLineResiduals(times, lines, rig, runway, config.line_noise_scale)]
    models: list[Measurement] = [LinePosition(times, lines, rig, runway,
                                              linearize=config.linearization,
                                              noise_scale=config.line_noise_scale,
                                              solve=config.position_solve)]
    if config.mode == "ins-attitude":
        if attitude is None:
            raise FusionError("mode 'ins-attitude' needs an external attitude series (none given)")
        models.append(AttitudeFixes(attitude.times, attitude.quaternions, attitude.covariances))
    return models


def run_filter(imu: ImuSamples, frame_stamps: ArrayLike, lines: Sequence[RunwayLines | None],
               rig: CameraRig, runway: Runway, earth: EarthModel | None = None,
               config: FilterConfig | None = None, attitude: AttitudeSeries | None = None,
               initial: Initialisation | None = None) -> FilterResult:
    """Filter (and smooth) one approach.

    ``frame_stamps`` are the frames' stamps on the IMU clock (the exposure is
    ``config.latency_s`` earlier); ``lines[k]`` are frame ``k``'s runway lines in undistorted
    pixels with covariances, or None where nothing was detected. ``initial`` defaults to the
    vision initialisation over the first frames. Poses follow ``docs/conventions.md``: the IMU's
    position and velocity in ``w``, its attitude ``C_b^w``.
    """
    config = config if config is not None else FilterConfig()
    earth = earth if earth is not None else EarthModel()
    stamps = np.asarray(frame_stamps, float).reshape(-1)
    if len(stamps) != len(lines):
        raise FusionError(f"{len(stamps)} frame stamps for {len(lines)} line observations")
    exposure = stamps - config.latency_s
    noise = config.noise()
    started = _time.perf_counter()
    if initial is None:
        initial = initialise_from_lines(exposure, lines, imu, rig, runway, earth, noise,
                                        config.init_window_s, config.init_covariance_scale)
    keep = np.arange(len(lines)) >= initial.first_frame
    measurements = build_measurements(config, exposure, lines, rig, runway, attitude)
    timings = {"initialisation_s": _time.perf_counter() - started}
    started = _time.perf_counter()
    result = _FilterLoop(imu, measurements, earth, config, noise, initial, keep).run()
    timings["filter_s"] = _time.perf_counter() - started
    smoothed = None
    if config.smooth and len(result.epoch_x) > 1:
        started = _time.perf_counter()
        x_s, P_s = rts_smooth(result.epoch_x, result.epoch_P, result.pred_x, result.pred_P,
                              result.Phi, NavigationSpace())
        smoothed = StateHistory.from_vectors(result.epoch_t, x_s, P_s)
        timings["smoother_s"] = _time.perf_counter() - started
    return FilterResult(result.filtered(), StateHistory.from_vectors(
        result.epoch_t, result.epoch_x, result.epoch_P), smoothed, result.log(),
        result.repairs, timings)


class _FilterLoop:
    """One pass of the filter over the merged IMU grid; collects what the result needs."""

    def __init__(self, imu: ImuSamples, measurements: list[Measurement], earth: EarthModel,
                 config: FilterConfig, noise: ImuNoise, initial: Initialisation,
                 frame_mask: NDArray) -> None:
        self.config = config
        self.measurements = measurements
        self.filter = ErrorStateKalmanFilter(initial.state, initial.covariance, noise, earth)
        t0 = initial.state.time
        if not (imu.t[0] <= t0 < imu.t[-1]):
            raise FusionError(f"the initial state at t = {t0:.6f} s is outside the IMU data "
                              f"({imu.t[0]:.6f}..{imu.t[-1]:.6f} s)")
        epochs = []
        for source, m in enumerate(measurements):
            use = (m.times > t0) & (m.times <= imu.t[-1])
            if m.kind != "attitude":
                use &= frame_mask
            epochs += [(float(m.times[i]), source, int(i)) for i in np.flatnonzero(use)]
        epochs.sort()
        self.epochs = epochs
        t, gyro, accel, index = imu.with_times([t0] + [e[0] for e in epochs] + [imu.t[-1]])
        start = index[0]
        self.t, self.gyro, self.accel = t[start:], gyro[start:], accel[start:]
        self.index = index - start
        n = len(self.t)
        self.pos, self.vel = np.empty((n, 3)), np.empty((n, 3))
        self.quat, self.p_diag = np.empty((n, 4)), np.empty((n, N_ERROR))
        self.b_a, self.b_g = np.empty((n, 3)), np.empty((n, 3))
        m = len(epochs) + 1
        self.epoch_t = np.empty(m)
        self.epoch_x, self.pred_x = np.empty((m, N_NOMINAL)), np.empty((m, N_NOMINAL))
        self.epoch_P, self.pred_P = np.empty((m, N_ERROR, N_ERROR)), np.empty((m, N_ERROR, N_ERROR))
        self.Phi = np.empty((m, N_ERROR, N_ERROR))
        self.kind, self.status, self.reason, self.innovation = [], [], [], []
        self.nis, self.dof = np.full(len(epochs), np.nan), np.zeros(len(epochs), np.int64)
        self.log_det_S = np.full(len(epochs), np.nan)
        self.correction = np.zeros((len(epochs), N_ERROR))
        self.repairs = 0
        self.gaps = 0

    def _propagate(self, i0: int, i1: int) -> NDArray:
        """From grid index ``i0`` to ``i1`` (inclusive); returns Φ."""
        f = self.filter
        if i1 == i0:
            return np.eye(N_ERROR)
        s = slice(i0, i1 + 1)
        Phi = f.propagate(self.t[s], self.gyro[s], self.accel[s], self.pos[s], self.vel[s],
                          self.quat[s], self.p_diag[s])
        gaps = np.diff(self.t[s])
        gaps = gaps[gaps > self.config.gap_s]
        if len(gaps):
            # unmeasured motion over each gap: rate and acceleration errors of the interpolation
            c = self.config
            f.P[ATT, ATT] += np.eye(3) * np.sum((c.gap_rate_sigma * gaps) ** 2)
            f.P[VEL, VEL] += np.eye(3) * np.sum((c.gap_accel_sigma * gaps) ** 2)
            f.P[POS, POS] += np.eye(3) * np.sum((c.gap_accel_sigma * gaps**2 / 2.0) ** 2)
            self.gaps += len(gaps)
        self.b_a[s], self.b_g[s] = f.x[10:13], f.x[13:16]
        return Phi

    def _store_epoch(self, k: int) -> None:
        f = self.filter
        self.epoch_t[k], self.epoch_x[k], self.epoch_P[k] = f.time, f.x, f.P

    def run(self) -> _FilterLoop:
        f = self.filter
        cursor = int(self.index[0])
        self._store_epoch(0)
        self.pos[0], self.vel[0], self.quat[0] = f.x[0:3], f.x[3:6], f.x[6:10]
        self.b_a[0], self.b_g[0], self.p_diag[0] = f.x[10:13], f.x[13:16], np.diag(f.P)
        gate = self.config.gate_probability
        for k, (_, source, i) in enumerate(self.epochs):
            target = int(self.index[k + 1])
            self.Phi[k + 1] = self._propagate(cursor, target)
            cursor = target
            self.pred_x[k + 1], self.pred_P[k + 1] = f.x, f.P
            m = self.measurements[source]
            self.kind.append(m.kind)
            try:
                matrices = m.compute_matrices(i, f.state)
            except MeasurementUnavailable as exc:
                self.status.append("unavailable")
                self.reason.append(exc.reason)
                self.innovation.append(np.zeros(0))
                self._store_epoch(k + 1)
                continue
            outcome = f.update(matrices, gate)
            self.nis[k], self.dof[k] = outcome.nis, outcome.dof
            self.log_det_S[k] = outcome.log_det_S
            self.status.append("accepted" if outcome.accepted else "gated")
            self.reason.append("")
            self.innovation.append(matrices.innovation)
            self.correction[k] = outcome.correction
            self.repairs += outcome.repaired
            self._store_epoch(k + 1)
            self.pos[cursor], self.vel[cursor], self.quat[cursor] = f.x[0:3], f.x[3:6], f.x[6:10]
            self.b_a[cursor], self.b_g[cursor], self.p_diag[cursor] = (f.x[10:13], f.x[13:16],
                                                                        np.diag(f.P))
        self._propagate(cursor, len(self.t) - 1)
        return self

    def filtered(self) -> StateHistory:
        return StateHistory(self.t, self.pos, self.vel, self.quat, self.b_a, self.b_g,
                            np.sqrt(np.maximum(self.p_diag, 0.0)))

    def log(self) -> UpdateLog:
        return UpdateLog(np.array([e[0] for e in self.epochs]), self.kind, self.status, self.nis,
                         self.dof, self.reason, self.innovation, self.correction, self.log_det_S)


@dataclass(frozen=True)
class VisionFixes:
    """Vision-only IMU poses of the frames the paper's full solve accepted: ``times`` (m,),
    ``position_w`` (m, 3), ``quaternion`` (m, 4) ``C_b^w``, and the 6x6 covariances [δθ, δp]."""

    times: NDArray[np.float64]
    position_w: NDArray[np.float64]
    quaternion: NDArray[np.float64]
    covariance: NDArray[np.float64]


def vision_fixes(frame_times: ArrayLike, lines: Sequence[RunwayLines | None], rig: CameraRig,
                 runway: Runway) -> VisionFixes:
    """Every frame solved on its own (the paper's P3P solution, ``estimate_pose``), moved to the
    IMU through the mounting: the vision-only baseline the filter is compared with."""
    rows = []
    for t, obs in zip(np.asarray(frame_times, float), lines, strict=True):
        fix = None if obs is None else imu_fix(obs, rig, runway)
        if fix is not None:
            rows.append((t, *fix))
    if not rows:
        return VisionFixes(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 6, 6)))
    return VisionFixes(np.array([r[0] for r in rows]), np.array([r[2] for r in rows]),
                       Rotation.from_matrix(np.array([r[1] for r in rows])).as_quat(),
                       np.array([r[3] for r in rows]))
