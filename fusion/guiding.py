"""The filter run frame by frame as the frames' lines arrive, to say where each next frame's
runway is: the prior that detection searches from while the log is processed in one pass.

:func:`fusion.pipeline.run_filter` filters a whole log whose lines are known. Detection guided by
the filter cannot wait for that: frame ``k``'s lines are searched where the filter, having taken
the frames before it, predicts the runway. :class:`GuidingFilter` is that filter: the paper's
design (the INS attitude, the line-based position of eqs. 19-21 as the measurement:
:class:`fusion.measurements.LinePosition`), with the lines' correlated errors as states where the
configuration has them, stepped by :meth:`GuidingFilter.absorb` one frame at a time and asked for
the state at a later frame by :meth:`GuidingFilter.prior` (propagated on a copy, so that frames
may be searched ahead of the ones absorbed). The trajectory a log's result reports is filtered
again, as a whole, on the lines this guidance found (:func:`fusion.pipeline.run_filter`): the
guide only places the search.
"""

from __future__ import annotations

import copy

import numpy as np
from numpy.typing import NDArray

from fusion.config import FilterConfig
from fusion.earth import EarthModel
from fusion.errors import FusionError
from fusion.initialisation import Initialisation
from fusion.ins import ImuSamples
from fusion.measurements import CameraRig, LinePosition, MeasurementUnavailable
from fusion.pipeline import start_on_grid
from vision.lines import RunwayLines
from vision.runway import Runway


class GuidingFilter:
    """The paper's design over the frames with exposure times ``exposure`` (s, IMU clock), from
    ``initial`` on: frames after the start (and from its ``first_frame``) are :meth:`covers`'d.

    States and covariances are as :class:`fusion.eskf.ErrorStateKalmanFilter` holds them: the
    IMU's position and velocity in ``w``, its attitude ``C_b^w`` as a Hamilton quaternion, the
    error state ``[δp, δv, δθ, δb_a, δb_g]`` (then the lines' correlated errors)."""

    def __init__(self, imu: ImuSamples, exposure: NDArray, rig: CameraRig, runway: Runway,
                 earth: EarthModel, config: FilterConfig, initial: Initialisation) -> None:
        self.rig, self.runway, self.config = rig, runway, config
        self.exposure = np.asarray(exposure, float)
        t0 = initial.state.time
        frames = np.flatnonzero((self.exposure > t0) & (self.exposure <= imu.t[-1])
                                & (np.arange(len(self.exposure)) >= initial.first_frame))
        self.filter, self.grid, index = start_on_grid(imu, self.exposure[frames], earth, config,
                                                      config.noise(), initial)
        #: each covered frame's sample on the grid
        self.sample = {int(k): int(i) for k, i in zip(frames, index[1:-1], strict=True)}
        self._cursor = 0
        self.absorbed = -1  # the last frame absorbed

    def covers(self, k: int) -> bool:
        """Whether frame ``k`` lies after the start, inside the IMU data."""
        return k in self.sample

    def prior(self, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The nominal state vector and error covariance at frame ``k``'s exposure, from the
        frames absorbed so far (``k`` after the last of them), the filter itself unchanged."""
        target = self._sample_after(k)
        ahead = copy.copy(self.filter)
        ahead.x, ahead.P = self.filter.x.copy(), self.filter.P.copy()
        ahead.propagate(self.grid, self._cursor, target, with_phi=False)
        return ahead.x, ahead.P

    def absorb(self, k: int, lines: RunwayLines | None) -> str:
        """Propagate to frame ``k`` (after the last absorbed) and update with its ``lines``
        (None: none); returns "accepted", "gated", "no lines" or why the frame gave no
        measurement."""
        target = self._sample_after(k)
        self.filter.propagate(self.grid, self._cursor, target, with_phi=False)
        self._cursor, self.absorbed = target, k
        if lines is None:
            return "no lines"
        config = self.config
        measurement = LinePosition([self.exposure[k]], [lines.for_filter()], self.rig,
                                   self.runway, linearize=config.linearization,
                                   noise_scale=config.line_noise_scale,
                                   solve=config.position_solve)
        try:
            matrices = measurement.compute_matrices(0, self.filter.state)
        except MeasurementUnavailable as exc:
            return exc.reason
        if self.filter.line_errors is not None:
            matrices = self.filter.line_errors.with_columns(matrices, self.filter.x)
        outcome = self.filter.update(matrices, config.gate_probability)
        return "accepted" if outcome.accepted else "gated"

    def _sample_after(self, k: int) -> int:
        if k not in self.sample:
            raise FusionError(f"frame {k} is not covered by the guiding filter (before its start "
                              f"or outside the IMU data)")
        if k <= self.absorbed:
            raise FusionError(f"frame {k} is not after the last frame absorbed ({self.absorbed})")
        return self.sample[k]
