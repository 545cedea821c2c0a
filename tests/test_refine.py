"""Refinement: consistency of its covariance and where it helps."""

import numpy as np
import pytest

from tools.sim.observer import ApproachEnvelope, observe
from vision.errors import DegenerateGeometryError, InvalidInputError
from vision.frames import world_to_camera_matrix
from vision.lines import ImageLine, RunwayLines
from vision.pose import rotation_error, solve_pose
from vision.refine import refine_pose


def test_refined_covariance_is_consistent(camera, runway, rng):
    """Repeated noisy observations of one pose: mean NEES of the 6-DOF pose within a χ² bound."""
    R = world_to_camera_matrix(*np.radians([3.0, -4.0, -3.0]))
    p = np.array([15.0, runway.half_length + 2000.0, -2000.0 * np.tan(np.radians(3.0))])
    n = 150
    nees = []
    for _ in range(n):
        result = refine_pose(observe(camera, runway, R, p, 0.5, rng).lines, camera, runway)
        e = np.concatenate([-rotation_error(result.pose.R_cw, R), result.pose.position_w - p])
        nees.append(e @ np.linalg.solve(result.covariance, e))
    # mean of n χ²(6) draws: 6 ± 3.3 σ with σ = sqrt(12 / n)
    assert abs(np.mean(nees) - 6.0) < 3.3 * np.sqrt(12.0 / n)


def test_refinement_helps_at_long_range(camera, runway, rng):
    R, p = ApproachEnvelope(range_m=(3000.0, 5000.0)).sample(rng, 60, runway)
    closed, refined = [], []
    for Ri, pi in zip(R, p, strict=True):
        lines = observe(camera, runway, Ri, pi, 0.5, rng).lines
        closed.append(np.abs(solve_pose(lines, camera, runway).position_w - pi))
        refined.append(np.abs(refine_pose(lines, camera, runway).pose.position_w - pi))
    assert np.median(np.array(refined)[:, 2]) < 0.8 * np.median(np.array(closed)[:, 2])


def test_refinement_needs_covariances(camera, runway):
    from vision.errors import InvalidInputError
    from vision.pose import lines_from_pose

    lines = lines_from_pose(camera, runway, world_to_camera_matrix(0, 0, -0.05), [0, 2500.0, -50])
    with pytest.raises(InvalidInputError, match="covariance"):
        refine_pose(lines, camera, runway)


def test_corners_add_information_and_stay_consistent(camera, runway, rng):
    """Lines plus independently detected corners: smaller errors, NEES still χ²(6)."""
    R = world_to_camera_matrix(*np.radians([2.0, 3.0, -3.0]))
    p = np.array([-10.0, runway.half_length + 3000.0, -3000.0 * np.tan(np.radians(3.0))])
    n = 120
    err_lines, err_both, nees = [], [], []
    for _ in range(n):
        obs = observe(camera, runway, R, p, 0.5, rng)
        lines_only = refine_pose(obs.lines, camera, runway)
        both = refine_pose(obs.lines, camera, runway, corners_px=obs.corners_ideal_px,
                           corner_sigma_px=0.5)
        err_lines.append(lines_only.pose.position_w - p)
        err_both.append(both.pose.position_w - p)
        e = np.concatenate([-rotation_error(both.pose.R_cw, R), both.pose.position_w - p])
        nees.append(e @ np.linalg.solve(both.covariance, e))
    assert np.std(np.array(err_both)[:, 1]) < np.std(np.array(err_lines)[:, 1])
    assert abs(np.mean(nees) - 6.0) < 3.3 * np.sqrt(12.0 / n)


def test_refinement_that_does_not_converge_says_so(camera, runway, rng, monkeypatch):
    """LM converges in one Gauss-Newton step on these lines (nearly linear), so the solver is
    made to report failure: the refinement must not hand back its pose as if it had converged."""
    import vision.refine

    R, p = world_to_camera_matrix(0.05, -0.03, -0.06), np.array([10.0, 2500.0, -80.0])
    lines = observe(camera, runway, R, p, 0.5, rng).lines
    real = vision.refine.least_squares

    def stalled(*args, **kwargs):
        result = real(*args, **kwargs)
        result.success, result.message = False, "maximum number of evaluations exceeded"
        return result

    monkeypatch.setattr(vision.refine, "least_squares", stalled)
    with pytest.raises(DegenerateGeometryError, match="did not converge in 3 iterations"):
        refine_pose(lines, camera, runway, max_iterations=3)
    with pytest.raises(InvalidInputError, match="max_iterations"):
        refine_pose(lines, camera, runway, max_iterations=0)


def test_lines_that_do_not_fix_the_pose_are_unobservable(camera, runway, rng):
    """A threshold whose σ is astronomically large carries no information: 4 constraints (the two
    edges) for 6 unknowns; the covariance must not be an inverse of a singular matrix."""
    R, p = world_to_camera_matrix(0.05, -0.03, -0.06), np.array([10.0, 1500.0, -80.0])
    lines = observe(camera, runway, R, p, 0.5, rng).lines
    blind = RunwayLines(lines.left, lines.right,
                        ImageLine(lines.threshold.coeffs, lines.threshold.cov * 1e24))
    with pytest.raises(DegenerateGeometryError, match="unobservable"):
        refine_pose(blind, camera, runway)
