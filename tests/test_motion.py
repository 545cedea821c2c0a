"""The frame-to-frame pose track (vision.detect.motion) against simulated truth."""

import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from vision.detect import CameraRotations, MotionModel, PoseTrack
from vision.errors import InvalidInputError
from vision.pose import CameraPose
from vision.uncertainty import PoseEstimate, apply_pose_error

DT = 0.05
#: one frame's pose at 2 km: the roll (about w y) 0.6° and the position 40 m along the track
#: uncertain, the heading a hundredth of a degree
MEASUREMENT = np.diag(np.square([math.radians(0.05), math.radians(0.6), math.radians(0.01),
                                 1.5, 40.0, 2.0]))


def _truth(n: int):
    """A weaving approach: the heading rate swings ±4°/s with a 3 s period, the pitch rate
    ±1.5°/s; 70 m/s toward the runway."""
    t = np.arange(n) * DT
    C = Rotation.from_euler("x", -90, degrees=True)  # any start
    poses = []
    for k in range(n):
        poses.append((C.inv().as_matrix(), np.array([0.0, 3500.0 - 70.0 * t[k], -120.0 + 3.6 * t[k]])))
        rate = np.radians([1.5 * math.sin(2 * math.pi * t[k] / 5.0), 0.0,
                           4.0 * math.sin(2 * math.pi * t[k] / 3.0)])
        C = Rotation.from_rotvec(rate * DT) * C
    return t, poses


def _measured(R_cw, p, rng):
    R, q = apply_pose_error(R_cw, p, rng.multivariate_normal(np.zeros(6), MEASUREMENT))
    return PoseEstimate(CameraPose(R, q), MEASUREMENT)


def _follow(track: PoseTrack, t, poses, frames, rng, sign: float = 1.0) -> None:
    """``track`` predicted to and updated with each of ``frames`` (indices; ``sign`` -1 for a
    reversed track's clock)."""
    for k in frames:
        track.predict(sign * t[k])
        track.update(_measured(*poses[k], rng))


def _error(track: PoseTrack, R_cw, p):
    """Truth minus the track in [δθ_w, δp_w] (C_true = exp([δθ]x) C_track)."""
    dtheta = Rotation.from_matrix(R_cw.T @ track.R_cw).as_rotvec()
    return np.concatenate([dtheta, p - track.position_w])


def test_the_track_is_consistent_and_follows_a_weaving_approach():
    """Its 6-dof pose NEES averages within the chi-square bounds of 6 over 300 frames, and its
    roll, one frame's weak direction, is about half as far off as one frame's (0.54 of it)."""
    rng = np.random.default_rng(0)
    t, poses = _truth(320)
    track = PoseTrack(_measured(*poses[0], rng), t[0])
    nees, roll = [], []
    for k in range(1, len(t)):
        track.predict(t[k])
        assert track.update(_measured(*poses[k], rng))
        if k >= 20:
            e = _error(track, *poses[k])
            nees.append(e @ np.linalg.solve(track.pose_covariance, e))
            roll.append(e[1])
    n = len(nees)
    # the frames' errors are independent: the mean NEES of n frames within its 99 % bounds,
    # widened for the track's own correlation over a few frames
    lo, hi = chi2.ppf([0.005, 0.995], 6 * n / 10) / (n / 10)
    assert lo <= np.mean(nees) <= hi, np.mean(nees)
    assert np.sqrt(np.mean(np.square(roll))) < 0.65 * math.sqrt(MEASUREMENT[1, 1])


def test_five_frames_without_lines_keep_the_prediction_within_its_bounds():
    """Coasting through five frames at the heading rate's peak: the prediction stays within
    3σ of the truth in every axis (a track without rates was 0.7° off in heading)."""
    rng = np.random.default_rng(1)
    t, poses = _truth(120)
    track = PoseTrack(_measured(*poses[0], rng), t[0])
    _follow(track, t, poses, range(1, 75), rng)  # the heading rate peaks at 3.75 s
    for k in range(75, 80):
        track.predict(t[k])
        e = _error(track, *poses[k])
        assert np.all(np.abs(e) <= 3 * np.sqrt(np.diag(track.pose_covariance))), (k, e)
    assert abs(math.degrees(e[2])) < 0.1


def test_a_jump_along_the_track_is_gated_out():
    """A frame whose pose is 300 m farther along the track (a line caught on a neighbouring
    feature) is refused and leaves the track where it was."""
    rng = np.random.default_rng(2)
    t, poses = _truth(60)
    track = PoseTrack(_measured(*poses[0], rng), t[0])
    _follow(track, t, poses, range(1, 59), rng)
    track.predict(t[59])
    R, p = poses[59]
    before = track.position_w.copy()
    assert not track.update(PoseEstimate(CameraPose(R, p + np.array([0.0, 300.0, 0.0])), MEASUREMENT))
    np.testing.assert_array_equal(track.position_w, before)
    assert track.update(_measured(R, p, rng))


def test_bad_motion_models_and_time_going_back_are_refused():
    rng = np.random.default_rng(3)
    _, poses = _truth(2)
    with pytest.raises(InvalidInputError, match="rate_walk"):
        PoseTrack(_measured(*poses[0], rng), 0.0, MotionModel(rate_walk=0.0))
    with pytest.raises(InvalidInputError, match="gate_probability"):
        PoseTrack(_measured(*poses[0], rng), 0.0, MotionModel(gate_probability=1.0))
    track = PoseTrack(_measured(*poses[0], rng), 1.0)
    with pytest.raises(InvalidInputError, match="before"):
        track.predict(0.5)


def test_a_reversed_track_predicts_the_past_within_its_bounds():
    """A track run forward over 3 s, reversed, then run back over the same frames (updated)
    and on without them for five frames: every prediction within 3σ of the truth (a reversal
    that kept the velocity's sign would be 17 m off after one frame)."""
    rng = np.random.default_rng(4)
    t, poses = _truth(100)
    track = PoseTrack(_measured(*poses[40], rng), t[40])
    _follow(track, t, poses, range(41, 100), rng)
    back = track.reversed()
    _follow(back, t, poses, range(98, 40, -1), rng, sign=-1.0)
    for k in range(40, 35, -1):
        back.predict(-t[k])
        e = _error(back, *poses[k])
        assert np.all(np.abs(e) <= 3 * np.sqrt(np.diag(back.pose_covariance))), (k, e)


def test_a_reversed_track_carries_the_pose_velocity_correlation_backward():
    """Half a second back from a track with (nearly) no process noise, the covariance is the
    forward one moved by ``p(t - dt) = p(t) - v dt`` (the same for attitude and rate)."""
    rng = np.random.default_rng(5)
    t, poses = _truth(60)
    model = MotionModel(rate_walk=1e-9, velocity_walk=1e-9)
    track = PoseTrack(_measured(*poses[0], rng), t[0], model)
    _follow(track, t, poses, range(1, 60), rng)
    back = track.reversed()
    back.predict(-t[59] + 0.5)
    F = np.eye(12)
    F[0:3, 9:12] = F[3:6, 6:9] = -0.5 * np.eye(3)
    expected = F @ track.kf.P @ F.T
    for block in (slice(0, 3), slice(3, 6)):
        np.testing.assert_allclose(back.kf.P[block, block], expected[block, block], rtol=1e-6)


def _step(poses, a: int, b: int):
    """The camera's rotation from frame ``a`` to ``b`` in its own frame at ``a``:
    ``C_c^w(b) = C_c^w(a) ΔC`` (what :meth:`CameraRotations.between` measures)."""
    return poses[a][0] @ poses[b][0].T


def test_a_gyro_rotation_holds_the_attitude_where_the_rates_are_unknown():
    """Locked on three frames (their rates unknown to 2°/s, where the heading weaves at
    4°/s), then ten frames without lines: with the gyro's rotation between frames the attitude
    stays where the lock put it and within 3σ of the truth; turned by the rates it drifts (a
    lock's edges were predicted 1.5-2 px off at 2.2 km, beyond the 2 px search window)."""
    rng = np.random.default_rng(6)
    t, poses = _truth(80)
    first = 60  # the heading rate at 2.5°/s and rising
    drift = {}
    for aided in (False, True):
        track = PoseTrack(_measured(*poses[first], np.random.default_rng(7)), t[first])
        for k in range(first + 1, first + 3):
            track.predict(t[k], _step(poses, k - 1, k) if aided else None)
            track.update(_measured(*poses[k], rng))
        locked = _error(track, *poses[first + 2])[:3]
        attitude_var = np.diag(track.pose_covariance)[:3].copy()
        for k in range(first + 3, first + 13):
            track.predict(t[k], _step(poses, k - 1, k) if aided else None)
            e = _error(track, *poses[k])
            if aided:
                assert np.all(np.abs(e) <= 3 * np.sqrt(np.diag(track.pose_covariance))), (k, e)
        drift[aided] = np.linalg.norm(e[:3] - locked)
        if aided:  # the attitude's variance grows by the gyro's random walk alone
            grown = np.diag(track.pose_covariance)[:3] - attitude_var
            np.testing.assert_allclose(grown, MotionModel().gyro_walk**2 * 10 * DT, rtol=1e-9)
    assert drift[True] < 1e-9 and drift[False] > math.radians(0.2), drift


def test_camera_rotations_from_the_simulated_gyro_against_the_truth():
    """The camera's rotation between frames integrated from the simulated (noisy, biased)
    tactical gyro, through a mounting turned 12° in pitch and yaw: within 0.1 mrad of the
    truth frame to frame (measured 0.03 at most) and over 2 s (0.09), either way in time; the
    body rotation taken as the camera's (the mounting left out) is 0.4 mrad off per frame."""
    from tools.sim.scenario import Scenario
    from tools.sim.simulator import simulate

    sim = simulate(Scenario(seed=1).replace(
        camera={"width": 320, "height": 180, "mount_pitch_deg": -12.0, "mount_yaw_deg": -12.0},
        approach={"start_distance_m": 900.0, "duration_s": 3.0}))
    rotations = CameraRotations(sim.imu.t, sim.imu.gyro, sim.R_cb)
    unmounted = CameraRotations(sim.imu.t, sim.imu.gyro, np.eye(3))
    f = sim.frames
    worst = worst_unmounted = 0.0
    for a, b in itertools.pairwise(f):
        true = a.R_cw @ b.R_cw.T
        worst = max(worst, Rotation.from_matrix(rotations.between(a.stamp, b.stamp).T @ true).magnitude())
        worst_unmounted = max(worst_unmounted, Rotation.from_matrix(
            unmounted.between(a.stamp, b.stamp).T @ true).magnitude())
    assert worst < 1e-4 < 0.3e-3 < worst_unmounted, (worst, worst_unmounted)
    a, b = f[5], f[45]
    for x, y in ((a, b), (b, a)):
        error = Rotation.from_matrix(rotations.between(x.stamp, y.stamp).T @ (x.R_cw @ y.R_cw.T))
        assert error.magnitude() < 1e-4
    assert rotations.between(f[0].stamp, sim.imu.t[-1] + 1.0) is None


def test_camera_rotations_refuse_bad_gyro_samples():
    t = np.arange(5) * 0.01
    with pytest.raises(InvalidInputError, match="increasing"):
        CameraRotations(t[::-1], np.zeros((5, 3)), np.eye(3))
    with pytest.raises(InvalidInputError, match="finite"):
        CameraRotations(t, np.full((5, 3), np.nan), np.eye(3))
    with pytest.raises(InvalidInputError, match="two gyro samples"):
        CameraRotations(t[:1], np.zeros((1, 3)), np.eye(3))
