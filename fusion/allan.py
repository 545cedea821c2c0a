"""Allan deviation of IMU data and the noise parameters read off it (IEEE Std 952).

The overlapping Allan deviation itself is allantools' ``oadev``; this module adds the readings an
IMU engineer takes from the curve: the random-walk coefficient on the τ^-1/2 slope and the
bias-instability floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import allantools
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusion.errors import FusionError

#: Allan deviation of flicker (bias-instability) noise is 0.664 B at its floor (IEEE 952).
FLICKER_FLOOR = 0.664


@dataclass(frozen=True)
class AllanResult:
    taus: NDArray[np.float64]
    adev: NDArray[np.float64]
    adev_error: NDArray[np.float64]

    def random_walk(self, tau_range: tuple[float, float] = (0.05, 1.0)) -> float:
        """White-noise coefficient N (unit·/√s): mean of ADEV·√τ on the τ^-1/2 part of the curve."""
        m = (self.taus >= tau_range[0]) & (self.taus <= tau_range[1])
        if not np.any(m):
            raise FusionError(f"no averaging times in {tau_range}")
        return float(np.mean(self.adev[m] * np.sqrt(self.taus[m])))

    def bias_instability(self) -> float:
        """Bias instability B from the curve's minimum (floor / 0.664)."""
        return float(np.min(self.adev) / FLICKER_FLOOR)


def allan_deviation(data: ArrayLike, rate: float, taus: ArrayLike | str = "octave") -> AllanResult:
    """Overlapping Allan deviation of rate-type samples ``data`` (n,) taken at ``rate`` Hz."""
    x = np.asarray(data, float).ravel()
    if x.size < 3 or not np.all(np.isfinite(x)):
        raise FusionError("Allan deviation needs at least 3 finite samples")
    taus_out, adev, adev_err, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=taus)
    return AllanResult(np.asarray(taus_out), np.asarray(adev), np.asarray(adev_err))
