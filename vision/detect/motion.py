"""The camera's pose followed from frame to frame on images alone: the prediction that tracking
starts from when there is no inertial filter yet (the first detection pass of a log).

One frame's pose, solved from its three lines (:func:`vision.uncertainty.estimate_pose`), is
exact for those lines but ill-conditioned beyond them: at 2 km its attitude is 2° uncertain about
one axis (heading and pitch come from the vanishing point of two short edges) and its position
40 m along the track. Taken as the next frame's prediction, such a pose puts the runway's far
end, and so the stretch of the edges that is searched, somewhere else every frame; one edge
caught partly on a neighbouring feature moved the pose further, and the tracker ran away.

:class:`PoseTrack` is a constant-velocity Kalman filter on the pose instead: the camera moves
and turns at rates that walk randomly between frames (an approach in turbulence weaves its
heading at 4°/s: held constant, the attitude was 0.7° off after five frames without lines), and
each frame's pose is a measurement with its own covariance, gated by its Mahalanobis distance.
Its prediction averages the frames' poses in their weak directions, and its covariance (the
tracker's search windows) is the frame's motion, not a guess in metres.

Error state ``[δθ_w, δp_w, δv_w, δω_w]`` (:mod:`vision.uncertainty`'s convention for the first
six: ``C_c^w,true = exp([δθ]x) C_c^w``, ``p_true = p + δp``); poses are ``R_cw = C_w^c`` with the
camera centre in ``w``; the angular velocity ``ω_w`` turns the camera as
``C_c^w(t + dt) = exp([ω_w dt]x) C_c^w(t)``. The linear algebra is filterpy's
:class:`~filterpy.kalman.KalmanFilter` on the error state, reset into the nominal pose after
each update.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp
from scipy.stats import chi2

from vision.errors import InvalidInputError
from vision.uncertainty import PoseEstimate, apply_pose_error


@dataclass(frozen=True)
class MotionModel:
    """How the camera may move between frames (SI units)."""

    #: angular velocity random walk, rad/s/√s (the simulated approach's heading rate swings
    #: between ±4°/s in about 3 s)
    rate_walk: float = math.radians(5.0)
    #: velocity random walk, m/s/√s (1 m/s² of unmodelled acceleration for a second)
    velocity_walk: float = 1.0
    #: σ of the velocity and the angular velocity before any frame has told them (an
    #: approach: tens of m/s, a few °/s)
    initial_speed_sigma: float = 100.0
    initial_rate_sigma: float = math.radians(10.0)
    #: a frame's pose farther than this probability's chi-square bound (6 dof) from the
    #: prediction is not used
    gate_probability: float = 0.9999
    #: attitude random walk, rad/√s, of a rotation measured by a gyro (:class:`CameraRotations`):
    #: a tactical gyro's noise is ~0.1°/√h; this covers its bias over seconds, the camera's
    #: exposure time and the stamps' jitter
    gyro_walk: float = math.radians(0.2)

    def validate(self) -> None:
        for name in ("rate_walk", "velocity_walk", "initial_speed_sigma", "initial_rate_sigma",
                     "gyro_walk"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"motion model {name} must be positive")
        if not 0 < self.gate_probability < 1:
            raise InvalidInputError("motion model gate_probability must be in (0, 1)")


class PoseTrack:
    """Constant-velocity Kalman filter on the camera pose, fed single-frame pose estimates."""

    def __init__(self, first: PoseEstimate, t: float, model: MotionModel | None = None) -> None:
        self.model = model if model is not None else MotionModel()
        self.model.validate()
        self.R_cw = np.asarray(first.pose.R_cw, float).copy()
        self.position_w = np.asarray(first.pose.position_w, float).copy()
        self.velocity_w = np.zeros(3)
        self.rate_w = np.zeros(3)
        self.t = float(t)
        self.kf = KalmanFilter(dim_x=12, dim_z=6)
        self.kf.H = np.hstack([np.eye(6), np.zeros((6, 6))])
        P = np.zeros((12, 12))
        P[:6, :6] = _symmetric(first.covariance)
        P[6:9, 6:9] = np.eye(3) * self.model.initial_speed_sigma**2
        P[9:, 9:] = np.eye(3) * self.model.initial_rate_sigma**2
        self.kf.P = P
        self.gate = float(chi2.ppf(self.model.gate_probability, 6))

    @property
    def pose_covariance(self) -> NDArray[np.float64]:
        """6x6 covariance of ``[δθ_w, δp_w]`` at the current time."""
        return self.kf.P[:6, :6].copy()

    def predict(self, t: float, rotation: NDArray | None = None) -> None:
        """Moves the pose to time ``t`` (seconds; not before the current time). ``rotation``:
        the camera's measured rotation over the step (``ΔC`` of :meth:`CameraRotations.between`,
        ``C_c^w(t) = C_c^w(now) ΔC``), which then moves the attitude in place of the angular
        velocity, with the error of :attr:`MotionModel.gyro_walk`."""
        dt = float(t) - self.t
        if not dt >= 0:
            raise InvalidInputError(f"pose track: time {t} before the track's {self.t}")
        F = np.eye(12)
        F[3:6, 6:9] = np.eye(3) * dt
        Q = np.zeros((12, 12))
        # rates walking randomly, integrated into attitude and position (white acceleration)
        for value, rate, walk in ((slice(0, 3), slice(9, 12), self.model.rate_walk),
                                  (slice(3, 6), slice(6, 9), self.model.velocity_walk)):
            q = walk**2
            Q[value, value] = np.eye(3) * q * dt**3 / 3
            Q[value, rate] = Q[rate, value] = np.eye(3) * q * dt**2 / 2
            Q[rate, rate] = np.eye(3) * q * dt
        if rotation is None:
            F[0:3, 9:12] = np.eye(3) * dt
        else:  # the attitude's error is the gyro's: C_true = exp([δθ]x) C keeps δθ under C ΔC
            Q[0:3, 0:3] = np.eye(3) * self.model.gyro_walk**2 * dt
            Q[0:3, 9:12] = Q[9:12, 0:3] = 0.0
        self.kf.predict(F=F, Q=Q)
        self.position_w = self.position_w + self.velocity_w * dt
        if rotation is None:
            self.R_cw = self.R_cw @ Rotation.from_rotvec(self.rate_w * dt).as_matrix().T
        else:
            step = np.asarray(rotation, float)
            if dt > 0:  # the rate it measured, in w: C_c^w ΔC C_w^c = exp([ω_w dt]x)
                self.rate_w = self.R_cw.T @ Rotation.from_matrix(step).as_rotvec() / dt
            self.R_cw = step.T @ self.R_cw
        self.t = float(t)

    def reversed(self) -> PoseTrack:
        """The same track running backward in time: its clock is ``-t`` (so
        :meth:`predict` takes ``-t`` of earlier frames), its velocity and angular velocity are
        negated, and so are their correlations with the pose."""
        back = copy.deepcopy(self)
        back.t = -self.t
        back.velocity_w = -self.velocity_w
        back.rate_w = -self.rate_w
        flip = np.concatenate([np.ones(6), -np.ones(6)])
        back.kf.P = self.kf.P * np.outer(flip, flip)
        return back

    def distance(self, estimate: PoseEstimate) -> float:
        """Squared Mahalanobis distance of a frame's pose from the prediction."""
        return self._distance(self._innovation(estimate), _symmetric(estimate.covariance))

    def update(self, estimate: PoseEstimate) -> bool:
        """Takes a frame's pose (at the current time) unless the gate rejects it; whether it
        was taken. The error state is zero between updates (each is reset into the nominal)."""
        z, R = self._innovation(estimate), _symmetric(estimate.covariance)
        if not self._distance(z, R) <= self.gate:
            return False
        self.kf.update(z, R=R)
        dx = self.kf.x.ravel()
        self.R_cw, self.position_w = apply_pose_error(self.R_cw, self.position_w, dx[:6])
        self.velocity_w = self.velocity_w + dx[6:9]
        self.rate_w = self.rate_w + dx[9:]
        self.kf.x = np.zeros((12, 1))
        return True

    def _distance(self, z: NDArray, R: NDArray) -> float:
        return float(z @ np.linalg.solve(self.kf.P[:6, :6] + R, z))

    def _innovation(self, estimate: PoseEstimate) -> NDArray[np.float64]:
        """The frame's pose as an error of the prediction: ``C_meas = exp([δθ]x) C_pred``."""
        R_meas = np.asarray(estimate.pose.R_cw, float)
        dtheta = Rotation.from_matrix(R_meas.T @ self.R_cw).as_rotvec()
        return np.concatenate([dtheta, np.asarray(estimate.pose.position_w, float) - self.position_w])


class CameraRotations:
    """The camera's rotation between two instants, integrated from a rigidly mounted gyro.

    ``t`` (n,) s and ``gyro`` (n, 3) rad/s are rate samples in the IMU's body frame b, ``R_cb``
    = ``C_b^c``. The body's attitude relative to its first sample, ``C_b^b0``, is integrated with
    the trapezoidal rate over each interval (the earth's rotation, 15°/h, is below the noise
    over a few frames) and interpolated between samples (slerp).
    """

    def __init__(self, t: ArrayLike, gyro: ArrayLike, R_cb: ArrayLike) -> None:
        t = np.asarray(t, float).reshape(-1)
        gyro = np.asarray(gyro, float)
        R_cb = np.asarray(R_cb, float)
        if gyro.shape != (len(t), 3) or len(t) < 2:
            raise InvalidInputError("camera rotations need at least two gyro samples (n, 3)")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(gyro))) or np.any(np.diff(t) <= 0):
            raise InvalidInputError("gyro samples must be finite, their times increasing")
        if R_cb.shape != (3, 3):
            raise InvalidInputError("R_cb must be 3x3")
        steps = Rotation.from_rotvec(0.5 * (gyro[1:] + gyro[:-1]) * np.diff(t)[:, None])
        self.t, self.R_cb = t, R_cb
        self._attitude = Slerp(t, _accumulate(steps))

    def covers(self, t0: float, t1: float) -> bool:
        return bool(self.t[0] <= min(t0, t1) and max(t0, t1) <= self.t[-1])

    def between(self, t0: float, t1: float) -> NDArray[np.float64] | None:
        """``ΔC`` with ``C_c^w(t1) = C_c^w(t0) ΔC`` (the camera's rotation in its own frame at
        ``t0``; ``t1`` may come first); None outside the gyro's time span."""
        if not self.covers(t0, t1):
            return None
        a, b = self._attitude([t0, t1])
        body = (a.inv() * b).as_matrix()  # C_b(t1)^b(t0)
        return self.R_cb @ body @ self.R_cb.T


def _accumulate(steps: Rotation) -> Rotation:
    """``[I, s0, s0 s1, ...]``: the attitudes the increments compose to, in order; a prefix
    product in log2(n) batched compositions (Hillis-Steele), where one composition a sample
    costs 20 µs each in a loop."""
    q = np.vstack([Rotation.identity().as_quat(), steps.as_quat()])
    shift = 1
    while shift < len(q):
        q[shift:] = (Rotation.from_quat(q[:-shift]) * Rotation.from_quat(q[shift:])).as_quat()
        shift *= 2
    return Rotation.from_quat(q)


def _symmetric(P: NDArray) -> NDArray[np.float64]:
    P = np.asarray(P, float)
    return 0.5 * (P + P.T)
