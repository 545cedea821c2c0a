"""Strapdown mechanization against closed-form answers and the simulated truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.earth import STANDARD_GRAVITY, EarthModel
from fusion.errors import InvalidImuError
from fusion.ins import ImuSamples, NavState, Strapdown
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate

G = STANDARD_GRAVITY


def _samples(n, dt, gyro, accel):
    t = np.arange(n) * dt
    return ImuSamples(t, np.tile(gyro, (n, 1)), np.tile(accel, (n, 1)))


def test_stationary_tilted_stays_put():
    C = Rotation.from_euler("ZYX", [0.7, 0.1, -0.2])
    f_b = C.inv().apply([0.0, 0.0, -G])  # specific force of a body at rest
    state = NavState.from_rotation(0.0, [10.0, 20.0, -30.0], [0.0, 0.0, 0.0], C)
    final = Strapdown().propagate(state, _samples(20001, 0.005, [0, 0, 0], f_b))
    np.testing.assert_allclose(final.position_w, [10.0, 20.0, -30.0], atol=1e-9)
    np.testing.assert_allclose(final.velocity_w, 0.0, atol=1e-10)
    assert (final.rotation * C.inv()).magnitude() < 1e-12


def test_stationary_on_a_rotating_earth():
    earth = EarthModel(latitude_deg=50.0, runway_heading_deg=30.0, earth_rotation=True)
    C = Rotation.from_euler("ZYX", [0.3, 0.0, 0.0])
    to_body = C.inv()
    n = 12001
    t = np.arange(n) * 0.005
    gyro = np.tile(to_body.apply(earth.omega_ie_w), (n, 1))
    accel = np.tile(to_body.apply(-earth.gravity([0.0, 0.0, 0.0])), (n, 1))
    # a body fixed to the Earth keeps C_b^w: ω_ib = ω_ie, f = -g
    final = Strapdown(earth).propagate(NavState.from_rotation(0, [0, 0, 0], [0, 0, 0], C),
                                       ImuSamples(t, gyro, accel))
    np.testing.assert_allclose(final.position_w, 0.0, atol=1e-8)
    assert (final.rotation * C.inv()).magnitude() < 1e-12


def test_constant_rate_attitude_is_exact():
    omega = np.array([0.3, -0.2, 0.5])
    T = 30.0
    state = NavState(0.0, [0, 0, 0], [0, 0, 0])
    for dt in (0.005, 0.1):  # exact for a constant rate, whatever the step
        n = round(T / dt) + 1
        final = Strapdown().propagate(state, _samples(n, dt, omega, [0, 0, -G]))
        expected = Rotation.from_rotvec(omega * T)
        assert (final.rotation * expected.inv()).magnitude() < 1e-11


def test_constant_specific_force_without_rotation():
    a = np.array([1.0, -2.0, 0.5])
    final = Strapdown().propagate(NavState(0.0, [0, 0, 0], [3.0, 0, 0]),
                                  _samples(2001, 0.01, [0, 0, 0], a - [0, 0, G]))
    T = 20.0
    np.testing.assert_allclose(final.velocity_w, [3.0, 0, 0] + a * T, atol=1e-10)
    np.testing.assert_allclose(final.position_w, [3.0 * T, 0, 0] + 0.5 * a * T**2, atol=1e-8)


@pytest.fixture(scope="module")
def approach_60s():
    return simulate(Scenario().replace(approach={"duration_s": 60.0, "start_distance_m": 4300.0}),
                    observe_frames=False)


def _final_errors(sim, samples):
    tr = Strapdown(sim.earth).integrate(sim.initial_state, samples)
    truth_final = sim.truth.final
    pos = np.linalg.norm(tr.final.position_w - truth_final.position_w)
    att = (tr.final.rotation * truth_final.rotation.inv()).magnitude()
    return pos, att


def test_ideal_imu_60s_approach_at_200hz(approach_60s):
    pos, att = _final_errors(approach_60s, approach_60s.imu_ideal)
    assert pos < 0.05
    assert att < 1e-4


def test_error_order_when_rate_is_halved(approach_60s):
    sim = approach_60s
    full = _final_errors(sim, sim.imu_ideal)
    ideal = sim.imu_ideal
    half = _final_errors(sim, ImuSamples(ideal.t[::2], ideal.gyro[::2], ideal.accel[::2]))
    # second order (or better): halving the rate multiplies the error by at least ~4
    assert half[0] / full[0] > 3.5
    assert half[1] / full[1] > 3.5


def test_uneven_sample_intervals():
    sim = simulate(Scenario().replace(imu={"stamp_jitter_s": 4e-4}), observe_frames=False)
    assert np.std(np.diff(sim.imu.t)) > 3e-4
    pos, att = _final_errors(sim, sim.imu_ideal)
    assert pos < 0.05 and att < 1e-4


def test_earth_rotation_consistency():
    scenario = Scenario().replace(earth={"latitude_deg": 45.0, "earth_rotation": True,
                                         "runway_heading_deg": 80.0})
    sim = simulate(scenario, observe_frames=False)
    pos, att = _final_errors(sim, sim.imu_ideal)
    assert pos < 0.05 and att < 1e-4
    # ignoring it costs metres (the Coriolis term at 70 m/s is ~7e-3 m/s²)
    tr = Strapdown(EarthModel(latitude_deg=45.0)).integrate(sim.initial_state, sim.imu_ideal)
    assert np.linalg.norm(tr.final.position_w - sim.truth.final.position_w) > 1.0


def test_spherical_gravity_matches_between_simulator_and_ins():
    """Gravity is written twice, numpy (EarthModel.gravity, the simulator's truth) and compiled
    (the INS loop); with spherical gravity and Earth rotation the ideal IMU must still integrate
    back to the truth, and a flat-gravity INS must not."""
    scenario = Scenario().replace(earth={"latitude_deg": 52.0, "height_m": 300.0,
                                         "earth_rotation": True, "spherical": True,
                                         "runway_heading_deg": 250.0})
    sim = simulate(scenario, observe_frames=False)
    pos, att = _final_errors(sim, sim.imu_ideal)
    assert pos < 0.05 and att < 1e-4
    flat = EarthModel(latitude_deg=52.0, height_m=300.0, runway_heading_deg=250.0,
                      earth_rotation=True)
    tr = Strapdown(flat).integrate(sim.initial_state, sim.imu_ideal)
    assert np.linalg.norm(tr.final.position_w - sim.truth.final.position_w) > 1.0


@pytest.mark.parametrize(("field", "index", "match"), [("gyro", 5, "non-finite"),
                                                       ("accel", 7, "non-finite")])
def test_nan_samples_are_rejected(field, index, match):
    n = 10
    data = {"t": np.arange(n) * 0.005, "gyro": np.zeros((n, 3)), "accel": np.zeros((n, 3))}
    data[field][index, 1] = np.nan
    with pytest.raises(InvalidImuError, match=f"{match}.*index {index}"):
        ImuSamples(**data)


def test_non_monotonic_time_is_rejected():
    t = np.array([0.0, 0.005, 0.010, 0.009, 0.02])
    with pytest.raises(InvalidImuError, match=r"increase strictly.*sample 3"):
        ImuSamples(t, np.zeros((5, 3)), np.zeros((5, 3)))


def test_initial_time_must_match():
    with pytest.raises(InvalidImuError, match="initial state"):
        Strapdown().integrate(NavState(1.0, [0, 0, 0], [0, 0, 0]),
                              _samples(3, 0.005, [0, 0, 0], [0, 0, -G]))


def _integrate_exact(t, rotation, omega_b, p, v, acc, earth):
    """The INS on ideal samples of an analytic motion: IMU states against the truth at the end."""
    w_ie = earth.omega_ie_w
    to_body = rotation.inv()
    gyro = omega_b + to_body.apply(np.tile(w_ie, (len(t), 1)))
    accel = to_body.apply(acc - earth.gravity(p) + 2.0 * np.cross(w_ie, v))
    track = Strapdown(earth).integrate(NavState.from_rotation(0.0, p[0], v[0], rotation[0]),
                                       ImuSamples(t, gyro, accel))
    return (np.linalg.norm(track.position_w[-1] - p[-1]),
            np.linalg.norm(track.velocity_w[-1] - v[-1]),
            (rotation[-1] * track.rotation[-1].inv()).magnitude())


def test_coning_motion():
    """Classic coning, C(t) = Rz(Ωt) Rx(β) Rz(-Ωt), 2 Hz, β = 2°, 10 s at 200 Hz: exact rate
    ω_b = Ω(-sin β sin Ωt, sin β cos Ωt, cos β - 1). Measured 5.0e-5 rad; without the coning term
    of the rotation vector 1.0e-4."""
    t = np.arange(2001) * 0.005
    W, b = 2 * np.pi * 2.0, np.radians(2.0)
    rot = (Rotation.from_euler("z", (W * t)[:, None]) * Rotation.from_euler("x", b)
           * Rotation.from_euler("z", (-W * t)[:, None]))
    omega = W * np.column_stack([-np.sin(b) * np.sin(W * t), np.sin(b) * np.cos(W * t),
                                 np.full_like(t, np.cos(b) - 1.0)])
    still = np.tile([0.0, 0.0, -100.0], (len(t), 1))
    _, _, attitude = _integrate_exact(t, rot, omega, still, 0 * still, 0 * still, EarthModel())
    assert attitude < 6e-5


def test_sculling_motion():
    """Classic sculling: rotation about x of 3° at 2 Hz and 3 m/s² along y in phase, 10 s at
    200 Hz. Single-axis rotation is integrated exactly (measured 3e-16 rad), so the velocity error
    is the specific-force integration alone: measured 3.4e-8 m/s; with the linear model's
    dt²/12 cross terms 4.4e-5; without the rotation term ½ θ x Δv it fails too."""
    t = np.arange(2001) * 0.005
    W, th, A = 2 * np.pi * 2.0, np.radians(3.0), 3.0
    zero = np.zeros_like(t)
    rot = Rotation.from_rotvec(np.column_stack([th * np.sin(W * t), zero, zero]))
    omega = np.column_stack([th * W * np.cos(W * t), zero, zero])
    p = np.column_stack([zero, -A / W**2 * np.cos(W * t), zero - 100.0])
    v = np.column_stack([zero, A / W * np.sin(W * t), zero])
    acc = np.column_stack([zero, A * np.cos(W * t), zero])
    _, velocity, attitude = _integrate_exact(t, rot, omega, p, v, acc, EarthModel())
    assert attitude < 1e-12 and velocity < 1e-7


def test_mid_step_gravity_and_coriolis():
    """Constant acceleration on a rotating Earth with spherical gravity, attitude fixed in w: the
    specific force is then linear in time to first order, so the mechanization is exact but for
    the gravity and Coriolis it evaluates mid-step. 100 s at 200 Hz, from 70 m/s, diving and
    slowing: measured 1.4e-5 m; with gravity, or Coriolis, taken at the step's start instead the
    bound fails."""
    earth = EarthModel(latitude_deg=50.0, runway_heading_deg=30.0, earth_rotation=True,
                       spherical=True)
    t = np.arange(20001) * 0.005
    a = np.array([0.3, 0.8, 0.6])
    v0 = np.array([5.0, -70.0, 10.0])
    p0 = np.array([0.0, 9000.0, -3000.0])
    p = p0 + np.outer(t, v0) + 0.5 * np.outer(t**2, a)
    v = v0 + np.outer(t, a)
    acc = np.tile(a, (len(t), 1))
    rot = Rotation.from_euler("ZYX", np.tile([0.3, 0.05, -0.02], (len(t), 1)))
    position, _, _ = _integrate_exact(t, rot, np.zeros((len(t), 3)), p, v, acc, earth)
    assert position < 2e-4
