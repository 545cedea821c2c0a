"""Error-state algebra and the propagated transition matrix against numerical Jacobians."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.earth import EarthModel
from fusion.error_state import (
    ImuNoise,
    NominalState,
    difference,
    error_dynamics,
    gravity_jacobian,
    inject,
    reset_jacobian,
)
from fusion.eskf import ErrorStateKalmanFilter, ImuGrid
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate

NO_NOISE = ImuNoise(0.0, 0.0, 0.0, 0.0, 1.0, 1.0)


@pytest.fixture(scope="module", params=["rotating, spherical", "flat"])
def approach(request):
    """2 s of the default approach's corrupted IMU, Earth rotation and spherical gravity on, or
    flat gravity with its free-air gradient and no Earth rate (the compiled propagation skips the
    terms that are zero there)."""
    earth = {"latitude_deg": 50.0, "earth_rotation": request.param != "flat",
             "spherical": request.param != "flat"}
    scenario = Scenario(seed=5).replace(approach={"start_distance_m": 600.0}, earth=earth)
    return simulate(scenario, observe_frames=False)


def _propagate(sim, x, n):
    f = ErrorStateKalmanFilter(NominalState.from_vector(0.0, x), np.eye(15), NO_NOISE, sim.earth)
    t = sim.imu.t[:n]
    grid = ImuGrid.on(t, t, sim.imu.gyro[:n], sim.imu.accel[:n], 1.0, 0.0, 0.0)
    Phi, _ = f.propagate(grid, 0, n - 1)
    return f.x, Phi


def test_transition_matrix_matches_perturbed_mechanization(approach):
    """Φ over 2 s (400 steps) against re-running the nominal INS from perturbed states."""
    n = 401
    x0 = np.concatenate([approach.truth.position_w[0], approach.truth.velocity_w[0],
                         approach.truth.quaternion[0], [1e-3, -2e-3, 3e-3], [1e-5, 2e-5, -1e-5]])
    x1, Phi = _propagate(approach, x0, n)
    steps = [1.0] * 6 + [1e-4] * 3 + [1e-3] * 3 + [1e-6] * 3
    for k, h in enumerate(steps):
        d = np.zeros(15)
        d[k] = h
        xp, _ = _propagate(approach, inject(x0, d), n)
        xm, _ = _propagate(approach, inject(x0, -d), n)
        numerical = (difference(xp, x1) - difference(xm, x1)) / 2.0
        predicted = Phi @ d
        # position and velocity errors propagate linearly, but for the gravity gradient held
        # over the 2 s (measured 6e-7); the others carry the first-order Φ per 5 ms step
        # (measured 0.48 %)
        bound = 1e-6 if k < 6 else 6e-3
        assert np.abs(numerical - predicted).max() <= bound * np.abs(predicted).max(), k


def test_dense_F_is_the_kernels_matrix(approach):
    """One step of the compiled propagation equals I + F dt with the documented dense F."""
    x0 = np.concatenate([approach.truth.position_w[0], approach.truth.velocity_w[0],
                         approach.truth.quaternion[0], np.zeros(6)])
    _, Phi = _propagate(approach, x0, 2)
    dt = approach.imu.t[1] - approach.imu.t[0]
    f_mean = 0.5 * (approach.imu.accel[0] + approach.imu.accel[1])
    F = error_dynamics(x0[6:10], f_mean, approach.earth, x0[0:3])
    # the kernel's f_w also carries the body's rotation over the step (O(ω dt) of C f): measured
    # 6e-5 of the largest entry of F dt
    np.testing.assert_allclose(Phi, np.eye(15) + F * dt, atol=1e-4 * dt * np.abs(F).max())


def test_inject_and_difference_invert_each_other(rng):
    x = np.concatenate([rng.normal(size=6), Rotation.random(random_state=1).as_quat(),
                        rng.normal(size=6)])
    dx = rng.normal(scale=0.1, size=15)
    np.testing.assert_allclose(difference(inject(x, dx), x), dx, atol=1e-12)


def test_reset_jacobian_is_the_derivative_of_the_reset(rng):
    """δθ⁺ = log(exp(δθ) exp(-δθ̂)): its derivative at δθ = δθ̂ against central differences."""
    hat = np.array([0.02, -0.03, 0.05])

    def reset(a):
        return (Rotation.from_rotvec(a) * Rotation.from_rotvec(hat).inv()).as_rotvec()

    h = 1e-7
    J = np.column_stack([(reset(hat + h * e) - reset(hat - h * e)) / (2 * h) for e in np.eye(3)])
    G = reset_jacobian(hat)[6:9, 6:9]
    # G is first-order BCH: exact to O(|δθ̂|²) (measured 0.15 |δθ̂|²), while the identity misses
    # by O(|δθ̂|)
    size = np.linalg.norm(hat)
    assert np.abs(G - J).max() <= 0.2 * size**2
    assert np.abs(np.eye(3) - J).max() > 0.3 * size


@pytest.mark.parametrize("spherical", [False, True])
def test_gravity_jacobian_against_central_differences(spherical):
    earth = EarthModel(latitude_deg=45.0, spherical=spherical)
    p = np.array([120.0, 3500.0, -180.0])
    h = 1.0
    J = np.column_stack([(earth.gravity(p + h * e) - earth.gravity(p - h * e)) / (2 * h)
                         for e in np.eye(3)])
    np.testing.assert_allclose(gravity_jacobian(earth, p), J, rtol=1e-5, atol=1e-12)
