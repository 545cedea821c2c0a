"""The line-based pose solver against simulated truth and OpenCV."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tools.sim.observer import ApproachEnvelope
from vision.camera import Camera
from vision.errors import DegenerateGeometryError, InvalidInputError
from vision.frames import look_at, relative_angles, world_to_camera_matrix
from vision.lines import ImageLine, RunwayLines
from vision.pose import (
    Status,
    lines_from_pose,
    lines_from_pose_batch,
    position_batch,
    rotation_error,
    solve_attitude,
    solve_pose,
    solve_pose_batch,
    solve_position,
)
from vision.runway import Runway, rectangle_corners


def _envelope(rng, runway, n):
    return ApproachEnvelope(range_m=(300.0, 5000.0)).sample(rng, n, runway)


def test_exact_noise_free_over_the_envelope(camera, runway, rng):
    R, p = _envelope(rng, runway, 1000)
    batch = solve_pose_batch(lines_from_pose_batch(camera, runway, R, p), camera, runway)
    assert np.all(batch.ok), batch.reasons()
    assert np.max(np.abs(batch.position_w - p)) < 1e-6
    assert np.max(np.linalg.norm(rotation_error(batch.R_cw, R), axis=1)) < 1e-8


def test_a_batch_of_no_frames_is_empty(camera, runway):
    """Acquisition solves every edge pair of a frame in one batch, and a frame may have none."""
    batch = solve_pose_batch(np.zeros((0, 3, 3)), camera, runway)
    assert batch.R_cw.shape == (0, 3, 3) and batch.position_w.shape == (0, 3)
    assert batch.status.shape == (0,)


def test_single_frame_matches_truth_and_batch(camera, runway, rng):
    R, p = _envelope(rng, runway, 100)
    batch = solve_pose_batch(lines_from_pose_batch(camera, runway, R, p), camera, runway)
    for i in range(100):
        pose = solve_pose(lines_from_pose(camera, runway, R[i], p[i]), camera, runway)
        np.testing.assert_allclose(pose.position_w, p[i], atol=1e-6)
        np.testing.assert_allclose(pose.R_cw, R[i], atol=1e-9)
        np.testing.assert_allclose(pose.position_w, batch.position_w[i], atol=1e-6)


def test_non_square_pixels(runway, rng):
    cam = Camera(1000.0, 1130.0, 600.0, 380.0, 1280, 720)
    R, p = _envelope(rng, runway, 200)
    batch = solve_pose_batch(lines_from_pose_batch(cam, runway, R, p), cam, runway)
    assert np.max(np.abs(batch.position_w - p)) < 1e-6


def test_agrees_with_opencv_on_noise_free_corners(camera, runway, rng):
    R, p = _envelope(rng, runway, 20)
    for Ri, pi in zip(R, p, strict=True):
        px = camera.project(runway.corners_w, Ri, pi, distort=False)
        ok, rvec, tvec = cv2.solvePnP(runway.corners_w, px, camera.K, None, flags=cv2.SOLVEPNP_SQPNP)
        assert ok
        R_cv = cv2.Rodrigues(rvec)[0]
        p_cv = -R_cv.T @ tvec.ravel()
        pose = solve_pose(lines_from_pose(camera, runway, Ri, pi), camera, runway)
        # both are exact on exact data: measured agreement 4e-13 of the range
        np.testing.assert_allclose(pose.position_w, p_cv, atol=1e-9 * np.linalg.norm(pi))
        np.testing.assert_allclose(pose.tvec, tvec.ravel(), atol=1e-9 * np.linalg.norm(pi))


def test_paper_eq21_is_not_the_translation(camera, runway):
    """Eq. (8) T_w^c = C_w^c T' is OpenCV's tvec; eq. (21) writes [C_w^c]^T T', which is not."""
    R = world_to_camera_matrix(0.05, 0.08, -0.06)
    p = np.array([20.0, runway.half_length + 1200.0, -70.0])
    pose = solve_pose(lines_from_pose(camera, runway, R, p), camera, runway)
    # the independent truth: OpenCV's translation of the same view
    px = camera.project(runway.corners_w, R, p, distort=False)
    ok, _, tvec = cv2.solvePnP(runway.corners_w, px, camera.K, None, flags=cv2.SOLVEPNP_SQPNP)
    assert ok
    eq8 = pose.R_cw @ pose.T_prime
    eq21 = pose.R_cw.T @ pose.T_prime
    np.testing.assert_allclose(eq8, tvec.ravel(), atol=1e-6)
    assert np.linalg.norm(eq21 - tvec.ravel()) > 1.0  # eq. (21) as printed


def test_left_edge_is_minus_l(camera, runway):
    """§4 and eq. (19) put the left edge at x_w = -l (§2.2 says +l): on the centreline it images left."""
    R = world_to_camera_matrix(0.0, 0.0, -0.05)
    p = np.array([0.0, runway.half_length + 1000.0, -50.0])
    left = camera.project(runway.line_endpoints("left"), R, p, distort=False)
    assert np.all(left[:, 0] < camera.cx)


def test_seed_equals_exact_for_level_aligned_camera(camera, runway):
    R = world_to_camera_matrix(0.0, 0.0, -0.07)
    p = np.array([0.0, runway.half_length + 800.0, -40.0])
    lines = lines_from_pose(camera, runway, R, p)
    np.testing.assert_allclose(solve_attitude(lines, camera, "seed"), R, atol=1e-12)


def test_printed_eq18_has_the_wrong_pitch_sign(camera, runway):
    """Eq. (18) as printed, θ = -atan(dΔr/f), against the truth of eq. (3)."""
    pitch = np.radians(-5.0)
    R = world_to_camera_matrix(0.0, 0.0, pitch)
    lines = lines_from_pose(camera, runway, R, np.array([0.0, runway.half_length + 2000.0, -100.0]))
    vp = lines.left.intersect(lines.right)
    delta_r = vp[1] / vp[2] - camera.cy
    assert -np.arctan(delta_r / camera.fy) == pytest.approx(-pitch)  # printed: opposite sign
    assert np.arctan(delta_r / camera.fy) == pytest.approx(pitch)  # corrected
    # and the seed solver implements the corrected sign
    assert relative_angles(solve_attitude(lines, camera, "seed"))[2] == pytest.approx(pitch)
    heading = np.radians(4.0)
    R = world_to_camera_matrix(0.0, heading, 0.0)
    lines = lines_from_pose(camera, runway, R, np.array([0.0, runway.half_length + 2000.0, -100.0]))
    vp = lines.left.intersect(lines.right)
    assert -np.arctan((vp[0] / vp[2] - camera.cx) / camera.fx) == pytest.approx(heading)  # eq. 17 ok


def test_seed_roll_eq16(camera, runway):
    roll = np.radians(7.0)
    R = world_to_camera_matrix(roll, 0.0, -0.05)
    lines = lines_from_pose(camera, runway, R, np.array([5.0, runway.half_length + 900.0, -50.0]))
    assert np.arctan(lines.threshold.paper_form()[0]) == pytest.approx(roll)
    assert relative_angles(solve_attitude(lines, camera, "seed"))[0] == pytest.approx(roll)


def test_position_with_external_attitude(camera, runway):
    R = world_to_camera_matrix(0.03, -0.06, -0.04)
    p = np.array([-30.0, runway.half_length + 1500.0, -80.0])
    lines = lines_from_pose(camera, runway, R, p)
    for anchor in ("threshold", "paper"):
        np.testing.assert_allclose(solve_position(lines, camera, runway, R, anchor), p, atol=1e-7)
    range_m = p[1] - runway.half_length

    def error(axis, anchor):
        delta = np.zeros(3)
        delta[axis] = 1e-3  # 1 mrad world-frame attitude error
        R_err = R @ Rotation.from_rotvec(-delta).as_matrix()
        return solve_position(lines, camera, runway, R_err, anchor) - p

    # pitch error: the paper's eqs. (19-20) turn it into along-track error ~ range^2/height;
    # anchoring at the threshold turns it into a height error ~ range (docs/paper-notes.md)
    assert abs(error(0, "paper")[1]) > 0.9 * range_m**2 / -p[2] * 1e-3
    assert np.linalg.norm(error(0, "threshold")) < 1.1 * range_m * 1e-3
    # heading error: the paper's edges are anchored abeam the camera, so lateral error vanishes
    assert abs(error(2, "paper")[0]) < 1e-3 < abs(error(2, "threshold")[0])


def test_sloped_runway_closed_form_and_refinement(camera, rng):
    from tools.sim.observer import observe
    from vision.refine import refine_pose

    corners = rectangle_corners(1500.0, 22.5)
    corners[2:, 2] -= 6.0  # far end 6 m higher
    corners[1, 0] += 0.5  # a surveyed corner off the rectangle
    rw = Runway.from_corners(corners)
    R = world_to_camera_matrix(0.02, 0.03, -0.05)
    p = np.array([10.0, 1500.0 + 1200.0, -65.0])
    closed = solve_pose(lines_from_pose(camera, rw, R, p), camera, rw)
    closed_err = np.linalg.norm(closed.position_w - p)
    assert closed_err < 30.0
    obs = observe(camera, rw, R, p, 1e-3, rng)  # essentially noise free, with covariances
    refined = refine_pose(obs.lines, camera, rw)
    assert np.linalg.norm(refined.pose.position_w - p) < 0.05 * closed_err + 0.05


def test_position_batch_is_in_w_like_solve_position(camera, rng):
    # a runway whose rectangle frame is rotated and shifted from w: the batch must not return
    # rectangle-frame positions (issue 7, B3)
    yaw = Rotation.from_euler("z", 0.3).as_matrix()
    corners = rectangle_corners(1500.0, 22.5) @ yaw.T + np.array([40.0, -25.0, 3.0])
    rw = Runway.from_corners(corners)
    R = world_to_camera_matrix(0.02, 0.03, -0.05) @ yaw.T
    p = yaw @ np.array([10.0, 1500.0 + 1200.0, -65.0]) + np.array([40.0, -25.0, 3.0])
    lines = lines_from_pose(camera, rw, R, p)
    single = solve_position(lines, camera, rw, R)
    np.testing.assert_allclose(single, p, atol=1e-6)
    batch, status = position_batch(lines_from_pose_batch(camera, rw, R[None], p[None]), camera,
                                   rw, R[None])
    assert status.tolist() == [Status.OK]
    np.testing.assert_allclose(batch[0], p, atol=1e-6)


# --- degenerate input -----------------------------------------------------------------------

def _lines(left, right, threshold):
    return RunwayLines(ImageLine(np.array(left, float)), ImageLine(np.array(right, float)),
                       ImageLine(np.array(threshold, float)))


def test_nan_lines_are_rejected(camera, runway):
    with pytest.raises(InvalidInputError, match="finite"):
        _lines([1, 0, np.nan], [1, 0, -700], [0, 1, -500])
    batch = solve_pose_batch(np.full((2, 3, 3), np.nan), camera, runway)
    assert np.all(batch.status == Status.NOT_FINITE)


@pytest.mark.parametrize(("lines", "reason", "match"), [
    (([1, 0, -600], [1, 0, -700], [0, 1, -500]), "edges_parallel", "parallel in the image"),
    (([1, 0.2, -600], [1, 0.2, -600], [0, 1, -500]), "edges_coincide", "same image line"),
    (([1, 0.2, -640], [1, -0.2, -640], [1, 0, -640]), "no_triangle", "triangle"),
    (([1, -0.2, -640], [1, 0.2, -640], [0, 1, -500]), "edges_swapped", "swapped"),
    (([1, 0.2, -640], [1, -0.2, -640], [0, 1, 200]), "corner_at_horizon", "horizon"),
])
def test_degenerate_lines(camera, runway, lines, reason, match):
    with pytest.raises(DegenerateGeometryError, match=match) as info:
        solve_pose(_lines(*lines), camera, runway)
    assert info.value.reason == reason


def test_vanishing_point_behind_camera(camera, runway):
    # facing away from the runway, looking steeply down at the threshold behind it
    R = look_at([0.0, np.cos(np.radians(80)), np.sin(np.radians(80))], [0.0, -1.0, 0.0])
    p = np.array([0.0, runway.half_length + 30.0, -200.0])
    lines = lines_from_pose(camera, runway, R, p)
    assert np.all((runway.corners_w[:2] - p) @ R[2] > 0)  # the threshold itself is in view
    with pytest.raises(DegenerateGeometryError, match="behind"):
        solve_pose(lines, camera, runway)


def test_runway_behind_camera(camera, runway):
    facing_away = world_to_camera_matrix(0.0, np.pi, -0.05)  # heading 180°: looking back up the approach
    p = np.array([0.0, runway.half_length + 1000.0, -50.0])
    with pytest.raises(DegenerateGeometryError, match="behind the camera"):
        lines_from_pose(camera, runway, facing_away, p)
    # lines of a runway behind the camera do not solve either
    R = world_to_camera_matrix(0.0, 0.0, -0.05)
    lines = lines_from_pose(camera, runway, R, p)
    with pytest.raises(DegenerateGeometryError):
        solve_position(lines, camera, runway, facing_away)


def test_batch_reports_each_failure(camera, runway):
    good_R = world_to_camera_matrix(0.01, 0.02, -0.05)
    good = lines_from_pose(camera, runway, good_R, [0.0, 2500.0, -50.0]).as_array()
    parallel = np.array([[1, 0, -600], [1, 0, -700], [0, 1, -500]], float)
    batch = solve_pose_batch(np.stack([good, parallel, good]), camera, runway)
    assert list(batch.status) == [Status.OK, Status.EDGES_PARALLEL, Status.OK]
    assert np.all(np.isnan(batch.position_w[1]))
    assert batch.reasons() == {"OK": 2, "EDGES_PARALLEL": 1}


def test_unknown_method(camera, runway):
    lines = lines_from_pose(camera, runway, world_to_camera_matrix(0, 0, -0.05), [0, 2500.0, -50])
    with pytest.raises(InvalidInputError, match="method"):
        solve_pose(lines, camera, runway, method="magic")
