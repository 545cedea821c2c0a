"""Strapdown inertial navigation in the runway frame ``w``.

State: position and velocity of the IMU in ``w`` and the attitude quaternion ``C_b^w`` (Hamilton,
scalar last, as ``scipy.spatial.transform.Rotation``). Input: timestamped rate-type samples of
angular rate ``ω_ib^b`` (rad/s) and specific force ``f^b`` (m/s²), what ``sensor_msgs/Imu``
carries, at any (increasing) time steps.

Mechanization (Groves 2013, §5.4; Savage 1998, Parts 1-2), per step ``dt = t_k - t_(k-1)``, with
rate and specific force taken linear between samples, ``x(τ) = a + b τ/dt``:

* attitude: rotation vector ``θ = (a_ω + b_ω/2) dt + (a_ω × b_ω) dt²/12`` (the coning term of a
  linear rate) and ``C_k = exp(-[ω_ie dt]×) C_(k-1) exp([θ]×)``: the increment is exact for a
  constant rate;
* velocity: ``Δv_b = Δv_1 + θ_1 × Δv_1 / 2`` with the trapezoidal increments
  ``θ_1 = (a_ω + b_ω/2) dt`` and ``Δv_1 = (a_f + b_f/2) dt`` (the rotation term). The linear
  model's exact integral adds ``(a_ω × b_f + a_f × b_ω) dt²/12``, but for *instantaneous*
  samples of smooth motion (what ``sensor_msgs/Imu`` carries) that term is of the order of the
  linear model's own curvature error and makes the increment worse: under classic sculling the
  velocity error is 1,300x larger with it and converges at second order instead of fourth;
  on the default approach the position error is 11 % larger (``tests/test_ins.py``);
  ``v_k = v_(k-1) + (I - [ω_ie dt]×/2) C_(k-1) Δv_b + (g - 2 ω_ie × v) dt`` with gravity and
  Coriolis evaluated at the predicted mid-step state;
* position: trapezoidal, ``p_k = p_(k-1) + (v_(k-1) + v_k) dt / 2``.

Every term is exact for constant rate and specific force (up to the mid-step gravity); the
global error is second order in the step for a smooth trajectory (``tests/test_ins.py`` shows the
ratio when the rate is halved). The loop itself is compiled (:mod:`fusion._integrate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusion import _integrate
from fusion.earth import EarthModel
from fusion.errors import InvalidImuError


@dataclass(frozen=True)
class ImuSamples:
    """Rate-type IMU samples in the IMU (body) frame: ``t`` (n,) s, ``gyro`` (n, 3) rad/s,
    ``accel`` (n, 3) specific force m/s². Validated on construction."""

    t: NDArray[np.float64]
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.t, dtype=float).reshape(-1)
        gyro = np.ascontiguousarray(self.gyro, dtype=float)
        accel = np.ascontiguousarray(self.accel, dtype=float)
        if gyro.shape != (len(t), 3) or accel.shape != (len(t), 3):
            raise InvalidImuError(
                f"IMU arrays must be t (n,), gyro (n, 3), accel (n, 3); got {t.shape}, "
                f"{gyro.shape}, {accel.shape}")
        for name, arr in (("t", t), ("gyro", gyro), ("accel", accel)):
            bad = ~np.isfinite(arr.reshape(len(t), -1)).all(axis=1) if len(t) else np.zeros(0, bool)
            if bad.any():
                raise InvalidImuError(
                    f"IMU {name} has {int(bad.sum())} non-finite samples, first at index "
                    f"{int(np.argmax(bad))} (t = {t[np.argmax(bad)]!r})")
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise InvalidImuError(
                f"IMU time must increase strictly: sample {i + 1} at t = {t[i + 1]!r} follows "
                f"t = {t[i]!r}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "gyro", gyro)
        object.__setattr__(self, "accel", accel)

    def __len__(self) -> int:
        return len(self.t)

    def with_times(self, times: ArrayLike, atol: float = 1e-9
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                              NDArray[np.int64]]:
        """The samples with ``times`` inserted (rate and specific force linear in between, the
        mechanization's own model), and the index of each requested time in the merged grid.

        A time within ``atol`` of a sample reuses that sample. Every time must lie within the
        samples' span.
        """
        times = np.asarray(times, float).reshape(-1)
        if len(times) and (times.min() < self.t[0] - atol or times.max() > self.t[-1] + atol):
            raise InvalidImuError(
                f"times {times.min():.6f}..{times.max():.6f} s reach outside the IMU samples "
                f"({self.t[0]:.6f}..{self.t[-1]:.6f} s)")
        nearest = np.clip(np.searchsorted(self.t, times), 1, len(self.t) - 1)
        nearest = np.where(np.abs(self.t[nearest - 1] - times) < np.abs(self.t[nearest] - times),
                           nearest - 1, nearest)
        new = np.unique(times[np.abs(self.t[nearest] - times) > atol])
        t = np.concatenate([self.t, new])
        order = np.argsort(t, kind="stable")
        t = t[order]
        gyro = np.empty((len(t), 3))
        accel = np.empty((len(t), 3))
        for axis in range(3):
            gyro[:, axis] = np.interp(t, self.t, self.gyro[:, axis])
            accel[:, axis] = np.interp(t, self.t, self.accel[:, axis])
        # keep the original samples bit for bit
        original = order < len(self.t)
        gyro[original] = self.gyro[order[original]]
        accel[original] = self.accel[order[original]]
        index = np.clip(np.searchsorted(t, times - atol), 0, len(t) - 1)
        return t, gyro, accel, index


@dataclass(frozen=True)
class NavState:
    """Navigation state of the IMU at ``time``: position and velocity in ``w``, attitude
    quaternion ``C_b^w`` (scalar last)."""

    time: float
    position_w: NDArray[np.float64]
    velocity_w: NDArray[np.float64]
    quaternion: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0, 0, 1]))

    def __post_init__(self) -> None:
        for name in ("position_w", "velocity_w"):
            v = np.asarray(getattr(self, name), float).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InvalidImuError(f"{name} must be 3 finite numbers, got {v}")
            object.__setattr__(self, name, v)
        q = np.asarray(self.quaternion, float).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1) > 1e-6:
            raise InvalidImuError(f"quaternion must be a finite unit (x, y, z, w), got {q}")
        object.__setattr__(self, "quaternion", q / np.linalg.norm(q))

    @classmethod
    def from_rotation(cls, time: float, position_w: ArrayLike, velocity_w: ArrayLike,
                      C_bw: Rotation) -> NavState:
        return cls(float(time), np.asarray(position_w, float), np.asarray(velocity_w, float),
                   C_bw.as_quat())

    @property
    def rotation(self) -> Rotation:
        """``C_b^w`` (body to runway frame)."""
        return Rotation.from_quat(self.quaternion)


@dataclass(frozen=True)
class Trajectory:
    """States at every IMU sample time: ``t`` (n,), ``position_w``, ``velocity_w`` (n, 3),
    ``quaternion`` (n, 4) ``C_b^w`` scalar last."""

    t: NDArray[np.float64]
    position_w: NDArray[np.float64]
    velocity_w: NDArray[np.float64]
    quaternion: NDArray[np.float64]

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_quat(self.quaternion)

    def state(self, index: int) -> NavState:
        return NavState(float(self.t[index]), self.position_w[index], self.velocity_w[index],
                        self.quaternion[index])

    @property
    def final(self) -> NavState:
        return self.state(-1)


class Strapdown:
    """Strapdown mechanization in the runway frame with a given :class:`EarthModel`."""

    def __init__(self, earth: EarthModel | None = None) -> None:
        self.earth = earth if earth is not None else EarthModel()
        self._earth_params = self.earth.parameters()
        self._omega_ie = self.earth.omega_ie_w

    def integrate(self, initial: NavState, samples: ImuSamples) -> Trajectory:
        """Integrate ``samples`` from ``initial``, whose time must be that of the first sample."""
        if len(samples) == 0:
            raise InvalidImuError("no IMU samples to integrate")
        if abs(samples.t[0] - initial.time) > 1e-9 * max(1.0, abs(initial.time)):
            raise InvalidImuError(
                f"the initial state is at t = {initial.time!r} but the first IMU sample at "
                f"t = {samples.t[0]!r}")
        n = len(samples)
        pos, vel, quat = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
        _integrate.integrate(samples.t, samples.gyro, samples.accel, initial.position_w,
                             initial.velocity_w, initial.quaternion, self._earth_params,
                             self._omega_ie, pos, vel, quat)
        return Trajectory(samples.t.copy(), pos, vel, quat)

    def propagate(self, initial: NavState, samples: ImuSamples) -> NavState:
        """The state at the last sample time (see :meth:`integrate`)."""
        return self.integrate(initial, samples).final
