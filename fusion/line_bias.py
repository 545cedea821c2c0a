"""Correlated line errors as filter states: the detector's errors are not white from frame to frame.

A line detector fitting the same painted edge in consecutive frames makes nearly the same error:
the texture, the markings and the blur it is fitted on change slowly with the aircraft's motion.
Over the default approach the rendered frames' edge offsets keep a correlation of 0.9 over a second
and 0.5 over four near the runway, their angles 0.6 over eight seconds beyond 2 km (``python -m
tools.bench_detect correlation``). A filter that takes each frame's error as independent averages
them as if they were, and its covariance shrinks far below its error: on detected lines the
tightly coupled mode's NEES was 35 / 16 / 15 (position, velocity, attitude) where 3 is honest.

The standard cure for coloured measurement noise is to estimate it (Bryson & Henrikson 1968;
Gelb 1974 §4.5): each of the six line components a frame measures (angle and offset of the left
edge, the right edge and the threshold, in that order) gets an error state ``b``, a first-order
Gauss-Markov process in units of the σ of that component the filter takes for the frame (the
line's ``filter_cov`` where it has one: :meth:`vision.lines.ImageLine.for_filter`),

    e_k = s_k (b_k + n_k),   b_(k+1) = φ b_k + w_k,   φ = exp(-Δt/τ),   Var w = σ_b² (1 - φ²),

``e_k`` the error of the observed line's angle, or of its offset along its normal (like ``rho``),
``n_k`` the white part (σ 1, the line's covariance as before), ``s_k`` the line's stated σ and
``σ_b`` one per component or one for all (the detector's are not alike: an edge's offset near the
runway is correlated over seconds, the threshold's nearly white). In
σ units the bias keeps its meaning as the stated σ changes with range: the detector's systematic
errors grow with the same blur and scale its σ does. Each line model says how its prediction
moves with the components (``MeasurementMatrices.line_errors``, ``∂h/∂b``): the tightly coupled
residuals by ``s`` in an angle row and ``-s`` in an offset row (which measures minus the
distance), the line-position fix by ``J_i diag(s_angle, s_offset)`` through the solve of eqs.
19-21. Those become the states' columns of ``H`` and the innovation loses ``H_b b̂``
(:meth:`CorrelatedLineErrors.with_columns`; the compiled loop of the line-position mode does the
same, :mod:`fusion._filter_loop`). Between frames the states decay and are driven; they are
independent of the INS's errors, so the propagation's transition is block diagonal and the decay
is applied after the INS's own (:meth:`CorrelatedLineErrors.propagate`).

The states are the trailing components of the error state (after the time offset when that is
estimated), additive like the biases; the nominal vector carries their estimates.

A start solved from the first frames (:func:`fusion.initialisation.initialise_from_lines`) has the
same errors in it: over its one-second window they barely change, so averaging the window's
solves removes their white part only, and the start's pose error is ``-S b`` besides, ``S`` the
solve's sensitivity to the six components (:attr:`fusion.initialisation.Initialisation.line_sensitivity`).
The prior must say so (:meth:`CorrelatedLineErrors.correlate_start`), or the start claims the
σ of twenty independent frames where it has that of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from fusion.errors import FusionError
from vision.lines import ImageLine, RunwayLines

if TYPE_CHECKING:  # fusion.measurements imports this module
    from fusion.measurements import MeasurementMatrices

#: The components, in the order of the states (and of the measurement rows, per observed line).
COMPONENTS = ("left angle", "left offset", "right angle", "right offset", "threshold angle",
              "threshold offset")
N_LINE_BIAS = len(COMPONENTS)
#: The line of each pair of components.
LINES = ("left", "right", "threshold")


@dataclass(frozen=True)
class CorrelatedLineErrors:
    """The Gauss-Markov model of the lines' correlated errors (module docstring): ``sigma`` its
    stationary σ in units of each line's stated σ, one for all six components or one each (in
    the order of :data:`COMPONENTS`), ``time_s`` its correlation time; the states start at
    ``start`` in the error vector."""

    sigma: float | tuple[float, ...]
    time_s: float
    start: int

    def __post_init__(self) -> None:
        sigmas = np.broadcast_to(np.asarray(self.sigma, float), (N_LINE_BIAS,)) \
            if np.ndim(self.sigma) == 0 or np.size(self.sigma) == N_LINE_BIAS else None
        if sigmas is None or not (np.all(np.isfinite(sigmas)) and np.all(sigmas > 0)):
            raise FusionError(f"line_bias_sigma: must be a positive number or {N_LINE_BIAS} "
                              f"(one per component: {', '.join(COMPONENTS)}), got {self.sigma!r}")
        if not (math.isfinite(self.time_s) and self.time_s > 0):
            raise FusionError(f"line_bias_time_s: must be a positive number, got {self.time_s!r}")

    @property
    def variances(self) -> NDArray[np.float64]:
        """σ² of each component (6,)."""
        return np.broadcast_to(np.asarray(self.sigma, float), (N_LINE_BIAS,)) ** 2

    @property
    def states(self) -> slice:
        return slice(self.start, self.start + N_LINE_BIAS)

    def prior(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Initial estimate (zero) and covariance (the stationary σ², uncorrelated)."""
        return np.zeros(N_LINE_BIAS), np.diag(self.variances)

    def propagate(self, x: NDArray, P: NDArray, Phi: NDArray | None, dt: float) -> None:
        """Over ``dt`` s, in place: ``b ← φ b``, ``P ← D P Dᵀ + Q`` with ``D`` the identity but
        ``φ`` on the states and ``Q = σ_b² (1 - φ²)`` on their diagonal, and ``Φ ← D Φ``. Exact
        after the INS's propagation, which left these states alone: the two transitions act on
        different blocks."""
        if dt <= 0.0:
            return
        phi = math.exp(-dt / self.time_s)
        b = self.states
        x[self.start + 1:self.start + 1 + N_LINE_BIAS] *= phi  # nominal index = error index + 1
        P[b, :] *= phi
        P[:, b] *= phi
        P[b, b] += np.diag(self.variances * (1.0 - phi * phi))
        if Phi is not None:
            Phi[b, :] *= phi

    def with_columns(self, matrices: MeasurementMatrices, x: NDArray) -> MeasurementMatrices:
        """The matrices of a frame with the states' columns: ``H`` widened to hold them,
        ``matrices.line_errors`` (``∂h/∂b``) on them, and the innovation less the estimated
        errors ``H_b b̂`` (``x`` the nominal vector)."""
        H = matrices.H
        width = self.start + N_LINE_BIAS
        H = np.pad(H, ((0, 0), (0, width - H.shape[1]))) if H.shape[1] < width else H.copy()
        y = matrices.innovation
        if matrices.line_errors is not None:
            H[:, self.states] = matrices.line_errors
            y = y - matrices.line_errors @ x[self.start + 1:width + 1]  # nominal = error + 1
        return replace(matrices, innovation=y, H=H)

    def correlate_start(self, P: NDArray, sensitivity: NDArray) -> NDArray[np.float64]:
        """The covariance with the start's error ``δx = -S b`` (``S`` = ``sensitivity``, rows of
        the leading error components) added to its white part and correlated with the states:
        ``P_xx += S Σ_b Sᵀ``, ``P_xb = -S Σ_b``."""
        S = np.asarray(sensitivity, float)
        n = len(S)
        out = np.array(P, float, copy=True)
        SV = S * self.variances  # S Σ_b
        out[:n, :n] += SV @ S.T
        out[:n, self.states] = -SV
        out[self.states, :n] = -SV.T
        return out


def moved_lines(lines: RunwayLines, b: NDArray) -> RunwayLines:
    """``lines`` with the errors ``b`` (:data:`COMPONENTS`, in each line's own σ) added: each
    line turned about its reference point and shifted along its normal there
    (:meth:`vision.lines.ImageLine.local_uncertainty`), its covariance kept."""
    out = {}
    for name, line in lines.items():
        if name not in LINES or line.cov is None:
            out[name] = line
            continue
        k = LINES.index(name)
        point, s_angle, s_offset = line.local_uncertainty()
        theta = line.theta + s_angle * b[2 * k]
        normal = np.array([math.cos(theta), math.sin(theta)])
        out[name] = ImageLine.from_polar(theta, float(normal @ point) + s_offset * b[2 * k + 1],
                                         line.cov)
    return RunwayLines(out["left"], out["right"], out.get("threshold"), out.get("far_end"))
