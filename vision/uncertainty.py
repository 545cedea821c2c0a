"""First-order uncertainty of the line-based pose.

Covariances are propagated through the closed form of :mod:`vision.pose` with Jacobians taken by
central differences over the vectorized solver: all perturbed solves of one frame run as a single
batch, so a full covariance costs about as much as a dozen solves.

Error definitions (``docs/conventions.md``): attitude error ``δθ`` is world-frame,
``C_c^w,true = exp([δθ]x) C_c^w,est``; position error is ``p_true - p_est`` in ``w``, metres. A pose
covariance is 6x6 ordered ``[δθ (rad), δp (m)]``. Line covariances are of ``(theta, rho)`` per line
(:class:`vision.lines.ImageLine`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vision._position_kernel import solve_position_jacobians
from vision.camera import Camera
from vision.errors import InvalidInputError
from vision.lines import RunwayLines
from vision.pose import (
    Anchor,
    AttitudeMethod,
    CameraPose,
    Status,
    position_batch,
    raise_for_status,
    solve_attitude_batch,
    solve_pose,
)
from vision.runway import Runway

#: Central-difference steps for (theta [rad], rho [px]) and for attitude [rad].
_STEP_LINE = np.array([1e-6, 1e-3])
_STEP_ATT = 1e-6


@dataclass(frozen=True)
class PoseEstimate:
    """A pose and the 6x6 covariance of its error ``[δθ_w, δp_w]``."""

    pose: CameraPose
    covariance: NDArray[np.float64]

    @property
    def attitude_std(self) -> NDArray[np.float64]:
        return np.sqrt(np.diag(self.covariance)[:3])

    @property
    def position_std(self) -> NDArray[np.float64]:
        return np.sqrt(np.diag(self.covariance)[3:])


def apply_pose_error(R_cw: ArrayLike, position_w: ArrayLike, error: ArrayLike
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The pose ``(R_cw = C_w^c, camera centre in w)`` moved by the error ``[δθ_w, δp_w]`` of
    this module's convention: ``C_c^w <- exp([δθ]x) C_c^w``, ``p <- p + δp``."""
    e = np.asarray(error, float)
    C_wc = Rotation.from_rotvec(e[:3]).as_matrix() @ np.asarray(R_cw, float).T
    return C_wc.T, np.asarray(position_w, float) + e[3:]


def _perturbed_lines(lines: RunwayLines) -> tuple[NDArray, NDArray]:
    """Nominal (3,3) lines and the 12 centrally perturbed copies (12,3,3) in (theta, rho)."""
    nominal = lines.as_array()
    theta = np.arctan2(nominal[:, 1], nominal[:, 0])
    rho = -nominal[:, 2]
    out = np.repeat(nominal[None], 12, axis=0)
    for k in range(6):
        line, param = divmod(k, 2)
        for sgn, row in ((1.0, 2 * k), (-1.0, 2 * k + 1)):
            t, r = theta[line], rho[line]
            if param == 0:
                t = t + sgn * _STEP_LINE[0]
            else:
                r = r + sgn * _STEP_LINE[1]
            out[row, line] = (np.cos(t), np.sin(t), -r)
    return nominal, out


def _central(values: NDArray, steps: NDArray) -> NDArray:
    """Jacobian columns from values at +h/-h pairs laid out as rows (2m, d)."""
    return ((values[0::2] - values[1::2]) / (2.0 * steps[:, None])).T


def _steps_lines() -> NDArray:
    return np.tile(_STEP_LINE, 3)


def pose_jacobian(lines: RunwayLines, camera: Camera, runway: Runway,
                  method: AttitudeMethod = "exact", anchor: Anchor = "threshold",
                  nominal: CameraPose | None = None) -> NDArray:
    """6x6 Jacobian of ``[δθ_w, p_w]`` with respect to the (theta, rho) of left, right, threshold.

    ``nominal`` is the solution at ``lines`` if the caller already has it.
    """
    _, perturbed = _perturbed_lines(lines)
    if nominal is None:
        nominal = solve_pose(lines, camera, runway, method, anchor)
    R_cr, status = solve_attitude_batch(perturbed, camera, method)
    R_cw = runway.from_rectangle_frame(R_cr, np.zeros(3))[0]
    p_w, pstatus = position_batch(perturbed, camera, runway, R_cw, anchor)
    status = np.where(status == Status.OK, pstatus, status)
    for s in status:
        raise_for_status(s)
    dtheta = Rotation.from_matrix(np.swapaxes(R_cw, 1, 2) @ nominal.R_cw).as_rotvec()
    return _central(np.hstack([dtheta, p_w]), _steps_lines())


def estimate_pose(lines: RunwayLines, camera: Camera, runway: Runway,
                  method: AttitudeMethod = "exact", anchor: Anchor = "threshold") -> PoseEstimate:
    """:func:`vision.pose.solve_pose` with the first-order covariance from the line covariances."""
    pose = solve_pose(lines, camera, runway, method, anchor)
    J = pose_jacobian(lines, camera, runway, method, anchor, nominal=pose)
    return PoseEstimate(pose, J @ lines.line_covariance() @ J.T)


def position_jacobians(lines: RunwayLines, camera: Camera, runway: Runway, R_cw: ArrayLike,
                       anchor: Anchor = "threshold") -> tuple[NDArray, NDArray]:
    """Jacobians of the position solved with an external attitude ``R_cw = C_w^c`` (eqs. 19-21).

    Returns ``(J_lines, J_att)``, both mapping *input* errors to the solved position ``p`` in ``w``:

    * ``J_lines`` (3x6): ``∂p/∂(θ, ρ)`` of left, right, threshold;
    * ``J_att`` (3x3): ``∂p/∂ε`` for the attitude input perturbed as ``C_c^w -> exp([ε]x) C_c^w``.
      If the attitude given is off by ``δθ`` (``C_true = exp([δθ]x) C_given``, the convention of
      ``docs/conventions.md``), the solve is off by ``p_true - p_solved = J_att δθ``; a filter whose
      state carries ``δθ`` therefore has ``-J_att`` in its measurement matrix
      (:class:`fusion.measurements.LinePosition`).

    Closed form: each line ``i`` gives ``g_i = n_i · (p - X0_i) = 0`` with ``n_i`` its plane normal
    in the rectangle frame and ``X0_i`` its anchor; so ``dp = -A⁻¹ [dn_i · (p - X0_i)]_i`` with
    ``A`` the rows ``n_i``. A line parameter moves ``n_c = Kᵀ l``; the attitude moves
    ``n_w = R_cwᵀ n_c`` by ``ε x n_w``, giving the rows ``((p - X0_i) x n_w,i)ᵀ`` of ``A J_att``.
    The paper anchoring drops the same components from ``dn`` as from ``n``.
    """
    R_cw = np.asarray(R_cw, float)
    if R_cw.shape != (3, 3) or not np.all(np.isfinite(R_cw)):
        raise InvalidInputError("R_cw must be a finite 3x3 rotation matrix")
    if anchor not in ("threshold", "paper"):
        raise InvalidInputError(f"unknown anchor {anchor!r}: use 'threshold' or 'paper'")
    lines.require_triangle()
    coeffs = np.array([lines.left.coeffs, lines.right.coeffs, lines.threshold.coeffs])
    if not np.all(np.isfinite(coeffs)):
        raise_for_status(Status.NOT_FINITE)
    R_wr = runway.R_wr
    p_r, J_lines_r, J_att_r = np.empty(3), np.empty((3, 6)), np.empty((3, 3))
    status = solve_position_jacobians(camera.fx, camera.fy, camera.cx, camera.cy, R_cw @ R_wr,
                                      coeffs, runway.half_length, runway.half_width,
                                      anchor == "paper", p_r, J_lines_r, J_att_r)
    raise_for_status(status)
    # ε_r = R_wrᵀ ε_w
    return R_wr @ J_lines_r, R_wr @ J_att_r @ R_wr.T


def position_covariance(lines: RunwayLines, camera: Camera, runway: Runway, R_cw: ArrayLike,
                        attitude_cov: ArrayLike | None = None,
                        anchor: Anchor = "threshold") -> NDArray[np.float64]:
    """3x3 covariance of the position solved with an external attitude (e.g. the INS).

    ``attitude_cov`` is the 3x3 covariance of the world-frame attitude error of ``R_cw``; the line
    and attitude errors are taken as independent.
    """
    J_l, J_a = position_jacobians(lines, camera, runway, R_cw, anchor)
    cov = J_l @ lines.line_covariance() @ J_l.T
    if attitude_cov is not None:
        attitude_cov = np.asarray(attitude_cov, float)
        if attitude_cov.shape != (3, 3):
            raise InvalidInputError("attitude_cov must be 3x3")
        cov = cov + J_a @ attitude_cov @ J_a.T
    return cov
