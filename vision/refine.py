"""Nonlinear least-squares polish of the runway pose over every visible line.

The closed form (:mod:`vision.pose`) uses exactly three lines of the best-fit rectangle. The
refinement minimises the whitened residuals of all observed lines, the far end included when it
is seen, and of detected corners if there are any, against the *surveyed* corners (not the
rectangle), with
``scipy.optimize.least_squares``. It is the maximum-likelihood pose under the lines' Gaussian
(theta, rho) errors, and its covariance is ``(J^T J)^-1`` of the whitened problem.

Each observed line ``i`` is compared with the image of its world segment (two surveyed corners
projected by the ideal camera) about the line's own reference point ``c_i`` (the centroid of a
fitted segment, :meth:`vision.lines.ImageLine.local_uncertainty`):
``r_i = [wrap(θ_pred - θ_obs) / σ_angle, dist(c_i, predicted line) / σ_offset]``. Comparing
``(θ, ρ)`` measured from the image origin instead is biased for short far-away segments (the far
end at long range): ``ρ`` is second-order in the angle error there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vision.camera import Camera
from vision.errors import DegenerateGeometryError, InvalidInputError
from vision.lines import RunwayLines
from vision.pose import CameraPose, solve_pose
from vision.runway import LINE_CORNERS, Runway


@dataclass(frozen=True)
class RefinedPose:
    """Result of :func:`refine_pose`: pose, 6x6 covariance ``[δθ_w, δp_w]``, fit statistics."""

    pose: CameraPose
    covariance: NDArray[np.float64]
    cost: float
    n_residuals: int
    n_evaluations: int
    success: bool


def refine_pose(lines: RunwayLines, camera: Camera, runway: Runway,
                initial: CameraPose | None = None, max_iterations: int = 50,
                corners_px: ArrayLike | None = None, corner_sigma_px: float = 1.0
                ) -> RefinedPose:
    """Maximum-likelihood pose from all observed lines with covariances, and corners if given.

    ``corners_px`` (4, 2) are undistorted pixel corners in the order of
    :data:`vision.runway.CORNER_NAMES` (NaN rows: not seen), with isotropic noise
    ``corner_sigma_px``; each adds its two whitened reprojection residuals. Corner and line errors
    are taken as independent (they are when the corners come from a corner detector, not from
    intersecting the same lines). ``initial`` defaults to the closed-form solution. Poses are
    ``R_cw = C_w^c`` with the camera centre in ``w``.
    """
    observed = lines.items()
    if not lines.has_covariance:
        raise InvalidInputError("refinement weights the lines by their covariance: fit them with sigma_px")
    if initial is None:
        initial = solve_pose(lines, camera, runway)
    K = camera.K
    C0 = Rotation.from_matrix(initial.R_cw.T)
    names = [name for name, _ in observed]
    ends = np.stack([runway.corners_w[list(LINE_CORNERS[n])] for n in names])  # (m, 2, 3)
    obs_theta = np.array([line.theta for _, line in observed])
    obs_normal = np.array([line.coeffs[:2] for _, line in observed])
    local = [line.local_uncertainty() for _, line in observed]
    ref_points = np.array([np.append(point, 1.0) for point, _, _ in local])
    sigmas = np.array([[s_angle, s_offset] for _, s_angle, s_offset in local])

    seen = np.zeros(4, bool)
    corners = np.zeros((0, 2))
    if corners_px is not None:
        corners = np.asarray(corners_px, float).reshape(4, 2)
        seen = np.all(np.isfinite(corners), axis=1)
        corners = corners[seen]
        if not corner_sigma_px > 0:
            raise InvalidInputError("corner_sigma_px must be positive")
    corners_w = runway.corners_w[seen]
    n_res = 2 * len(names) + 2 * len(corners)

    def residuals(x: NDArray) -> NDArray:
        C = Rotation.from_rotvec(x[:3]) * C0
        Xc = C.inv().apply((ends - x[3:]).reshape(-1, 3)).reshape(-1, 2, 3)
        Xk = C.inv().apply(corners_w - x[3:]) if len(corners) else np.zeros((0, 3))
        if np.any(Xc[:, :, 2] <= 0) or np.any(Xk[:, 2] <= 0):
            # a segment end behind the camera: no image line; a large finite residual steers away
            return np.full(n_res, 1e6)
        h = Xc @ K.T
        l = np.cross(h[:, 0], h[:, 1])
        l = l / np.linalg.norm(l[:, :2], axis=1, keepdims=True)
        flip = np.sign(np.sum(l[:, :2] * obs_normal, axis=1))
        l = l * flip[:, None]
        d_angle = np.angle(np.exp(1j * (np.arctan2(l[:, 1], l[:, 0]) - obs_theta)))
        d_offset = np.sum(l * ref_points, axis=1)
        r_lines = (np.column_stack([d_angle, d_offset]) / sigmas).ravel()
        if not len(corners):
            return r_lines
        proj = Xk[:, :2] / Xk[:, 2:] * [camera.fx, camera.fy] + [camera.cx, camera.cy]
        return np.concatenate([r_lines, ((proj - corners) / corner_sigma_px).ravel()])

    x0 = np.concatenate([np.zeros(3), initial.position_w])
    scale = np.concatenate([np.full(3, 1e-3), np.full(3, 1.0)])
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise InvalidInputError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    # 'lm' counts the 6 evaluations of each finite-difference Jacobian in max_nfev
    result = least_squares(residuals, x0, method="lm", x_scale=scale,
                           max_nfev=max_iterations * (len(x0) + 1))
    if not np.all(np.isfinite(result.x)) or result.cost >= 1e11:
        raise DegenerateGeometryError("refinement diverged: a runway line left the camera's view",
                                      "refinement_diverged")
    if not result.success:
        raise DegenerateGeometryError(
            f"refinement did not converge in {max_iterations} iterations ({result.message})",
            "not_converged")
    C = Rotation.from_rotvec(result.x[:3]) * C0
    # the covariance needs the information matrix well conditioned in the scaled variables
    # (mrad and m): otherwise some combination of the pose is not determined by these lines
    J = result.jac
    information = J.T @ J
    scaled = information * np.outer(scale, scale)
    if not np.all(np.isfinite(scaled)) or np.linalg.cond(scaled) > 1e12:
        raise DegenerateGeometryError("refined pose is unobservable from these lines (their "
                                      "information matrix is singular)", "unobservable")
    cov = np.linalg.inv(information)
    pose = CameraPose(C.inv().as_matrix(), result.x[3:].copy())
    return RefinedPose(pose, cov, float(result.cost), len(result.fun), int(result.nfev),
                       bool(result.success))
