"""First-order pose covariance against Monte Carlo (the issue's 10 % criterion)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tools.sim.observer import observe
from vision.frames import world_to_camera_matrix
from vision.lines import ImageLine, RunwayLines
from vision.pose import lines_from_pose, position_batch, rotation_error, solve_pose_batch
from vision.uncertainty import estimate_pose, position_covariance

N_MC = 6000
# (range before threshold m, roll, heading, pitch deg, lateral m, pixel noise)
GEOMETRIES = [
    (500.0, 4.0, -3.0, -4.0, 15.0, 0.5),
    (1500.0, -6.0, 5.0, -2.0, -40.0, 0.5),
    (3000.0, 8.0, 2.0, -6.0, 60.0, 0.3),
]


def _setup(camera, runway, rng, geometry):
    rng_m, roll, heading, pitch, lateral, sigma = geometry
    R = world_to_camera_matrix(*np.radians([roll, heading, pitch]))
    p = np.array([lateral, runway.half_length + rng_m, -rng_m * np.tan(np.radians(3.0))])
    fitted = observe(camera, runway, R, p, sigma, rng).lines  # realistic covariances
    ideal = lines_from_pose(camera, runway, R, p)
    lines = RunwayLines(*(ImageLine(i.coeffs, f.cov) for i, f in
                          zip((ideal.left, ideal.right, ideal.threshold),
                              (fitted.left, fitted.right, fitted.threshold), strict=True)))
    return R, p, lines


def _draw(lines, rng, n):
    """n line triples drawn from the lines' (theta, rho) covariances, shape (n, 3, 3)."""
    tr = np.array([[line.theta, line.rho] for line in (lines.left, lines.right, lines.threshold)])
    d = rng.multivariate_normal(np.zeros(6), lines.line_covariance(), n).reshape(n, 3, 2) + tr
    return np.stack([np.cos(d[..., 0]), np.sin(d[..., 0]), -d[..., 1]], axis=-1)


def _compare(empirical, predicted):
    """Variances within 10 %, and every cross-covariance with its sign: the correlations within
    0.06 (their Monte Carlo standard error is below 0.013)."""
    ratio = np.diag(empirical) / np.diag(predicted)
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio
    corr = lambda C: C / np.sqrt(np.outer(np.diag(C), np.diag(C)))  # noqa: E731
    gap = np.abs(corr(empirical) - corr(predicted))
    assert gap.max() < 0.06, np.round(corr(predicted), 2)
    strong = np.abs(corr(predicted)) > 0.2
    assert np.all(np.sign(corr(empirical))[strong] == np.sign(corr(predicted))[strong])


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_pose_covariance_matches_monte_carlo(camera, runway, rng, geometry):
    R, p, lines = _setup(camera, runway, rng, geometry)
    predicted = estimate_pose(lines, camera, runway).covariance
    batch = solve_pose_batch(_draw(lines, rng, N_MC), camera, runway)
    assert np.mean(batch.ok) > 0.995  # the rare rejected draw is a refused frame, not a wrong pose
    err = np.hstack([-rotation_error(batch.R_cw[batch.ok], R), batch.position_w[batch.ok] - p])
    _compare(np.cov(err.T), predicted)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_position_covariance_with_ins_attitude_matches_monte_carlo(camera, runway, rng, geometry):
    R, p, lines = _setup(camera, runway, rng, geometry)
    att_cov = np.diag([3e-4, 2e-4, 5e-4]) ** 2  # an aided tactical INS
    predicted = position_covariance(lines, camera, runway, R, att_cov)
    dtheta = rng.multivariate_normal(np.zeros(3), att_cov, N_MC)
    # the INS attitude is C_c^w,ins = exp(-[δθ]x) C_c^w,true, its error being δθ
    R_ins = R @ Rotation.from_rotvec(dtheta).as_matrix()
    pos, status = position_batch(_draw(lines, rng, N_MC), camera, runway, R_ins)
    assert np.all(status == 0)
    _compare(np.cov((pos - p).T), predicted)
    chi2 = np.einsum("ni,ij,nj->n", pos - p, np.linalg.inv(predicted), pos - p)
    assert np.mean(chi2) == pytest.approx(3.0, rel=0.05)  # NEES of a consistent covariance
