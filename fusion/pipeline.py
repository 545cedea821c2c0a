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
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusion import _filter_loop
from fusion.config import FilterConfig
from fusion.earth import EarthModel
from fusion.error_state import NOMINAL_TIME_OFFSET, ImuNoise, NominalState
from fusion.errors import FusionError
from fusion.eskf import ErrorStateKalmanFilter, ImuGrid, gate_threshold
from fusion.initialisation import (
    Initialisation,
    imu_fix,
    initialise_from_lines,
    with_external_attitude,
)
from fusion.ins import ImuSamples
from fusion.measurements import (
    AttitudeFixes,
    CameraRig,
    LinePosition,
    Measurement,
    MeasurementMatrices,
    MeasurementUnavailable,
    RunwayLineResiduals,
)
from fusion.results import FilterResult, StateHistory, UpdateLog
from fusion.smoother import NavigationSpace, rts_smooth
from fusion.time_offset import correlate_initial_state, extrapolate, with_offset_column
from vision.lines import RunwayLines
from vision.pose import MESSAGES, Status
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
    pixels with covariances, or None where nothing was detected; where a line carries the
    covariance a filter is to use (``filter_cov``: it covers the error the frames around it
    repeat), the filter uses that one. ``initial`` defaults to the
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
    # frames are taken as independent here: each line with the covariance that covers the
    # error it shares with its neighbours (vision.lines.ImageLine.for_filter)
    lines = [None if obs is None else obs.for_filter() for obs in lines]
    measurements = build_measurements(config, exposure, lines, rig, runway, attitude)
    timings = {"initialisation_s": 0.0, "filter_s": 0.0}
    restarts: list[float] = []
    runs: list[tuple[int, list[float], _FilterLoop]] = []
    since = 0  # the first frame the start may be solved from
    while True:
        started = _time.perf_counter()
        if initial is None or restarts:
            try:
                initial = _vision_start(config, exposure, lines, since, imu, rig, runway, earth,
                                        noise, attitude)
            except FusionError:
                if not runs:
                    raise
                break  # no start after the disagreement: the runs so far stand
        timings["initialisation_s"] += _time.perf_counter() - started
        started = _time.perf_counter()
        keep = np.arange(len(lines)) >= initial.first_frame
        loop = _FilterLoop(imu, measurements, earth, config, noise, initial, keep).run()
        timings["filter_s"] += _time.perf_counter() - started
        runs.append((loop.status.count("accepted"), list(restarts), loop))
        restart = loop.disagreement(config.restart_after_s)
        if restart is None or len(restarts) >= config.max_restarts:
            break
        since = restart
        restarts.append(float(exposure[restart]))
    # the run the frames agree with most (the first of equals): a restart from false
    # detections is gated in its turn by the true ones
    _, restarts, result = max(runs, key=lambda r: r[0])
    smoothed = None
    if config.smooth and len(result.epoch_x) > 1:
        started = _time.perf_counter()
        x_s, P_s = rts_smooth(result.epoch_x, result.epoch_P, result.pred_x, result.pred_P,
                              result.Phi, NavigationSpace())
        smoothed = result.history(x_s, P_s)
        timings["smoother_s"] = _time.perf_counter() - started
    return FilterResult(result.filtered(), result.history(result.epoch_x, result.epoch_P),
                        smoothed, result.log(), result.repairs, timings, restarts)


def _vision_start(config: FilterConfig, exposure: NDArray, lines: Sequence[RunwayLines | None],
                  since: int, imu: ImuSamples, rig: CameraRig, runway: Runway, earth: EarthModel,
                  noise: ImuNoise, attitude: AttitudeSeries | None) -> Initialisation:
    """The vision start from the frames from ``since`` on (fused with the external attitude in
    the ``ins-attitude`` mode where one covers it)."""
    usable = [obs if k >= since else None for k, obs in enumerate(lines)]
    initial = initialise_from_lines(exposure, usable, imu, rig, runway, earth, noise,
                                    config.init_window_s, config.init_covariance_scale,
                                    config.init_inflate_by_scatter)
    if config.mode == "ins-attitude" and config.init_with_attitude and attitude is not None:
        # where no external attitude covers the start, the vision start stands
        initial = with_external_attitude(initial, attitude.times, attitude.quaternions,
                                         attitude.covariances) or initial
    return initial


def start_on_grid(imu: ImuSamples, epoch_times: Sequence[float], earth: EarthModel,
                  config: FilterConfig, noise: ImuNoise, initial: Initialisation,
                  time_offset: bool = False
                  ) -> tuple[ErrorStateKalmanFilter, ImuGrid, NDArray[np.int64]]:
    """The filter at the start ``initial`` (with the camera-IMU time offset as a state if
    ``time_offset``, the lines' correlated errors as ``config`` has them, each correlated with
    the start where ``initial`` says how), and the IMU grid from the start through the
    ``epoch_times`` (after it, inside the IMU data, in order) to the IMU's last sample; with
    the grid index of the start (0), of each epoch and of the last sample."""
    filt = ErrorStateKalmanFilter(initial.state, initial.covariance, noise, earth,
                                  (0.0, config.time_offset_sigma_s) if time_offset else None,
                                  config.line_bias)
    t0 = initial.state.time
    if not (imu.t[0] <= t0 < imu.t[-1]):
        raise FusionError(f"the initial state at t = {t0:.6f} s is outside the IMU data "
                          f"({imu.t[0]:.6f}..{imu.t[-1]:.6f} s)")
    t, gyro, accel, index = imu.with_times([t0, *epoch_times, imu.t[-1]])
    start = index[0]
    if time_offset and initial.time_sensitivity is not None:
        filt.P = correlate_initial_state(filt.P, initial.time_sensitivity)
    if filt.line_errors is not None and initial.line_sensitivity is not None:
        filt.P = filt.line_errors.correlate_start(filt.P, initial.line_sensitivity)
    grid = ImuGrid.on(imu.t, t[start:], gyro[start:], accel[start:], config.gap_s,
                      config.gap_rate_sigma, config.gap_accel_sigma, len(filt.P))
    # a start within with_times' tolerance of an IMU sample is on that sample
    filt.time = float(grid.t[0])
    return filt, grid, (index - start).astype(np.int64)


class _FilterLoop:
    """One pass of the filter over the merged IMU grid; collects what the result needs.

    Every mode runs through the measurement interface (:meth:`_run_generic`); the paper's design
    alone (one :class:`LinePosition`) runs the same steps compiled (:meth:`_run_compiled`,
    :mod:`fusion._filter_loop`), unless ``compiled=False`` or the time offset is estimated.
    A start solved from the frames has errors correlated with the time offset
    (:func:`fusion.time_offset.correlate_initial_state`).
    """

    def __init__(self, imu: ImuSamples, measurements: list[Measurement], earth: EarthModel,
                 config: FilterConfig, noise: ImuNoise, initial: Initialisation,
                 frame_mask: NDArray, compiled: bool = True) -> None:
        self.config = config
        self.measurements = measurements
        self.offset = config.estimate_time_offset
        self.compiled = (compiled and not self.offset and len(measurements) == 1
                         and type(measurements[0]) is LinePosition)
        t0 = initial.state.time
        epochs = []
        for source, m in enumerate(measurements):
            use = (m.times > t0) & (m.times <= imu.t[-1])
            if m.kind != "attitude":
                use &= frame_mask
            epochs += [(float(m.times[i]), source, int(i)) for i in np.flatnonzero(use)]
        epochs.sort()
        self.epochs = epochs
        self.filter, self.grid, self.index = start_on_grid(
            imu, [e[0] for e in epochs], earth, config, noise, initial, self.offset)
        n_x, n_e = len(self.filter.x), len(self.filter.P)
        m = len(epochs) + 1
        self.epoch_t = np.array([t0] + [e[0] for e in epochs])
        self.epoch_x, self.pred_x = np.empty((m, n_x)), np.empty((m, n_x))
        self.epoch_P, self.pred_P = np.empty((m, n_e, n_e)), np.empty((m, n_e, n_e))
        self.Phi = np.empty((m, n_e, n_e))
        # epoch 0 is the start: its prediction is the initial state itself
        self.pred_x[0], self.pred_P[0], self.Phi[0] = self.filter.x, self.filter.P, np.eye(n_e)
        self.kind = [measurements[e[1]].kind for e in epochs]
        self.status, self.reason, self.innovation = [], [], []
        self.nis, self.dof = np.full(len(epochs), np.nan), np.zeros(len(epochs), np.int64)
        self.log_det_S = np.full(len(epochs), np.nan)
        self.correction = np.zeros((len(epochs), n_e))
        self.repairs = 0
        self.gaps = 0

    def run(self) -> _FilterLoop:
        if self.compiled:
            self._run_compiled()
        else:
            self._run_generic()
        return self

    def _mark(self, cursor: int) -> None:
        """The grid's outputs at ``cursor`` after an update."""
        f, g = self.filter, self.grid
        g.pos[cursor], g.vel[cursor], g.quat[cursor] = f.x[0:3], f.x[3:6], f.x[6:10]
        g.b_a[cursor], g.b_g[cursor], g.p_diag[cursor] = f.x[10:13], f.x[13:16], np.diag(f.P)

    def _store_epoch(self, k: int) -> None:
        self.epoch_x[k], self.epoch_P[k] = self.filter.x, self.filter.P

    def _propagate(self, i0: int, i1: int) -> NDArray:
        Phi, gaps = self.filter.propagate(self.grid, i0, i1, self.config.smooth)
        self.gaps += gaps
        return Phi

    def _run_generic(self) -> None:
        f = self.filter
        cursor = int(self.index[0])
        self._store_epoch(0)
        self._mark(cursor)
        gate = self.config.gate_probability
        for k, (_, source, i) in enumerate(self.epochs):
            target = int(self.index[k + 1])
            self.Phi[k + 1] = self._propagate(cursor, target)
            cursor = target
            self.pred_x[k + 1], self.pred_P[k + 1] = f.x, f.P
            try:
                matrices = self._matrices(self.measurements[source], i, cursor)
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
            self._mark(cursor)  # needed where the next span is empty (see _filter_loop.run)
        self._propagate(cursor, len(self.grid.t) - 1)

    def _matrices(self, m: Measurement, i: int, cursor: int) -> MeasurementMatrices:
        """``y, H, R`` of epoch ``i`` of ``m`` at the filter's state; a camera measurement with
        the time offset estimated is made at the state extrapolated by it
        (:mod:`fusion.time_offset`), and the lines' correlated errors, where they are states,
        enter the lines' rows (:mod:`fusion.line_bias`)."""
        f = self.filter
        if not self.offset:
            matrices = m.compute_matrices(i, f.state)
        elif m.kind == "attitude":  # on the IMU's own clock: no offset
            matrices = m.compute_matrices(i, f.state)
            matrices = replace(matrices, H=np.pad(matrices.H, ((0, 0), (0, 1))))
        else:
            tau = float(f.x[NOMINAL_TIME_OFFSET])
            x, omega_w = extrapolate(f.x, self.grid.t, self.grid.gyro, f.time, tau)
            matrices = m.compute_matrices(i, NominalState.from_vector(f.time + tau, x))
            matrices = with_offset_column(matrices, f.x[3:6], omega_w, tau)
        errors = f.line_errors
        # the other kinds (attitude) do not see the lines' errors: zero columns
        return matrices if errors is None else errors.with_columns(matrices, f.x)

    def _run_compiled(self) -> None:
        f, g, m = self.filter, self.grid, self.measurements[0]
        frames = m.unpacked
        n = len(self.epochs)
        status = np.zeros(n, np.int64)
        innovation = np.zeros((n, 3))
        gates = np.array([gate_threshold(self.config.gate_probability, d) if d else 0.0
                          for d in range(4)])
        available = np.array([not r for r in frames.reason], np.bool_)
        self.repairs, self.gaps = _filter_loop.run(
            g.t, g.gyro, g.accel, g.gap_from, g.gap_to, self.index,
            np.array([e[2] for e in self.epochs], np.int64),
            f.x, f.P, self.config.smooth, *f.kernel_model, g.gap,
            *m.geometry, frames.coeffs, frames.cov, frames.reference, frames.sigmas, frames.seen, available,
            m.linearize == "measured", m.solve == "closed-form", m.noise_scale**2, gates,
            *self._line_error_model(), g.pos, g.vel, g.quat, g.p_diag, g.b_a, g.b_g,
            self.epoch_x, self.epoch_P, self.pred_x, self.pred_P, self.Phi, status, self.nis,
            self.dof, self.log_det_S, innovation, self.correction)
        f.time = float(g.t[-1])
        for k, code in enumerate(status):
            if code in (_filter_loop.ACCEPTED, _filter_loop.GATED):
                self.status.append("accepted" if code == _filter_loop.ACCEPTED else "gated")
                self.reason.append("")
                self.innovation.append(innovation[k, :self.dof[k]].copy())
                continue
            self.status.append("unavailable")
            frame = self.epochs[k][2]
            self.reason.append(frames.reason[frame] if code == _filter_loop.UNAVAILABLE
                               else MESSAGES[Status(int(code) - _filter_loop.UNSOLVABLE)])
            self.innovation.append(np.zeros(0))
            self.nis[k] = np.nan

    def _line_error_model(self) -> tuple[int, NDArray, float]:
        """The compiled loop's ``(bias_start, bias_sigma (6,), bias_tau)`` (start -1: none)."""
        errors = self.filter.line_errors
        if errors is None:
            return -1, np.zeros(6), 1.0
        return errors.start, np.sqrt(errors.variances), errors.time_s

    @property
    def n_navigation(self) -> int:
        """The error components a state history reports: all but the lines' errors."""
        errors = self.filter.line_errors
        return len(self.filter.P) if errors is None else errors.start

    def disagreement(self, seconds: float, min_frames: int = 5) -> int | None:
        """The frame from which every frame with lines was gated, or could not be used at the
        filter's state (the runway predicted behind the camera, a solve that fails there), for
        ``seconds`` or more (and ``min_frames`` of them): its state and the frames disagree for
        good, most often because the start came from a false detection. None when that never
        happens (or ``seconds`` is 0)."""
        if seconds <= 0:
            return None
        first = None
        count = 0
        for (t, source, i), status in zip(self.epochs, self.status, strict=True):
            m = self.measurements[source]
            if m.kind == "attitude" or (status == "unavailable" and m.lines[i] is None):
                continue
            if status == "accepted":
                first, count = None, 0
                continue
            if first is None:
                first = (t, i)
            count += 1
            if count >= min_frames and t - first[0] >= seconds:
                return first[1]
        return None

    def filtered(self) -> StateHistory:
        g = self.grid
        return StateHistory(g.t, g.pos, g.vel, g.quat, g.b_a, g.b_g,
                            np.sqrt(np.maximum(g.p_diag[:, :self.n_navigation], 0.0)))

    def history(self, x: NDArray, P: NDArray) -> StateHistory:
        """The states ``x`` (n, nominal) and covariances ``P`` at the epochs, the lines' errors
        left out."""
        n = self.n_navigation
        return StateHistory.from_vectors(self.epoch_t, x[:, :n + 1], P[:, :n, :n])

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
