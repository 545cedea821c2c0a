"""Allan deviation of IMU data and the noise parameters read off it (IEEE Std 952).

The overlapping Allan deviation itself is allantools' ``oadev``; this module adds the reading the
simulator's noise is checked with: the random-walk coefficient on the τ^-1/2 slope. (The presets'
bias instability is modelled as a Gauss-Markov process, whose curve has no flicker floor to read;
``tests/test_imu_model.py`` checks it against its closed-form Allan variance instead.)
"""

from __future__ import annotations

from dataclasses import dataclass

import allantools
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusion.errors import FusionError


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


def allan_deviation(data: ArrayLike, rate: float, taus: ArrayLike | str = "octave") -> AllanResult:
    """Overlapping Allan deviation of rate-type samples ``data`` (n,) taken at ``rate`` Hz."""
    x = np.asarray(data, float).ravel()
    if x.size < 3 or not np.all(np.isfinite(x)):
        raise FusionError("Allan deviation needs at least 3 finite samples")
    taus_out, adev, adev_err, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=taus)
    return AllanResult(np.asarray(taus_out), np.asarray(adev), np.asarray(adev_err))
