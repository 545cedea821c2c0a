"""The approach simulator against its own definition and independent geometry."""

import numpy as np
import pytest

from fusion.ins import Strapdown
from tools.sim.scenario import Scenario, TurbulenceConfig
from tools.sim.simulator import simulate
from vision.frames import relative_angles
from vision.pose import rotation_error, solve_pose
from vision.uncertainty import estimate_pose


@pytest.fixture(scope="module")
def sim():
    return simulate()


def test_default_scenario_geometry(sim):
    assert sim.camera.width == 1280 and sim.camera.fx == pytest.approx(640 / np.tan(np.pi / 6))
    start = sim.truth.position_w[0]
    assert start[1] - sim.runway.half_length == pytest.approx(4000.0, abs=5.0)
    # 3° path through the aim point 300 m past the threshold
    assert -start[2] == pytest.approx(4300.0 * np.tan(np.radians(3.0)), abs=5.0)
    speed = np.linalg.norm(sim.truth.velocity_w[:, :2], axis=1)
    assert speed == pytest.approx(np.full_like(speed, 70.0), abs=0.5)
    assert len(sim.imu) == pytest.approx(sim.scenario.duration_s * 200, abs=2)
    assert len(sim.frames) == pytest.approx(sim.scenario.duration_s * 20, abs=2)


def test_camera_mounting_2m_ahead_half_metre_below(sim):
    frame = sim.frames[100]
    i = int(np.argmin(np.abs(sim.truth.t - frame.exposure_time)))
    C_bw = sim.truth.rotation[i]
    offset_b = C_bw.inv().apply(frame.position_w - sim.truth.position_w[i])
    np.testing.assert_allclose(offset_b, [2.0, 0.0, 0.5], atol=1e-9)
    # camera looks 4° below the body's nose
    axis_b = C_bw.inv().apply(frame.R_cw[2])
    assert np.degrees(np.arctan2(axis_b[2], axis_b[0])) == pytest.approx(4.0, abs=1e-9)


def test_true_lines_are_the_true_pose(sim):
    for frame in sim.frames[::97]:
        pose = solve_pose(frame.lines, sim.camera, sim.runway)
        np.testing.assert_allclose(pose.position_w, frame.position_w, atol=1e-5)
        assert np.linalg.norm(rotation_error(pose.R_cw, frame.R_cw)) < 1e-9


def test_noisy_observations_are_consistent_with_their_covariance(sim):
    nees = []
    for frame in sim.frames[:900:15]:  # the far part, where the runway is fully in view
        est = estimate_pose(frame.observation.lines, sim.camera, sim.runway)
        e = np.concatenate([-rotation_error(est.pose.R_cw, frame.R_cw),
                            est.pose.position_w - frame.position_w])
        nees.append(e @ np.linalg.solve(est.covariance, e))
    n = len(nees)
    assert abs(np.mean(nees) - 6.0) < 3.5 * np.sqrt(12.0 / n)


def test_ideal_imu_reproduces_truth(sim):
    tr = Strapdown(sim.earth).integrate(sim.initial_state, sim.imu_ideal)
    assert np.max(np.linalg.norm(tr.position_w - sim.truth.position_w, axis=1)) < 0.01


def test_corrupted_imu_differs_by_the_errors(sim):
    e = sim.imu_errors
    residual = sim.imu.gyro - sim.imu_ideal.gyro @ e.gyro_matrix.T - sim.gyro_bias
    # what is left is white noise of the tactical grade's ARW
    assert np.std(residual) * np.sqrt(1 / 200) == pytest.approx(np.radians(0.1) / 60, rel=0.05)


def test_deterministic():
    a = simulate(Scenario(seed=3).replace(approach={"duration_s": 5.0}))
    b = simulate(Scenario(seed=3).replace(approach={"duration_s": 5.0}))
    np.testing.assert_array_equal(a.imu.gyro, b.imu.gyro)
    np.testing.assert_array_equal(a.frames[10].observation.corners_px,
                                  b.frames[10].observation.corners_px)


def test_latency_and_distortion():
    s = Scenario().replace(camera={"latency_s": 0.03, "distortion": (-0.2, 0.05, 0.0, 0.0, 0.0)},
                           approach={"duration_s": 3.0})
    sim = simulate(s)
    f = sim.frames[5]
    assert f.stamp - f.exposure_time == pytest.approx(0.03)
    # distorted corners undistort onto the true lines
    ideal = sim.camera.undistort(f.corners_px[:2])
    assert np.abs(f.lines.threshold.distance(ideal)).max() < 1e-6
    # lines fitted to undistorted raw points: errors within their own 4σ (4 km out: σ_y ~ 100 m)
    est = estimate_pose(f.observation.lines, sim.camera, sim.runway)
    assert np.all(np.abs(est.pose.position_w - f.position_w) < 4 * est.position_std)


def test_turbulence_moves_attitude(sim):
    angles = np.degrees(relative_angles(np.stack([f.R_cw for f in sim.frames])))
    assert 0.1 < np.std(angles[:, 0]) < 2.0  # roll varies with turbulence


def test_a_surveyed_runway_places_the_approach():
    """A surveyed 2,000 m runway, turned 0.5° and moved: the approach starts start_distance_m
    before *its* threshold on *its* centreline and aims reference_point_m past it."""
    from scipy.spatial.transform import Rotation

    from tools.sim.trajectory import ApproachTrajectory

    turn = Rotation.from_euler("z", 0.5, degrees=True)
    rectangle = np.array([[-22.5, 1000.0, 0.0], [22.5, 1000.0, 0.0], [22.5, -1000.0, 0.0],
                          [-22.5, -1000.0, 0.0]])
    corners = turn.apply(rectangle) + np.array([30.0, -200.0, 0.0])
    scenario = Scenario(turbulence=TurbulenceConfig(path_sigma_m=0.0, attitude_sigma_deg=0.0)
                        ).replace(runway={"corners_m": tuple(map(tuple, corners))})
    truth = ApproachTrajectory(scenario).evaluate(np.array([0.0]))
    threshold = corners[:2].mean(axis=0)
    back = turn.apply([0.0, 1.0, 0.0])  # toward the approach, along the surveyed centreline
    offset = truth.position_w[0] - threshold
    along = offset @ back
    assert abs(along - scenario.approach.start_distance_m) < 1e-6
    assert abs(offset @ turn.apply([1.0, 0.0, 0.0])) < 1e-6  # on the centreline
    # the glide path aims reference_point_m past the threshold
    a = scenario.approach
    height = -offset[2]
    assert abs(height - np.tan(np.radians(a.glide_slope_deg)) * (along + a.reference_point_m)) < 1e-6
    # and the nose points down the surveyed runway
    nose = truth.rotation.apply([1.0, 0.0, 0.0])[0]
    assert abs(np.degrees(np.arctan2(nose[0], -nose[1])) - 0.5) < 1e-6
