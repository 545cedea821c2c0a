"""Measurement models of the error-state filter, behind one small interface.

A measurement holds its data for all its epochs and, asked at one epoch with the predicted nominal
state, returns the innovation ``y = z - h(x)``, ``H = ∂h/∂δx`` and ``R``
(:class:`MeasurementMatrices`), as pyins's ``Measurement.compute_matrices`` does: adding a model
never changes the filter loop. The error state is that of :mod:`fusion.error_state`.

* :class:`LinePosition` (``"line-position"``, the paper's design): the camera position solved from
  the three lines (eqs. 19-21, threshold anchoring) with the filter's *predicted* attitude instead
  of the image's, moved to the IMU through the lever arm. The solve depends on that attitude, so
  ``H`` has an attitude block; it is linearised on the runway projected with the predicted pose.
* :class:`RunwayLineResiduals` (``"lines"``, tightly coupled): every observed line (edges,
  threshold, far end) against the image of its surveyed segment under the predicted pose, as an
  angle and an offset at the line's own reference point (the residual of :mod:`vision.refine`),
  with an analytic ``H``.
* :class:`AttitudeFixes` (``"attitude"``): an external INS/AHRS attitude ``C_b^w`` with covariance.

Derivations: ``docs/conventions.md`` § "Error-state filter".
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusion.error_state import ATT, N_ERROR, POS, NominalState, cross, skew
from fusion.errors import FusionError
from vision.camera import Camera
from vision.errors import VisionError
from vision.lines import ImageLine, RunwayLines
from vision.pose import solve_position
from vision.runway import LINE_CORNERS, Runway
from vision.uncertainty import position_jacobians


class MeasurementUnavailable(Exception):
    """A frame that yields no measurement (no lines, degenerate geometry); ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class MeasurementMatrices:
    """``y`` (m,), ``H`` (m, 15) and ``R`` (m, m) of one update."""

    innovation: NDArray[np.float64]
    H: NDArray[np.float64]
    R: NDArray[np.float64]


@dataclass(frozen=True)
class CameraRig:
    """The camera and its mounting on the IMU.

    ``R_cb = C_b^c`` maps body (IMU) vectors to the camera frame; ``lever_arm_b`` is the camera
    centre in the body frame, metres. The body frame is the IMU's own, whatever its axes (FRD,
    FLU, ...): nothing here assumes one.
    """

    camera: Camera
    R_cb: NDArray[np.float64]
    lever_arm_b: NDArray[np.float64]

    def __post_init__(self) -> None:
        R = np.asarray(self.R_cb, float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or \
                not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise FusionError("R_cb must be a finite 3x3 rotation matrix")
        lever = np.asarray(self.lever_arm_b, float).reshape(-1)
        if lever.shape != (3,) or not np.all(np.isfinite(lever)):
            raise FusionError("lever_arm_b must be 3 finite numbers")
        object.__setattr__(self, "R_cb", R)
        object.__setattr__(self, "lever_arm_b", lever)

    def camera_pose(self, state: NominalState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(R_cw = C_w^c, camera centre in w)`` of the nominal IMU state."""
        C_bw = state.C_bw
        return self.R_cb @ C_bw.T, state.position_w + C_bw @ self.lever_arm_b


class Measurement(ABC):
    """Data of one sensor over all its epochs; ``times`` are the measurement instants (IMU clock)."""

    kind: ClassVar[str]
    times: NDArray[np.float64]

    @abstractmethod
    def compute_matrices(self, index: int, state: NominalState) -> MeasurementMatrices:
        """Innovation, ``H`` and ``R`` at epoch ``index`` from the predicted ``state``; raises
        :class:`MeasurementUnavailable` when the epoch has nothing to offer."""


def _times(times: ArrayLike, n: int, what: str) -> NDArray[np.float64]:
    t = np.asarray(times, float).reshape(-1)
    if len(t) != n:
        raise FusionError(f"{what}: {len(t)} times for {n} observations")
    if not np.all(np.isfinite(t)):
        raise FusionError(f"{what}: non-finite measurement time")
    return t


def _lever_block(C_bw: NDArray, lever_b: NDArray) -> NDArray:
    """``[C r]x``: with ``p_c = p + C r``, ``δp_c = δp - [C r]x δθ``."""
    return skew(C_bw @ lever_b)


Linearization = Literal["predicted", "measured"]


class LinePosition(Measurement):
    """Camera position from the three runway lines with the predicted attitude (eqs. 19-21).

    With ``C_true = exp([δθ]x) C`` the solve made with the predicted attitude is, to first order,
    ``z = p_c,true - J_att δθ + J_lines n_lines`` where ``J_att`` is
    :func:`vision.uncertainty.position_jacobians`' attitude block (it maps an attitude error of
    its *input* to ``p_true - p_solved``). Moved to the IMU (``z_imu = z - C r``) and with
    ``p_c,true = p + δp - [C r]x δθ``:

        y = z_imu - p = δp - ([C r]x + J_att) δθ + J_lines n,   R = J_lines Σ_lines J_linesᵀ.

    ``linearize="predicted"`` evaluates both Jacobians on the runway's lines projected with the
    predicted pose (carrying the measured lines' covariances); ``"measured"`` on the noisy lines
    themselves, which invents attitude observability at long range (kept for the test that shows
    it). ``noise_scale`` multiplies the lines' σ.
    """

    kind = "line-position"

    def __init__(self, times: ArrayLike, lines: Sequence[RunwayLines | None], rig: CameraRig,
                 runway: Runway, linearize: Linearization = "predicted",
                 noise_scale: float = 1.0) -> None:
        if linearize not in ("predicted", "measured"):
            raise FusionError(f"linearize must be 'predicted' or 'measured', got {linearize!r}")
        self.times = _times(times, len(lines), "line-position")
        self.lines = list(lines)
        self.rig, self.runway = rig, runway
        self.linearize = linearize
        self.noise_scale = float(noise_scale)

    def compute_matrices(self, index: int, state: NominalState) -> MeasurementMatrices:
        lines = self.lines[index]
        if lines is None:
            raise MeasurementUnavailable("no runway lines in this frame")
        camera, runway = self.rig.camera, self.runway
        R_cw, p_cam = self.rig.camera_pose(state)
        C_bw = state.C_bw
        try:
            z = solve_position(lines, camera, runway, R_cw)
            at = lines if self.linearize == "measured" else _predicted_lines(lines, camera,
                                                                             runway, R_cw, p_cam)
            J_lines, J_att = position_jacobians(at, camera, runway, R_cw)
        except VisionError as exc:
            raise MeasurementUnavailable(str(exc)) from exc
        H = np.zeros((3, N_ERROR))
        H[:, POS] = np.eye(3)
        H[:, ATT] = -(_lever_block(C_bw, self.rig.lever_arm_b) + J_att)
        R = (self.noise_scale**2) * (J_lines @ lines.line_covariance() @ J_lines.T)
        y = z - C_bw @ self.rig.lever_arm_b - state.position_w
        return MeasurementMatrices(y, H, R)


def _predicted_lines(measured: RunwayLines, camera: Camera, runway: Runway, R_cw: NDArray,
                     p_cam: NDArray) -> RunwayLines:
    """The runway's triangle under the predicted pose, each line with the measured covariance.

    A segment ``X_1 X_2`` images as ``l = K^-T R_cw ((X_1 - p) x (X_2 - p))`` (the same lines as
    :func:`vision.pose.lines_from_pose`, without its checks: the filter calls this every frame).
    """
    to_image = np.linalg.inv(camera.K).T @ R_cw
    out = []
    for name in ("left", "right", "threshold"):
        i, j = LINE_CORNERS[name]
        seen = getattr(measured, name)
        l = to_image @ cross(runway.corners_w[i] - p_cam, runway.corners_w[j] - p_cam)
        # orient like the measured line so that its (θ, ρ) covariance applies as it is
        if l[:2] @ seen.coeffs[:2] < 0:
            l = -l
        out.append(ImageLine(l, seen.cov))
    return RunwayLines(*out)


class RunwayLineResiduals(Measurement):
    """Tightly coupled: each observed line against the image of its surveyed runway segment.

    For line ``i`` with reference point ``c`` (where its angle and offset errors decouple,
    :meth:`vision.lines.ImageLine.local_uncertainty`) the measurement is
    ``[θ_obs, 0]`` and the prediction ``h = [θ_pred, dist(c, predicted line)]``. The predicted
    line is ``l = K^-T n`` with ``n = R_cw (d_1 x d_2)``, ``d_j = X_j - p_c`` the surveyed ends
    seen from the camera; with ``C_c^w,true = exp([δθ]x) C_c^w``,
    ``δn = R_cw ([d_1 x d_2]x δθ + [X_2 - X_1]x δp_c)``, chained through ``θ`` and the distance
    (``docs/conventions.md``). Angle and offset are independent with the line's σ
    (``noise_scale`` multiplies them).
    """

    kind = "lines"

    def __init__(self, times: ArrayLike, lines: Sequence[RunwayLines | None], rig: CameraRig,
                 runway: Runway, noise_scale: float = 1.0) -> None:
        self.times = _times(times, len(lines), "lines")
        self.lines = list(lines)
        self.rig, self.runway = rig, runway
        self.noise_scale = float(noise_scale)
        self._K_inv_T = np.linalg.inv(rig.camera.K).T

    def compute_matrices(self, index: int, state: NominalState) -> MeasurementMatrices:
        lines = self.lines[index]
        if lines is None:
            raise MeasurementUnavailable("no runway lines in this frame")
        R_cw, p_cam = self.rig.camera_pose(state)
        C_bw = state.C_bw
        lever = _lever_block(C_bw, self.rig.lever_arm_b)
        observed = lines.items()
        m = 2 * len(observed)
        y, H, sigma = np.empty(m), np.zeros((m, N_ERROR)), np.empty(m)
        for k, (name, line) in enumerate(observed):
            if line.cov is None:
                raise MeasurementUnavailable(f"the {name} line carries no covariance")
            point, s_angle, s_offset = line.local_uncertainty()
            i, j = LINE_CORNERS[name]
            h, dh_dtheta, dh_dp = _line_prediction(
                self._K_inv_T, R_cw, p_cam, self.runway.corners_w[i], self.runway.corners_w[j],
                line.coeffs[:2], np.append(point, 1.0))
            y[2 * k] = math.remainder(line.theta - h[0], 2.0 * math.pi)
            y[2 * k + 1] = -h[1]
            H[2 * k: 2 * k + 2, POS] = dh_dp
            H[2 * k: 2 * k + 2, ATT] = dh_dtheta - dh_dp @ lever
            sigma[2 * k: 2 * k + 2] = (s_angle, s_offset)
        R = np.diag((self.noise_scale * sigma) ** 2)
        return MeasurementMatrices(y, H, R)


def _line_prediction(K_inv_T: NDArray, R_cw: NDArray, p_cam: NDArray, X1: NDArray, X2: NDArray,
                     observed_normal: NDArray, ref_point: NDArray
                     ) -> tuple[NDArray, NDArray, NDArray]:
    """``h = [θ, dist(ref_point)]`` of the predicted image of segment ``X1 X2`` and its Jacobians
    with respect to the world attitude error and the camera position error (each 2x3)."""
    m_w = cross(X1 - p_cam, X2 - p_cam)
    l = K_inv_T @ (R_cw @ m_w)
    # the predicted line's orientation follows the observed one (θ then compares directly)
    flip = 1.0 if l[:2] @ observed_normal >= 0 else -1.0
    l = flip * l
    dl_dtheta = flip * (K_inv_T @ R_cw @ skew(m_w))
    dl_dp = flip * (K_inv_T @ R_cw @ skew(X2 - X1))
    s2 = l[0] ** 2 + l[1] ** 2
    s = math.sqrt(s2)
    if s < 1e-12:
        raise MeasurementUnavailable("a runway segment is seen end-on (its image is a point)")
    theta = math.atan2(l[1], l[0])
    lc = float(l @ ref_point)
    dtheta = np.array([-l[1], l[0], 0.0]) / s2
    ddist = ref_point / s - lc * np.array([l[0], l[1], 0.0]) / (s2 * s)
    J = np.vstack([dtheta, ddist])
    return np.array([theta, lc / s]), J @ dl_dtheta, J @ dl_dp


class AttitudeFixes(Measurement):
    """External attitude ``C_b^w`` (e.g. an aircraft INS/AHRS) with its 3x3 covariance of the
    world-frame error. ``y = log(C_meas Cᵀ)``, ``H = [0 0 I 0 0]``."""

    kind = "attitude"

    def __init__(self, times: ArrayLike, quaternions: ArrayLike, covariances: ArrayLike) -> None:
        q = np.asarray(quaternions, float).reshape(-1, 4)
        cov = np.asarray(covariances, float).reshape(-1, 3, 3)
        self.times = _times(times, len(q), "attitude")
        if len(cov) != len(q):
            raise FusionError(f"attitude: {len(cov)} covariances for {len(q)} quaternions")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(cov))):
            raise FusionError("attitude: non-finite quaternion or covariance")
        self.rotations = Rotation.from_quat(q)
        self.covariances = cov

    def compute_matrices(self, index: int, state: NominalState) -> MeasurementMatrices:
        y = (self.rotations[index] * state.rotation.inv()).as_rotvec()
        H = np.zeros((3, N_ERROR))
        H[:, ATT] = np.eye(3)
        return MeasurementMatrices(y, H, self.covariances[index])
