"""Initial state and covariance of the filter.

From vision (:func:`initialise_from_lines`): the paper's full solve of the frames in the first
``window`` seconds (``vision.uncertainty.estimate_pose``, attitude and position with their 6x6
covariance). The filter starts at the last frame of the window, with that frame's attitude and
position; the velocity comes from a generalised least-squares fit of the earlier frames' positions,
with the motion the IMU measured over the window removed first (a free INS from rest), so that
turbulence does not bias the fit. The earlier frames are not used again as updates: the initial
velocity is independent of the measurements that follow. Biases start at zero with the IMU
model's σ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusion.earth import EarthModel
from fusion.error_state import ATT, BA, BG, N_ERROR, POS, VEL, ImuNoise, NominalState, skew
from fusion.errors import FusionError
from fusion.ins import ImuSamples, NavState, Strapdown
from fusion.measurements import CameraRig
from vision.errors import VisionError
from vision.lines import RunwayLines
from vision.runway import Runway
from vision.uncertainty import estimate_pose


@dataclass(frozen=True)
class Initialisation:
    """The filter's start: nominal state, 15x15 error covariance, and the index of the first
    frame that the filter may use as an update (frames before it built the initialisation)."""

    state: NominalState
    covariance: NDArray[np.float64]
    first_frame: int


def bias_covariance(noise: ImuNoise) -> NDArray[np.float64]:
    """Diagonal 15x15 block of the initial bias uncertainty (zeros elsewhere)."""
    P = np.zeros((N_ERROR, N_ERROR))
    P[BA, BA] = np.eye(3) * noise.accel_bias_sigma**2
    P[BG, BG] = np.eye(3) * noise.gyro_bias_sigma**2
    return P


def imu_fix(pose_R_cw: NDArray, pose_p: NDArray, cov6: NDArray, rig: CameraRig
             ) -> tuple[NDArray, NDArray, NDArray]:
    """IMU attitude ``C_b^w``, position and 6x6 covariance [δθ, δp_imu] of one camera fix."""
    C_bw = pose_R_cw.T @ rig.R_cb  # C_c^w C_b^c
    lever_w = C_bw @ rig.lever_arm_b
    # p = p_c - C r: δp = δp_c + [C r]x δθ
    T = np.zeros((6, 6))
    T[0:3, 0:3] = np.eye(3)
    T[3:6, 0:3] = skew(lever_w)
    T[3:6, 3:6] = np.eye(3)
    return C_bw, pose_p - lever_w, T @ cov6 @ T.T


def initialise_from_lines(times: NDArray, lines: Sequence[RunwayLines | None], imu: ImuSamples,
                          rig: CameraRig, runway: Runway, earth: EarthModel, noise: ImuNoise,
                          window_s: float = 1.0, covariance_scale: float = 1.0) -> Initialisation:
    """Initial state from the first frames' full solves (module docstring).

    ``times`` are the frames' exposure times on the IMU clock. Raises :class:`FusionError` when no
    window of at least three solvable frames exists within the IMU's span.
    """
    fixes: list[tuple[int, float, NDArray, NDArray, NDArray]] = []
    for k, (t, obs) in enumerate(zip(times, lines, strict=True)):
        if obs is None or not (imu.t[0] <= t <= imu.t[-1]):
            continue
        try:
            est = estimate_pose(obs, rig.camera, runway)
        except VisionError:
            continue
        fixes.append((k, float(t), *imu_fix(est.pose.R_cw, est.pose.position_w,
                                             est.covariance, rig)))
        if len(fixes) >= 3 and t - fixes[0][1] >= window_s:
            break
    else:
        raise FusionError(
            f"vision initialisation needs at least 3 solvable frames over {window_s:g} s within "
            f"the IMU data; found {len(fixes)}")
    first, last = fixes[:-1], fixes[-1]
    velocity, velocity_cov = _velocity_fit(first, last, imu, earth)
    k_last, t_last, C_bw, p_imu, cov6 = last
    state = NominalState(t_last, p_imu, velocity, Rotation.from_matrix(C_bw).as_quat(),
                         np.zeros(3), np.zeros(3))
    P = bias_covariance(noise)
    cov6 = covariance_scale * cov6
    P[ATT, ATT] = cov6[0:3, 0:3]
    P[ATT, POS] = cov6[0:3, 3:6]
    P[POS, ATT] = cov6[3:6, 0:3]
    P[POS, POS] = cov6[3:6, 3:6]
    P[VEL, VEL] = velocity_cov
    return Initialisation(state, P, k_last + 1)


def _velocity_fit(first: list, last: tuple, imu: ImuSamples, earth: EarthModel
                  ) -> tuple[NDArray, NDArray]:
    """Velocity at the last fix and its covariance from the earlier fixes (module docstring)."""
    t0 = first[0][1]
    times = np.array([f[1] for f in first] + [last[1]])
    t, gyro, accel, index = imu.with_times(times)
    span = slice(index[0], index[-1] + 1)
    # the motion the IMU measured from rest at t0, with the first fix's attitude
    rest = NavState.from_rotation(t0, np.zeros(3), np.zeros(3), Rotation.from_matrix(first[0][2]))
    track = Strapdown(earth).integrate(rest, ImuSamples(t[span], gyro[span], accel[span]))
    at = index - index[0]
    motion_p, motion_v = track.position_w[at], track.velocity_w[at]
    # p_i - motion_i = p0 + v0 (t_i - t0): generalised least squares, each fix's own covariance
    info = np.zeros((6, 6))
    rhs = np.zeros(6)
    for i, (_, ti, _, p_i, cov6) in enumerate(first):
        A = np.hstack([np.eye(3), (ti - t0) * np.eye(3)])
        W = np.linalg.inv(cov6[3:6, 3:6])
        info += A.T @ W @ A
        rhs += A.T @ W @ (p_i - motion_p[i])
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError as exc:
        raise FusionError("vision initialisation: the velocity fit is singular") from exc
    v0 = (cov @ rhs)[3:6]
    return v0 + motion_v[-1], cov[3:6, 3:6]
