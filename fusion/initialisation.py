"""Initial state and covariance of the filter.

From vision (:func:`initialise_from_lines`): the paper's full solve of the frames in the first
``window`` seconds (``vision.uncertainty.estimate_pose``, attitude and position with their 6x6
covariance). The filter starts at the last frame of the window with attitude, position and
velocity from a generalised least-squares fit over *all* the window's fixes, the motion the IMU
measured over the window (a free INS from rest) carrying each fix to that epoch, so that
turbulence does not bias the fit and the attitude's σ shrinks with the number of frames (one frame
at 4 km knows the roll only to ~2°). The window's frames are not used again as updates: the
initial state is independent of the measurements that follow. Biases start at zero with the IMU
model's σ.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp
from scipy.stats import chi2

from fusion.earth import EarthModel
from fusion.error_state import (
    ATT,
    BA,
    BG,
    N_ERROR,
    POS,
    VEL,
    ImuNoise,
    NominalState,
    inject,
    reset_jacobian,
    skew,
)
from fusion.errors import FusionError
from fusion.ins import ImuSamples, NavState, Strapdown
from fusion.line_bias import N_LINE_BIAS as N_BIAS_COMPONENTS
from fusion.line_bias import moved_lines
from fusion.measurements import CameraRig
from vision.errors import VisionError
from vision.lines import RunwayLines
from vision.runway import Runway
from vision.uncertainty import estimate_pose


@dataclass(frozen=True)
class Initialisation:
    """The filter's start: nominal state, 15x15 error covariance, and the index of the first
    frame that the filter may use as an update (frames before it built the initialisation).

    ``time_sensitivity`` (15,), for a start solved from frames: how the state moves if every
    frame's time is off by the same ``δt`` (``∂x̂/∂t``, error-state layout), which correlates its
    errors with the camera-IMU time offset (:func:`fusion.time_offset.correlate_initial_state`).
    ``line_sensitivity`` (15, 6) likewise for errors common to the window's lines
    (``∂x̂/∂b`` for the components of :mod:`fusion.line_bias`, in each line's σ), which
    correlates them with the lines' correlated errors where those are states
    (:meth:`fusion.line_bias.CorrelatedLineErrors.correlate_start`).
    """

    state: NominalState
    covariance: NDArray[np.float64]
    first_frame: int
    time_sensitivity: NDArray[np.float64] | None = None
    line_sensitivity: NDArray[np.float64] | None = None


def bias_covariance(noise: ImuNoise) -> NDArray[np.float64]:
    """Diagonal 15x15 block of the initial bias uncertainty (zeros elsewhere)."""
    P = np.zeros((N_ERROR, N_ERROR))
    P[BA, BA] = np.eye(3) * noise.accel_bias_sigma**2
    P[BG, BG] = np.eye(3) * noise.gyro_bias_sigma**2
    return P


def imu_fix(lines: RunwayLines, rig: CameraRig, runway: Runway
            ) -> tuple[NDArray, NDArray, NDArray] | None:
    """One frame solved on its own (the paper's P3P solution with its covariance) and moved to
    the IMU: ``C_b^w``, IMU position and the 6x6 covariance [δθ, δp_imu]; None when the lines do
    not solve."""
    try:
        est = estimate_pose(lines, rig.camera, runway)
    except VisionError:
        return None
    C_bw = est.pose.R_cw.T @ rig.R_cb  # C_c^w C_b^c
    lever_w = C_bw @ rig.lever_arm_b
    # p = p_c - C r: δp = δp_c + [C r]x δθ
    T = np.eye(6)
    T[3:6, 0:3] = skew(lever_w)
    return C_bw, est.pose.position_w - lever_w, T @ est.covariance @ T.T


def initialise_from_lines(times: NDArray, lines: Sequence[RunwayLines | None], imu: ImuSamples,
                          rig: CameraRig, runway: Runway, earth: EarthModel, noise: ImuNoise,
                          window_s: float = 1.0, covariance_scale: float = 1.0,
                          inflate_by_scatter: bool = True) -> Initialisation:
    """Initial state from the first frames' full solves (module docstring).

    ``times`` are the frames' exposure times on the IMU clock. The window is the first stretch
    of at least three solvable frames spanning ``window_s`` within ``2 window_s``. Raises
    :class:`FusionError` when there is none within the IMU's span. The start's covariance is
    the window fit's times ``covariance_scale``, its attitude widened where the fixes'
    attitudes scatter more than it says (``inflate_by_scatter``: :func:`_inflated`).
    """
    fixes: list[tuple[int, float, NDArray, NDArray, NDArray]] = []
    for k, (t, obs) in enumerate(zip(times, lines, strict=True)):
        if obs is None or not (imu.t[0] <= t <= imu.t[-1]):
            continue
        fix = imu_fix(obs, rig, runway)
        if fix is None:
            continue
        fixes.append((k, float(t), *fix))
        # one stretch of frames: fixes before a gap would be fitted to one motion with those
        # seconds after it (a lost lock, or a false one before the runway)
        while t - fixes[0][1] > 2.0 * window_s:
            fixes.pop(0)
        if len(fixes) >= 3 and t - fixes[0][1] >= window_s:
            break
    else:
        raise FusionError(
            f"vision initialisation needs at least 3 solvable frames spanning {window_s:g} s "
            f"within {2 * window_s:g} s, inside the IMU data; there are none")
    C_bw, position, velocity, cov9, scatter = _window_fit(fixes, imu, earth)
    if inflate_by_scatter:
        cov9 = _inflated(cov9, scatter)
    k_last, t_last = fixes[-1][0], fixes[-1][1]
    state = NominalState(t_last, position, velocity, Rotation.from_matrix(C_bw).as_quat(),
                         np.zeros(3), np.zeros(3))
    P = bias_covariance(noise)
    blocks = (ATT, POS, VEL)
    for i, a in enumerate(blocks):
        for j, b in enumerate(blocks):
            P[a, b] = covariance_scale * cov9[3 * i: 3 * i + 3, 3 * j: 3 * j + 3]
    # frames all taken δt later than stamped move the fit's position by v δt and its attitude by
    # the window's mean world-frame rate times δt (each fix weighs the same)
    sensitivity = np.zeros(N_ERROR)
    sensitivity[POS] = velocity
    gyro_at = imu.with_times(np.array([f[1] for f in fixes]))
    sensitivity[ATT] = np.mean([f[2] @ g for f, g in zip(fixes, gyro_at[1][gyro_at[3]],
                                                           strict=True)], axis=0)
    return Initialisation(state, P, k_last + 1, sensitivity,
                          _line_sensitivity(lines[k_last], rig, runway, fixes[-1][2]))


def _line_sensitivity(lines: RunwayLines, rig: CameraRig, runway: Runway, C_ref: NDArray,
                      step: float = 0.05) -> NDArray[np.float64]:
    """``∂x̂/∂b`` (15, 6) of the start for errors ``b`` common to the window's lines, by central
    differences of the last frame's solve (:func:`imu_fix`; the window's geometry barely changes,
    and an error common to every fix moves their fit's attitude and position by as much, its
    velocity not). Columns of a line the frame does not have, or of a solve that fails, are
    zero. ``C_ref`` is the frame's own solved ``C_b^w``."""
    S = np.zeros((N_ERROR, N_BIAS_COMPONENTS))
    for j in range(N_BIAS_COMPONENTS):
        ends = []
        for sign in (1.0, -1.0):
            b = np.zeros(N_BIAS_COMPONENTS)
            b[j] = sign * step
            ends.append(imu_fix(moved_lines(lines, b), rig, runway))
        if ends[0] is None or ends[1] is None:
            continue
        (C_p, p_p, _), (C_m, p_m, _) = ends
        # δθ in w: C = exp([δθ]x) C_ref
        S[ATT, j] = (Rotation.from_matrix(C_p @ C_ref.T).as_rotvec()
                     - Rotation.from_matrix(C_m @ C_ref.T).as_rotvec()) / (2 * step)
        S[POS, j] = (p_p - p_m) / (2 * step)
    return S


def with_external_attitude(initial: Initialisation, times: NDArray, quaternions: NDArray,
                           covariances: NDArray, max_gap_s: float = 0.5) -> Initialisation | None:
    """The vision start fused with an external attitude ``C_b^w`` (an aircraft INS/AHRS) at its
    epoch: a Kalman update of the whole start on ``y = log(C_ext Cᵀ)``, ``H = [0, 0, I, 0, 0]``, so
    that the position and velocity, correlated with the image attitude, move with it. The
    external attitude is interpolated (slerp) between the two fixes around the start, at most
    ``max_gap_s`` apart, with the larger of their covariances; None when no such pair exists."""
    t0 = initial.state.time
    times = np.asarray(times, float)
    j = int(np.searchsorted(times, t0, side="right"))  # times[j - 1] <= t0 < times[j]
    if not (1 <= j < len(times)) or times[j] - times[j - 1] > max_gap_s:
        return None
    pair = Rotation.from_quat(np.asarray(quaternions, float)[[j - 1, j]])
    C_ext = Slerp(times[[j - 1, j]], pair)([t0])[0]
    cov = np.asarray(covariances, float)[[j - 1, j]]
    R = cov[int(np.argmax([np.trace(c) for c in cov]))]
    P = initial.covariance
    y = (C_ext * initial.state.rotation.inv()).as_rotvec()
    S = P[ATT, ATT] + R
    K = np.linalg.solve(S, P[ATT, :]).T  # P Hᵀ S⁻¹
    dx = K @ y
    I_KH = np.eye(N_ERROR)
    I_KH[:, ATT] -= K
    P = I_KH @ P @ I_KH.T + K @ R @ K.T
    G = reset_jacobian(dx[ATT])
    x = inject(initial.state.vector(), dx)
    # the external attitude does not depend on the frames' times: their sensitivity is carried
    # through the update (and the reset) like an error
    sensitivity = (None if initial.time_sensitivity is None
                   else G @ I_KH @ initial.time_sensitivity)
    lines = None if initial.line_sensitivity is None else G @ I_KH @ initial.line_sensitivity
    return Initialisation(NominalState.from_vector(t0, x), G @ P @ G.T, initial.first_frame,
                          sensitivity, lines)


def _window_fit(fixes: list, imu: ImuSamples, earth: EarthModel, iterations: int = 2
                ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Attitude, position and velocity at the last fix, and their 9x9 covariance
    ``[δθ, δp, δv]``, from every fix of the window (generalised least squares).

    The IMU over the window, integrated from rest (``D(t)``, ``D'(t)``, ``Δ_i = C(t_e)ᵀ C(t_i)``),
    carries each fix ``i`` to the last epoch ``e``: its attitude observes
    ``log(C_i (C_e Δ_i)ᵀ) = δθ_e`` and its position ``p_i = p_e - τ_i v_e + D'_e τ_i - D_e + D_i``
    (``τ_i = t_e - t_i``), with the fix's attitude and position covariances (not their cross
    term: see the comment below). The integration from rest uses the current attitude estimate; a
    second pass removes its tilt's effect on ``D``.
    """
    times = np.array([f[1] for f in fixes])
    t, gyro, accel, index = imu.with_times(times)
    span = slice(index[0], index[-1] + 1)
    samples = ImuSamples(t[span], gyro[span], accel[span])
    at = index - index[0]
    C_e = fixes[-1][2]
    C_start = fixes[0][2]
    for _pass in range(iterations):
        rest = NavState.from_rotation(times[0], np.zeros(3), np.zeros(3),
                                      Rotation.from_matrix(C_start))
        track = Strapdown(earth).integrate(rest, samples)
        C_ins = track.rotation[at].as_matrix()
        D, Dv = track.position_w[at], track.velocity_w[at]
        info = np.zeros((9, 9))
        rhs = np.zeros(9)
        z_att = []
        # one weight for all: each fix's covariance is evaluated at its own noisy solution, and a
        # fix that noise makes look nearer looks more certain, so weighing by it biases the mean
        # (pitch, at 4 km); over the window the geometry barely changes
        cov6 = np.mean([f[4] for f in fixes], axis=0)
        for i, (_frame, t_i, C_i, p_i, _cov) in enumerate(fixes):
            tau = times[-1] - t_i
            delta = C_ins[-1].T @ C_ins[i]
            A = np.zeros((6, 9))
            A[0:3, 0:3] = np.eye(3)
            A[3:6, 3:6] = np.eye(3)
            A[3:6, 6:9] = -tau * np.eye(3)
            z = np.concatenate([Rotation.from_matrix(C_i @ (C_e @ delta).T).as_rotvec(),
                                p_i - (Dv[-1] * tau - D[-1] + D[i])])
            z_att.append(z[0:3])
            # attitude and position weighed apart: at long range a fix's pitch and along-track
            # errors correlate near -1 in the first-order covariance while the true relation is
            # already curved at the errors' size, and a joint fit amplifies that (docs/paper-notes.md)
            W = np.zeros((6, 6))
            W[0:3, 0:3] = np.linalg.inv(cov6[0:3, 0:3])
            W[3:6, 3:6] = np.linalg.inv(cov6[3:6, 3:6])
            info += A.T @ W @ A
            rhs += A.T @ W @ z
        try:
            cov = np.linalg.inv(info)
        except np.linalg.LinAlgError as exc:
            raise FusionError("vision initialisation: the window fit is singular") from exc
        u = cov @ rhs
        scatter = _attitude_scatter(np.array(z_att) - u[0:3], cov6[0:3, 0:3])
        C_e = Rotation.from_rotvec(u[0:3]).as_matrix() @ C_e
        # the attitude at the window's start, for the next pass's integration from rest
        C_start = C_e @ C_ins[-1].T @ C_ins[0]
    return C_e, u[3:6], u[6:9], cov, scatter


#: the window fit's attitude residuals must exceed this χ² quantile before the start's attitude
#: is widened by them (:func:`_inflated`): fixes that scatter as their covariance says leave it
#: alone, but for one start in a hundred
SCATTER_PROBABILITY = 0.99


def _inflated(cov9: NDArray, scatter: tuple[float, int]) -> NDArray[np.float64]:
    """The window fit's 9x9 ``[δθ, δp, δv]`` covariance with its attitude rows and columns
    widened by the attitude residuals' a posteriori variance factor (``χ² / dof``, ``scatter``)
    where their χ² exceeds :data:`SCATTER_PROBABILITY`'s quantile. Fixes whose attitudes
    scatter more than their covariance says (hazy edges' angles, overconfident) widen the
    start's attitude by as much; fixes that scatter less never narrow it (the lines' errors
    shared by the window's frames do not show in their scatter). The position's residuals are
    left to the restarts: a window that spans a jump (a false runway, then the real one) fits
    the IMU's motion badly, and a start widened by it would follow the jump instead of being
    refused (``tests/test_filter.py::test_a_start_on_a_false_runway_is_abandoned``)."""
    chi, dof = scatter
    factor = chi / dof if chi > chi2.ppf(SCATTER_PROBABILITY, dof) else 1.0
    d = np.ones(9)
    d[0:3] = math.sqrt(factor)
    return cov9 * np.outer(d, d)


def _attitude_scatter(residuals: NDArray, cov_att: NDArray) -> tuple[float, int]:
    """The window fit's attitude residuals' (n, 3) χ² against the fixes' attitude covariance
    and its degrees of freedom (3n - 3): χ² / dof is about 1 when the fixes' attitudes scatter
    as their covariance says."""
    chi = float(np.einsum("ni,ij,nj->", residuals, np.linalg.inv(cov_att), residuals))
    return chi, 3 * len(residuals) - 3
