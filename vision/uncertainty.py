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
    p_r, pstatus = position_batch(perturbed, camera, runway, R_cr, anchor)
    status = np.where(status == Status.OK, pstatus, status)
    for s in status:
        raise_for_status(s)
    R_cw, p_w = runway.from_rectangle_frame(R_cr, p_r)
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
    """Jacobians of the position (eqs. 19-21) given an external attitude ``R_cw = C_w^c``.

    Returns ``(J_lines, J_att)``: 3x6 with respect to the lines' (theta, rho) and 3x3 with respect
    to the world-frame attitude error ``δθ`` of ``R_cw``.
    """
    R_cw = np.asarray(R_cw, float)
    if R_cw.shape != (3, 3) or not np.all(np.isfinite(R_cw)):
        raise InvalidInputError("R_cw must be a finite 3x3 rotation matrix")
    nominal, perturbed = _perturbed_lines(lines)
    # attitude perturbations: C_c^w -> exp([±h e_k]x) C_c^w, i.e. R_cw -> R_cw exp(∓h e_k)
    deltas = np.repeat(np.eye(3), 2, axis=0) * np.tile([_STEP_ATT, -_STEP_ATT], 3)[:, None]
    R_att = R_cw @ Rotation.from_rotvec(-deltas).as_matrix()
    all_lines = np.concatenate([perturbed, np.repeat(nominal[None], 6, axis=0)])
    all_R = np.concatenate([np.repeat(R_cw[None], 12, axis=0), R_att]) @ runway.R_wr
    p_r, status = position_batch(all_lines, camera, runway, all_R, anchor)
    for s in status:
        raise_for_status(s)
    p_w = p_r @ runway.R_wr.T
    return _central(p_w[:12], _steps_lines()), _central(p_w[12:], np.full(3, _STEP_ATT))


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
