"""Filter configuration: one validated dataclass that tuning scripts change field by field."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Literal

from fusion.error_state import ImuNoise
from fusion.errors import FusionError
from fusion.imu_model import PRESETS, preset

Mode = Literal["line-position", "lines", "ins-attitude"]
PositionSolve = Literal["linearized", "closed-form"]
MODES = ("line-position", "lines", "ins-attitude")


@dataclass(frozen=True)
class FilterConfig:
    """Everything the filter needs besides its data. Angles SI (radians), times seconds.

    mode
        ``"line-position"`` (the paper's design: INS attitude, line-based position),
        ``"lines"`` (tightly coupled line residuals), ``"ins-attitude"`` (line-position plus an
        external attitude with covariance, where the data carry one).
    imu_grade
        Preset of :mod:`fusion.imu_model` giving the noise densities and bias σ, unless
        ``imu_noise`` is given explicitly.
    noise_scale, bias_scale
        Multipliers of the white-noise densities and of the bias terms (tuning knobs).
    line_noise_scale
        Multiplier of the lines' σ (their covariance times its square).
    position_solve
        Line-position modes: ``"linearized"`` (eqs. 19-21 linearised about the predicted lines,
        unbiased) or ``"closed-form"`` (the paper's solve on the measured lines as printed,
        biased at long range); see :class:`fusion.measurements.LinePosition`.
    linearization
        Line-position modes: Jacobians on the runway projected with the ``"predicted"`` pose (the
        default), or on the ``"measured"`` lines, a diagnostic that shows why not: it invents
        attitude observability and the filter becomes overconfident.
    gate_probability
        χ² probability of the NIS gate; 1 disables gating.
    latency_s
        Known camera latency: the exposure is ``latency_s`` before the frame's stamp.
    init_window_s
        Vision initialisation: frames over this window give the velocity; the filter starts at
        the first frame after it.
    init_covariance_scale
        Multiplier of the initial pose covariance from the lines (1: their first-order
        covariance). The whole 6x6 is scaled: scaling only its attitude block would change the
        attitude-position regression it encodes.
    init_inflate_by_scatter
        Widen the vision start's attitude by the window fit's a posteriori variance factor (its
        attitude residuals' χ² over their degrees of freedom) where the χ² is significant at
        99 %: fixes whose attitudes scatter more than their covariance says (hazy edges) do not
        make a start more confident than they are (:func:`fusion.initialisation._inflated`).
    smooth
        Run the RTS smoother after the filter.
    gap_s, gap_rate_sigma, gap_accel_sigma
        An interval of the recorded IMU samples longer than ``gap_s`` is a gap: the motion in it
        was not measured, so the covariance grows by the unknown angular rate (rad/s, 1σ) and
        acceleration (m/s², 1σ) over the time into the gap.
    init_with_attitude
        ``ins-attitude`` mode: fuse the external attitude into the vision start
        (:func:`fusion.initialisation.with_external_attitude`); the image's attitude at 3-4 km is
        0.4-0.7° off, an aircraft INS's a few hundredths of a degree.
    estimate_time_offset, time_offset_sigma_s
        Estimate the camera-IMU time offset beyond ``latency_s`` as a 16th error state, constant,
        with a prior of 0 ± ``time_offset_sigma_s`` (:mod:`fusion.time_offset`). Observable
        through the aircraft's rotation (the tightly coupled ``lines`` mode sees it best).
    line_bias_sigma, line_bias_time_s
        The lines' errors correlated from frame to frame, as six Gauss-Markov error states
        (angle and offset of each line) of stationary σ ``line_bias_sigma`` in units of each
        line's σ for a filter (``ImageLine.for_filter``; one number, or six: left angle, left
        offset, right angle, right offset, threshold angle, threshold offset) and correlation
        time ``line_bias_time_s``
        (:mod:`fusion.line_bias`), in every mode; 0 takes the lines' errors as white, which
        the simulator's line observer makes them, and so does None (the default: not set) here.
        Detected lines are not white: :data:`vision.detect.CORRELATED_ERRORS` is what the
        detector's are measured to be, and what ``runway-nav process`` uses where it detects
        the lines and the configuration does not set ``line_bias_sigma``.
    restart_after_s, max_restarts
        When every frame the filter could use is gated for ``restart_after_s`` (and at least
        five frames), its state and the frames disagree for good, as after a start on a false
        detection (a taxiway and a road converge like a runway's edges): the filter starts again
        from those frames, up to ``max_restarts`` times, and the run with the most accepted
        updates is the result (``FilterResult.restarts``: where it started again). 0 never
        restarts.
    """

    mode: Mode = "line-position"
    imu_grade: str = "tactical"
    imu_noise: ImuNoise | None = None
    noise_scale: float = 1.0
    bias_scale: float = 1.0
    line_noise_scale: float = 1.0
    position_solve: PositionSolve = "linearized"
    linearization: Literal["predicted", "measured"] = "predicted"
    gate_probability: float = 0.9999
    latency_s: float = 0.0
    init_window_s: float = 1.0
    init_covariance_scale: float = 1.0
    init_inflate_by_scatter: bool = True
    smooth: bool = True
    gap_s: float = 0.05
    gap_rate_sigma: float = 0.1
    gap_accel_sigma: float = 3.0
    init_with_attitude: bool = True
    estimate_time_offset: bool = False
    time_offset_sigma_s: float = 0.02
    line_bias_sigma: float | tuple[float, ...] | None = None
    line_bias_time_s: float = 5.0
    restart_after_s: float = 1.0
    max_restarts: int = 10

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise FusionError(f"mode: unknown {self.mode!r}; use one of {', '.join(MODES)}")
        if self.position_solve not in ("linearized", "closed-form"):
            raise FusionError(f"position_solve: unknown {self.position_solve!r}; use 'linearized' "
                              "or 'closed-form'")
        if self.linearization not in ("predicted", "measured"):
            raise FusionError(f"linearization: unknown {self.linearization!r}; use 'predicted' or "
                              "'measured'")
        if self.imu_noise is None and self.imu_grade not in PRESETS:
            raise FusionError(f"imu_grade: unknown {self.imu_grade!r}; presets: "
                              f"{', '.join(PRESETS)}")
        for name in ("noise_scale", "bias_scale", "line_noise_scale", "init_window_s",
                     "init_covariance_scale", "gap_s", "gap_rate_sigma", "gap_accel_sigma",
                     "time_offset_sigma_s", "line_bias_time_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise FusionError(f"{name}: must be a positive number, got {value!r}")
        for name in ("estimate_time_offset", "init_with_attitude", "init_inflate_by_scatter",
                     "smooth"):
            if not isinstance(getattr(self, name), bool):
                raise FusionError(f"{name}: must be true or false, got {getattr(self, name)!r}")
        bias = self.line_bias_sigma
        if isinstance(bias, list):  # from TOML
            object.__setattr__(self, "line_bias_sigma", bias := tuple(bias))
        if bias is not None and not _valid_line_bias(bias):
            raise FusionError(f"line_bias_sigma: must be a number >= 0 or six positive numbers "
                              f"(left angle, left offset, right angle, right offset, threshold "
                              f"angle, threshold offset), got {bias!r}")
        if not (isinstance(self.restart_after_s, int | float) and math.isfinite(self.restart_after_s)
                and self.restart_after_s >= 0):
            raise FusionError(f"restart_after_s: must be a number >= 0, got {self.restart_after_s!r}")
        if not (isinstance(self.max_restarts, int) and not isinstance(self.max_restarts, bool)
                and self.max_restarts >= 0):
            raise FusionError(f"max_restarts: must be a whole number >= 0, got {self.max_restarts!r}")
        if not (0.0 < self.gate_probability <= 1.0):
            raise FusionError(f"gate_probability: must be in (0, 1], got {self.gate_probability!r}")
        if not (math.isfinite(self.latency_s) and abs(self.latency_s) < 1.0):
            raise FusionError(f"latency_s: must be finite and under 1 s, got {self.latency_s!r}")

    @property
    def line_bias(self) -> tuple[float | tuple[float, ...], float] | None:
        """``(σ, τ)`` of the lines' correlated errors where they are estimated, else None."""
        if not self.line_bias_sigma:
            return None
        return self.line_bias_sigma, float(self.line_bias_time_s)

    def noise(self) -> ImuNoise:
        """The error model's noise densities (explicit, or from the grade), scaled."""
        if self.imu_noise is not None:
            n = self.imu_noise
            return replace(n, gyro_arw=n.gyro_arw * self.noise_scale,
                           accel_vrw=n.accel_vrw * self.noise_scale,
                           gyro_bias_rw=n.gyro_bias_rw * self.bias_scale,
                           accel_bias_rw=n.accel_bias_rw * self.bias_scale,
                           gyro_bias_sigma=n.gyro_bias_sigma * self.bias_scale,
                           accel_bias_sigma=n.accel_bias_sigma * self.bias_scale)
        return ImuNoise.from_grade(preset(self.imu_grade), self.noise_scale, self.bias_scale)

    def replace(self, **changes: Any) -> FilterConfig:
        """A copy with some fields changed (validated again); unknown names are an error."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise FusionError(f"unknown FilterConfig field(s) {', '.join(unknown)}; known: "
                              f"{', '.join(sorted(known))}")
        return replace(self, **changes)


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _valid_line_bias(value: Any) -> bool:
    """One number >= 0 (0: none), or six positive numbers (one per component)."""
    if isinstance(value, tuple):
        return len(value) == 6 and all(_number(v) and v > 0 for v in value)
    return _number(value) and value >= 0
