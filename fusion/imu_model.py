"""IMU error models and grade presets.

Measurement model of each triad (gyro and accelerometer alike), per sample ``k``:

    y_k = (I + S + M) x_k + b_turn_on + b_k + n_k

* ``n_k`` white noise (angle / velocity random walk ``N``): a rate-type sample averages over its
  interval, so its σ is ``N / sqrt(dt_k)``;
* ``b_k`` bias instability as a first-order Gauss-Markov process with steady-state σ equal to the
  datasheet bias-instability figure and correlation time ``τ`` (discretised exactly for any
  ``dt``: ``b_k = e^(-dt/τ) b_(k-1) + σ sqrt(1 - e^(-2dt/τ)) w_k``), or, with
  ``bias_model="random_walk"``, a random walk whose σ reaches that figure after ``τ``;
* ``b_turn_on`` a constant drawn once per run;
* ``S`` diagonal scale-factor errors and ``M`` off-diagonal misalignments (optional).

Everything is drawn from a ``numpy.random.Generator``: the same seed gives the same errors.
Presets (1σ) are the issue's table: consumer, industrial, tactical, navigation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter

from fusion.errors import FusionError
from fusion.ins import ImuSamples

DEG = math.pi / 180.0
HOUR = 3600.0
G0 = 9.80665


@dataclass(frozen=True)
class ImuGrade:
    """1σ error parameters of an IMU, SI units (rad, s, m).

    ``gyro_arw`` rad/√s, ``gyro_bias_instability`` and ``gyro_turn_on_bias`` rad/s,
    ``accel_vrw`` m/s/√s, ``accel_bias_instability`` and ``accel_turn_on_bias`` m/s²; scale
    factors dimensionless, misalignments rad.
    """

    name: str
    gyro_arw: float
    gyro_bias_instability: float
    gyro_turn_on_bias: float
    accel_vrw: float
    accel_bias_instability: float
    accel_turn_on_bias: float
    bias_correlation_time: float = 300.0
    bias_model: Literal["gauss_markov", "random_walk"] = "gauss_markov"
    gyro_scale_factor: float = 0.0
    accel_scale_factor: float = 0.0
    gyro_misalignment: float = 0.0
    accel_misalignment: float = 0.0

    def __post_init__(self) -> None:
        for name in ("gyro_arw", "gyro_bias_instability", "gyro_turn_on_bias", "accel_vrw",
                     "accel_bias_instability", "accel_turn_on_bias", "gyro_scale_factor",
                     "accel_scale_factor", "gyro_misalignment", "accel_misalignment"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise FusionError(f"IMU parameter {name} must be finite and >= 0, got {v}")
        if not (math.isfinite(self.bias_correlation_time) and self.bias_correlation_time > 0):
            raise FusionError("bias_correlation_time must be positive")
        if self.bias_model not in ("gauss_markov", "random_walk"):
            raise FusionError(f"bias_model must be 'gauss_markov' or 'random_walk', got "
                              f"{self.bias_model!r}")

    @classmethod
    def from_datasheet(cls, name: str, gyro_arw_deg_rt_h: float, gyro_bias_instability_deg_h: float,
                       gyro_turn_on_deg_h: float, accel_vrw_m_s_rt_h: float,
                       accel_bias_instability_ug: float, accel_turn_on_mg: float,
                       **kwargs: float) -> ImuGrade:
        """From datasheet units: °/√h, °/h, m/s/√h, µg, mg."""
        return cls(
            name,
            gyro_arw=gyro_arw_deg_rt_h * DEG / math.sqrt(HOUR),
            gyro_bias_instability=gyro_bias_instability_deg_h * DEG / HOUR,
            gyro_turn_on_bias=gyro_turn_on_deg_h * DEG / HOUR,
            accel_vrw=accel_vrw_m_s_rt_h / math.sqrt(HOUR),
            accel_bias_instability=accel_bias_instability_ug * 1e-6 * G0,
            accel_turn_on_bias=accel_turn_on_mg * 1e-3 * G0,
            **kwargs,
        )


PRESETS: dict[str, ImuGrade] = {
    "consumer": ImuGrade.from_datasheet("consumer", 0.6, 10.0, 360.0, 0.15, 100.0, 40.0),
    "industrial": ImuGrade.from_datasheet("industrial", 0.3, 5.0, 50.0, 0.05, 30.0, 5.0),
    "tactical": ImuGrade.from_datasheet("tactical", 0.1, 0.5, 3.0, 0.02, 10.0, 1.0),
    "navigation": ImuGrade.from_datasheet("navigation", 0.002, 0.005, 0.01, 0.005, 5.0, 0.05),
}


def preset(name: str) -> ImuGrade:
    """An IMU grade preset by name."""
    try:
        return PRESETS[name]
    except KeyError:
        raise FusionError(f"unknown IMU grade {name!r}; presets: {', '.join(PRESETS)}") from None


@dataclass(frozen=True)
class ImuErrors:
    """One realisation of the errors: biases (n, 3) at the sample times, turn-on biases (3,),
    the triads' (I + S + M) matrices."""

    gyro_bias: NDArray[np.float64]
    accel_bias: NDArray[np.float64]
    gyro_turn_on: NDArray[np.float64]
    accel_turn_on: NDArray[np.float64]
    gyro_matrix: NDArray[np.float64]
    accel_matrix: NDArray[np.float64]


def _intervals(t: NDArray) -> NDArray:
    """Interval each sample averages over (the first takes the next interval)."""
    if len(t) < 2:
        raise FusionError("corrupting IMU data needs at least two samples")
    dt = np.diff(t)
    return np.concatenate([dt[:1], dt])


def _bias_process(dt: NDArray, sigma: float, tau: float, model: str,
                  rng: np.random.Generator) -> NDArray:
    n = len(dt)
    w = rng.standard_normal((n, 3))
    if model == "random_walk":
        # σ after τ equals the bias-instability figure
        steps = w * (sigma * np.sqrt(dt / tau))[:, None]
        steps[0] = 0.0
        return np.cumsum(steps, axis=0)
    phi = np.exp(-dt / tau)
    q = sigma * np.sqrt(1.0 - phi**2)
    if np.allclose(dt, dt[0], rtol=1e-9, atol=0.0):
        x = w * q[0]
        x[0] = w[0] * sigma  # stationary start
        return lfilter([1.0], [1.0, -phi[0]], x, axis=0)
    out = np.empty((n, 3))
    out[0] = w[0] * sigma
    for k in range(1, n):
        out[k] = phi[k] * out[k - 1] + q[k] * w[k]
    return out


def _triad_matrix(scale: float, misalignment: float, rng: np.random.Generator) -> NDArray:
    M = np.eye(3) + np.diag(rng.normal(0.0, scale, 3)) if scale > 0 else np.eye(3)
    if misalignment > 0:
        off = rng.normal(0.0, misalignment, (3, 3))
        np.fill_diagonal(off, 0.0)
        M = M + off
    return M


def _fixed(drawn: NDArray, sigmas: ArrayLike | None, sigma: float) -> NDArray:
    if sigmas is None:
        return drawn
    values = np.asarray(sigmas, float).reshape(-1)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise FusionError(f"turn-on biases in sigma need three finite numbers, got {sigmas!r}")
    return values * sigma


def corrupt(samples: ImuSamples, grade: ImuGrade, rng: np.random.Generator,
            turn_on_sigmas: tuple[ArrayLike | None, ArrayLike | None] = (None, None)
            ) -> tuple[ImuSamples, ImuErrors]:
    """Apply ``grade``'s errors to ideal samples; returns the measured samples and the errors.

    ``turn_on_sigmas`` (gyro, accel) fix the turn-on biases per axis in σ of the grade instead of
    drawing them (a stratified Monte Carlo); the draws are made all the same, so every other error
    of the run is the one its generator gives without them.
    """
    dt = _intervals(samples.t)
    tau = grade.bias_correlation_time
    gyro_to = rng.normal(0.0, grade.gyro_turn_on_bias, 3)
    accel_to = rng.normal(0.0, grade.accel_turn_on_bias, 3)
    gyro_to = _fixed(gyro_to, turn_on_sigmas[0], grade.gyro_turn_on_bias)
    accel_to = _fixed(accel_to, turn_on_sigmas[1], grade.accel_turn_on_bias)
    gyro_b = gyro_to + _bias_process(dt, grade.gyro_bias_instability, tau, grade.bias_model, rng)
    accel_b = accel_to + _bias_process(dt, grade.accel_bias_instability, tau, grade.bias_model, rng)
    Mg = _triad_matrix(grade.gyro_scale_factor, grade.gyro_misalignment, rng)
    Ma = _triad_matrix(grade.accel_scale_factor, grade.accel_misalignment, rng)
    sd = 1.0 / np.sqrt(dt)[:, None]
    gyro = samples.gyro @ Mg.T + gyro_b + rng.standard_normal((len(dt), 3)) * grade.gyro_arw * sd
    accel = (samples.accel @ Ma.T + accel_b
             + rng.standard_normal((len(dt), 3)) * grade.accel_vrw * sd)
    return (ImuSamples(samples.t, gyro, accel),
            ImuErrors(gyro_b, accel_b, gyro_to, accel_to, Mg, Ma))
