"""IMU error models: generated noise against each preset's figures and Gauss-Markov theory."""

import numpy as np
import pytest

from fusion.allan import allan_deviation
from fusion.errors import FusionError
from fusion.imu_model import DEG, HOUR, PRESETS, ImuGrade, corrupt, preset
from fusion.ins import ImuSamples

RATE = 200.0


def _zeros(seconds, rate=RATE):
    n = int(seconds * rate)
    return ImuSamples(np.arange(n) / rate, np.zeros((n, 3)), np.zeros((n, 3)))


def test_presets_are_the_issue_table():
    tac = PRESETS["tactical"]
    assert tac.gyro_arw == pytest.approx(0.1 * DEG / 60.0)
    assert tac.gyro_bias_instability == pytest.approx(0.5 * DEG / HOUR)
    assert tac.accel_vrw == pytest.approx(0.02 / 60.0)
    assert tac.accel_bias_instability == pytest.approx(10e-6 * 9.80665)
    assert PRESETS["consumer"].accel_turn_on_bias == pytest.approx(40e-3 * 9.80665)


@pytest.mark.parametrize("name", list(PRESETS))
def test_random_walk_coefficients_match_preset(name, rng):
    grade = PRESETS[name]
    meas, errors = corrupt(_zeros(900.0), grade, rng)
    for axis in range(3):
        arw = allan_deviation(meas.gyro[:, axis] - errors.gyro_bias[:, axis], RATE).random_walk()
        vrw = allan_deviation(meas.accel[:, axis] - errors.accel_bias[:, axis], RATE).random_walk()
        assert arw == pytest.approx(grade.gyro_arw, rel=0.10)
        assert vrw == pytest.approx(grade.accel_vrw, rel=0.10)


def test_random_walk_read_through_the_bias(rng):
    """The short-τ reading includes the bias: it must still give the ARW for a tactical IMU."""
    grade = PRESETS["tactical"]
    meas, _ = corrupt(_zeros(900.0), grade, rng)
    assert allan_deviation(meas.gyro[:, 0], RATE).random_walk() == pytest.approx(grade.gyro_arw,
                                                                               rel=0.10)


def test_turn_on_bias_and_gauss_markov_sigma(rng):
    grade = PRESETS["industrial"]
    runs = [corrupt(_zeros(2.0, 50.0), grade, rng)[1] for _ in range(1500)]
    to = np.array([r.gyro_turn_on for r in runs])
    assert np.std(to) == pytest.approx(grade.gyro_turn_on_bias, rel=0.05)
    gm = np.array([r.gyro_bias[0] - r.gyro_turn_on for r in runs])  # stationary start
    assert np.std(gm) == pytest.approx(grade.gyro_bias_instability, rel=0.05)


def test_gauss_markov_allan_deviation_matches_theory(rng):
    sigma, tau, rate = 1.0, 50.0, 10.0
    grade = ImuGrade("gm", 0.0, sigma, 0.0, 0.0, 0.0, 0.0, bias_correlation_time=tau)
    T = np.array([5.0, 20.0, 50.0, 200.0])
    curves = []
    for _ in range(12):
        _, err = corrupt(_zeros(4000.0, rate), grade, rng)
        res = allan_deviation(err.gyro_bias[:, 0], rate, taus=T)
        curves.append(res.adev**2)
    avar = np.mean(curves, axis=0)
    x = T / tau
    theory = sigma**2 / x**2 * (2 * x - 3 + 4 * np.exp(-x) - np.exp(-2 * x))
    np.testing.assert_allclose(avar, theory, rtol=0.15)


def test_same_seed_same_errors():
    a, ea = corrupt(_zeros(10.0), PRESETS["consumer"], np.random.default_rng(3))
    b, eb = corrupt(_zeros(10.0), PRESETS["consumer"], np.random.default_rng(3))
    np.testing.assert_array_equal(a.gyro, b.gyro)
    np.testing.assert_array_equal(ea.accel_bias, eb.accel_bias)


def test_scale_factor_and_misalignment(rng):
    grade = ImuGrade("sf", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gyro_scale_factor=1e-3,
                     gyro_misalignment=1e-3)
    n = 100
    ideal = ImuSamples(np.arange(n) / RATE, np.tile([1.0, 0.0, 0.0], (n, 1)), np.zeros((n, 3)))
    meas, err = corrupt(ideal, grade, rng)
    np.testing.assert_allclose(meas.gyro, np.tile(err.gyro_matrix[:, 0], (n, 1)), atol=1e-15)
    assert 0 < abs(err.gyro_matrix[0, 0] - 1) < 5e-3 and err.gyro_matrix[1, 0] != 0


def test_random_walk_bias_model(rng):
    grade = ImuGrade("rw", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, bias_correlation_time=10.0,
                     bias_model="random_walk")
    ends = np.array([corrupt(_zeros(10.0, 20.0), grade, rng)[1].gyro_bias[-1, 0]
                     for _ in range(1500)])
    assert np.std(ends) == pytest.approx(1.0, rel=0.07)  # σ reaches the figure after τ


def test_unknown_preset_and_bad_values():
    with pytest.raises(FusionError, match="unknown IMU grade"):
        preset("military")
    with pytest.raises(FusionError, match="gyro_arw"):
        ImuGrade("bad", -1.0, 0, 0, 0, 0, 0)
