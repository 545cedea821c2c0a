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

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusion import _line_position, line_bias
from fusion.error_state import ATT, N_ERROR, POS, NominalState, skew
from fusion.errors import FusionError
from vision.camera import Camera
from vision.errors import VisionError
from vision.lines import RunwayLines
from vision.pose import MESSAGES, Status
from vision.runway import LINE_CORNERS, Runway


class MeasurementUnavailable(Exception):
    """A frame that yields no measurement (no lines, degenerate geometry); ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class MeasurementMatrices:
    """``y`` (m,), ``H`` (m, 15) and ``R`` (m, m) of one update; for a model of the runway lines,
    ``line_errors`` (m, 6): ``∂h/∂b``, how its prediction moves with the lines' correlated error
    components (:mod:`fusion.line_bias`), which the filter uses where those are states."""

    innovation: NDArray[np.float64]
    H: NDArray[np.float64]
    R: NDArray[np.float64]
    line_errors: NDArray[np.float64] | None = None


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
PositionSolve = Literal["linearized", "closed-form"]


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

    A frame whose threshold is out of view (the last metres, over the runway) still has its two
    edges: with the attitude known they place the camera on a line along the runway, so the fix
    is the cross-track and height part of ``y`` (``P = [x_r z_r]ᵀ`` of the runway's rectangle
    frame): ``P y, P H, P R Pᵀ``. Exact, because the threshold's columns of ``J_lines`` move
    the along-track component only (the edges' planes contain the runway's direction).

    ``solve="closed-form"`` takes ``z`` from eqs. 19-21 on the measured lines as printed. Beyond
    ~2 km that solve is biased (its second-order term in the line errors) and a filter that
    averages hundreds of fixes ends below the bias (``docs/paper-notes.md``). ``"linearized"``
    (default) is the same solve linearised about the predicted lines, its Gauss-Newton step:
    ``y = J_lines (l_meas - l_pred)`` with ``(θ, ρ)`` differences, which has no such bias and,
    as the predicted lines come from the surveyed corners, none of the closed form's rectangle
    model error on a surveyed runway either.
    """

    kind = "line-position"

    def __init__(self, times: ArrayLike, lines: Sequence[RunwayLines | None], rig: CameraRig,
                 runway: Runway, linearize: Linearization = "predicted",
                 noise_scale: float = 1.0, solve: PositionSolve = "linearized") -> None:
        if linearize not in ("predicted", "measured"):
            raise FusionError(f"linearize must be 'predicted' or 'measured', got {linearize!r}")
        if solve not in ("linearized", "closed-form"):
            raise FusionError(f"solve must be 'linearized' or 'closed-form', got {solve!r}")
        self.solve = solve
        self.times = _times(times, len(lines), "line-position")
        self.lines = list(lines)
        self.rig, self.runway = rig, runway
        self.linearize = linearize
        self.noise_scale = float(noise_scale)
        self.unpacked = _UnpackedLines(self.lines)
        camera = rig.camera
        #: the camera, mounting and runway as the compiled model takes them
        self.geometry = (
            rig.R_cb, rig.lever_arm_b,
            np.array([camera.fx, camera.fy, camera.cx, camera.cy], float),
            np.ascontiguousarray(np.linalg.inv(camera.K).T), np.ascontiguousarray(runway.corners_w),
            np.array([LINE_CORNERS[name] for name in ("left", "right", "threshold")], np.int64),
            np.ascontiguousarray(runway.R_wr), np.asarray(runway.origin_w, float),
            float(runway.half_length), float(runway.half_width))
        self._y, self._H, self._R = np.empty(3), np.empty((3, N_ERROR)), np.empty((3, 3))
        self._H_lines = np.empty((3, line_bias.N_LINE_BIAS))

    def compute_matrices(self, index: int, state: NominalState) -> MeasurementMatrices:
        f = self.unpacked
        if f.reason[index]:
            raise MeasurementUnavailable(f.reason[index])
        y, H, R, L = self._y, self._H, self._R, self._H_lines
        status, rows = _line_position.matrices(
            state.vector(), *self.geometry, f.coeffs[index], f.cov[index], f.reference[index],
            f.sigmas[index], f.seen[index], self.linearize == "measured",
            self.solve == "closed-form", y, H, R, L)
        if status:
            raise MeasurementUnavailable(MESSAGES[Status(status)])
        return MeasurementMatrices(y[:rows].copy(), H[:rows].copy(),
                                   (self.noise_scale**2) * R[:rows, :rows], L[:rows].copy())


class _UnpackedLines:
    """A log's line observations as the arrays the compiled model takes, and per frame the reason
    it has no measurement ("" when it has one)."""

    def __init__(self, lines: Sequence[RunwayLines | None]) -> None:
        n = len(lines)
        self.coeffs = np.zeros((n, 3, 3))
        self.cov = np.zeros((n, 3, 2, 2))
        self.reference = np.zeros((n, 3, 2))
        self.sigmas = np.zeros((n, 3, 2))
        self.seen = np.zeros((n, 3), np.bool_)
        self.reason = [""] * n
        for k, frame in enumerate(lines):
            if frame is None:
                self.reason[k] = "no runway lines in this frame"
                continue
            for i, line in enumerate((frame.left, frame.right, frame.threshold)):
                if line is None:  # a threshold out of view
                    continue
                try:
                    point, s_angle, s_offset = line.local_uncertainty()
                except VisionError as exc:
                    self.reason[k] = str(exc)
                    break
                self.coeffs[k, i], self.cov[k, i] = line.coeffs, line.cov
                self.reference[k, i], self.sigmas[k, i] = point, (s_angle, s_offset)
                self.seen[k, i] = True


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
        observed = lines.items()
        if any(line.cov is None for _, line in observed):
            raise MeasurementUnavailable("a runway line carries no covariance")
        R_cw, p_cam = self.rig.camera_pose(state)
        lever = _lever_block(state.C_bw, self.rig.lever_arm_b)
        local = [line.local_uncertainty() for _, line in observed]
        ends = np.array([LINE_CORNERS[name] for name, _ in observed])
        h, dh_dtheta, dh_dp = _line_predictions(
            self._K_inv_T @ R_cw, p_cam, self.runway.corners_w[ends[:, 0]],
            self.runway.corners_w[ends[:, 1]], np.array([line.coeffs[:2] for _, line in observed]),
            np.array([[*point, 1.0] for point, _, _ in local]))
        m = 2 * len(observed)
        theta_obs = np.array([line.theta for _, line in observed])
        y = np.column_stack([np.remainder(theta_obs - h[:, 0] + np.pi, 2.0 * np.pi) - np.pi,
                             -h[:, 1]]).reshape(m)
        H = np.zeros((m, N_ERROR))
        H[:, POS] = dh_dp.reshape(m, 3)
        H[:, ATT] = (dh_dtheta - dh_dp @ lever).reshape(m, 3)
        sigma = np.array([(s_angle, s_offset) for _, s_angle, s_offset in local]).reshape(m)
        # a line's error is s b in its angle and in its offset along its normal (like rho); the
        # offset row measures minus the distance of the observed line's reference point from the
        # predicted line, so it moves by -s (tests/test_measurements.py moves a line and looks)
        H_lines = np.zeros((m, line_bias.N_LINE_BIAS))
        for i, (name, _) in enumerate(observed):
            if name in line_bias.LINES:
                k = line_bias.LINES.index(name)
                H_lines[2 * i, 2 * k] = sigma[2 * i]
                H_lines[2 * i + 1, 2 * k + 1] = -sigma[2 * i + 1]
        return MeasurementMatrices(y, H, np.diag((self.noise_scale * sigma) ** 2), H_lines)


def _skew_stack(v: NDArray) -> NDArray[np.float64]:
    """``[v_i]x`` for rows ``v_i`` of an (m, 3) array: (m, 3, 3)."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _line_predictions(to_image: NDArray, p_cam: NDArray, X1: NDArray, X2: NDArray,
                      observed_normals: NDArray, ref_points: NDArray
                      ) -> tuple[NDArray, NDArray, NDArray]:
    """``h_i = [θ_i, dist(c_i)]`` (m, 2) of the predicted images of segments ``X1_i X2_i`` and the
    Jacobians (m, 2, 3) with respect to the world attitude error and the camera position error.

    ``to_image = K^-T R_cw``; the predicted line is ``l = to_image m`` with
    ``m = (X1 - p) x (X2 - p)`` and ``δl = to_image ([m]x δθ + [X2 - X1]x δp_c)``.
    """
    m_w = np.cross(X1 - p_cam, X2 - p_cam)
    l = m_w @ to_image.T
    # each predicted line's orientation follows the observed one (θ then compares directly)
    flip = np.where(np.sum(l[:, :2] * observed_normals, axis=1) >= 0, 1.0, -1.0)
    l = l * flip[:, None]
    dl_dtheta = flip[:, None, None] * (to_image @ _skew_stack(m_w))
    dl_dp = flip[:, None, None] * (to_image @ _skew_stack(X2 - X1))
    s2 = l[:, 0] ** 2 + l[:, 1] ** 2
    if np.any(s2 < 1e-24):
        raise MeasurementUnavailable("a runway segment is seen end-on (its image is a point)")
    s = np.sqrt(s2)
    lc = np.sum(l * ref_points, axis=1)
    zeros = np.zeros(len(l))
    d_theta = np.column_stack([-l[:, 1], l[:, 0], zeros]) / s2[:, None]
    d_dist = (ref_points / s[:, None]
              - (lc / (s2 * s))[:, None] * np.column_stack([l[:, 0], l[:, 1], zeros]))
    J = np.stack([d_theta, d_dist], axis=1)  # (m, 2, 3): ∂h/∂l
    h = np.column_stack([np.arctan2(l[:, 1], l[:, 0]), lc / s])
    return h, J @ dl_dtheta, J @ dl_dp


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
