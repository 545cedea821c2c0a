"""The approach simulator against its own definition and independent geometry."""

import numpy as np
import pytest

from fusion.ins import Strapdown
from tools.sim.scenario import Scenario, TurbulenceConfig
from tools.sim.simulator import simulate
from vision.frames import relative_angles
from vision.pose import rotation_error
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


def test_camera_mounting_2m_ahead_half_metre_below():
    """Against the configured geometry, not the simulator's formula: on a still 3° path with a
    2.5° angle of attack the nose is 0.5° below the horizon and the camera, mounted 4° below the
    nose, looks 4.5° down; it sits 2 m ahead of the IMU along the nose and 0.5 m below it."""
    still = Scenario(turbulence=TurbulenceConfig(path_sigma_m=0.0, attitude_sigma_deg=0.0)
                     ).replace(approach={"duration_s": 2.0})
    sim = simulate(still, observe_frames=False)
    frame = sim.frames[20]
    i = int(np.argmin(np.abs(sim.truth.t - frame.exposure_time)))
    axis_w = frame.R_cw[2]  # the optical axis in w (x right, y back, z down)
    assert np.degrees(np.arcsin(axis_w[2])) == pytest.approx(3.0 - 2.5 + 4.0, abs=1e-6)
    assert axis_w[1] < 0 and abs(axis_w[0]) < 1e-9  # toward the runway, along the centreline
    offset = frame.position_w - sim.truth.position_w[i]
    pitch = np.radians(3.0 - 2.5)  # the nose below the horizon
    nose = np.array([0.0, -np.cos(pitch), np.sin(pitch)])
    body_down = np.array([0.0, np.sin(pitch), np.cos(pitch)])
    np.testing.assert_allclose(offset, 2.0 * nose + 0.5 * body_down, atol=1e-9)


def test_projection_against_opencv():
    """The frames' distorted corners against cv2.projectPoints from the world with the frame's
    pose as OpenCV takes it (rvec, tvec = -R p) and the scenario's lens, and the true lines
    through cv2.undistortPoints of them: the simulator's pose and line conventions checked by
    OpenCV's."""
    import cv2

    distortion = (-0.2, 0.05, 0.001, -0.002, 0.0)
    sim = simulate(Scenario().replace(camera={"distortion": distortion},
                                      approach={"start_distance_m": 1500.0, "duration_s": 2.0}),
                   observe_frames=False)
    K = sim.camera.K
    for frame in sim.frames[::10]:
        rvec = cv2.Rodrigues(frame.R_cw)[0]
        tvec = -frame.R_cw @ frame.position_w
        raw, _ = cv2.projectPoints(sim.runway.corners_w, rvec, tvec, K, np.array(distortion))
        np.testing.assert_allclose(frame.corners_px, raw.reshape(4, 2), atol=1e-6)
        ideal = cv2.undistortPoints(raw, K, np.array(distortion), P=K).reshape(4, 2)
        for name, (i, j) in (("left", (0, 3)), ("right", (1, 2)), ("threshold", (0, 1))):
            line = getattr(frame.lines, name)
            assert np.abs(line.distance(ideal[[i, j]])).max() < 1e-3


def test_the_still_path_is_the_configured_glide_path():
    """Every IMU sample of a still approach on the 3° path through the aim point 300 m past the
    threshold, on the centreline, at 70 m/s: the configuration, not the trajectory's code."""
    still = Scenario(turbulence=TurbulenceConfig(path_sigma_m=0.0, attitude_sigma_deg=0.0))
    sim = simulate(still, observe_frames=False)
    p = sim.truth.position_w
    distance = p[:, 1] - sim.runway.half_length
    np.testing.assert_allclose(-p[:, 2], np.tan(np.radians(3.0)) * (distance + 300.0), atol=1e-6)
    np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-9)
    ground = np.hypot(*np.gradient(p[:, :2], sim.truth.t, axis=0).T)
    np.testing.assert_allclose(ground, 70.0, rtol=1e-6)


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


def test_corrupted_imu_carries_the_grades_white_noise(sim):
    """The gyro's measured-minus-ideal rate, differenced sample to sample (which removes the
    biases and leaves the scale factors' share negligible): its variance is 2 ARW² × rate for
    the tactical grade's 0.1°/√h, without using what the corruption drew."""
    d = np.diff(sim.imu.gyro - sim.imu_ideal.gyro, axis=0)
    arw = np.radians(0.1) / 60.0  # rad/√s
    np.testing.assert_allclose(np.std(d, axis=0), np.sqrt(2.0 * arw**2 * 200.0), rtol=0.03)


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
