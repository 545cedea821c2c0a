"""The filter's update and the smoother against filterpy, the reference implementation."""

from itertools import pairwise

import numpy as np
from filterpy.kalman import KalmanFilter

from fusion._jit_cache import drop_stale_caches
from fusion.earth import EarthModel
from fusion.error_state import ATT, ImuNoise, NominalState, reset_jacobian
from fusion.eskf import ErrorStateKalmanFilter, ImuGrid, gate_threshold
from fusion.ins import ImuSamples
from fusion.measurements import MeasurementMatrices
from fusion.smoother import VectorSpace, rts_smooth


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + np.eye(n) * 1e-3 * scale**2


def _filter(rng):
    state = NominalState(0.0, np.zeros(3), np.zeros(3), np.array([0.0, 0, 0, 1]), np.zeros(3),
                         np.zeros(3))
    return ErrorStateKalmanFilter(state, _random_spd(rng, 15, 0.05), ImuNoise(0, 0, 0, 0, 1, 1),
                                  EarthModel())


def test_update_matches_filterpys_joseph_update_then_resets(rng):
    esk = _filter(rng)
    H = rng.normal(size=(5, 15))
    R = _random_spd(rng, 5, 0.1)
    y = rng.normal(size=5) * 0.1
    kf = KalmanFilter(dim_x=15, dim_z=5)
    kf.x, kf.P, kf.H, kf.R = np.zeros(15), esk.P.copy(), H, R
    kf.update(y)  # filterpy's update is the Joseph form
    outcome = esk.update(MeasurementMatrices(y, H, R))
    assert outcome.accepted
    np.testing.assert_allclose(outcome.correction, kf.x, rtol=1e-10, atol=1e-14)
    G = reset_jacobian(kf.x[ATT])
    np.testing.assert_allclose(esk.P, G @ kf.P @ G.T, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(esk.x[0:6], kf.x[0:6], atol=1e-14)
    assert np.isclose(outcome.nis, kf.mahalanobis**2, rtol=1e-10)


def test_gate_rejects_an_outlier_and_leaves_the_state(rng):
    esk = _filter(rng)
    H = np.zeros((3, 15))
    H[:, 0:3] = np.eye(3)
    R = np.eye(3) * 1e-4
    S = H @ esk.P @ H.T + R
    y = np.linalg.cholesky(S) @ np.array([4.0, 0.0, 0.0])  # NIS 16: ×1.5 gives 36, ×0.5 gives 4
    P0, x0 = esk.P.copy(), esk.x.copy()
    outcome = esk.update(MeasurementMatrices(y * 1.5, H, R), gate_probability=0.999)
    assert np.isclose(outcome.nis, 36.0) and not outcome.accepted
    np.testing.assert_array_equal(esk.P, P0)
    np.testing.assert_array_equal(esk.x, x0)
    assert esk.update(MeasurementMatrices(y * 0.5, H, R), gate_probability=0.999).accepted
    assert np.isclose(gate_threshold(0.999, 3), 16.2662, atol=1e-3)


def test_rts_smoother_matches_filterpy_on_a_linear_model(rng):
    dt, n = 0.1, 60
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * 0.5
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F, kf.Q, kf.H, kf.R = F, Q, np.array([[1.0, 0.0]]), np.array([[0.4]])
    kf.x, kf.P = np.array([0.0, 1.0]), np.eye(2) * 4.0
    truth = np.array([0.0, 1.0])
    xs, Ps, xp, Pp = [], [], [], []
    for _ in range(n):
        truth = F @ truth + rng.multivariate_normal(np.zeros(2), Q)
        kf.predict()
        xp.append(kf.x.copy())
        Pp.append(kf.P.copy())
        kf.update(truth[:1] + rng.normal(0.0, np.sqrt(0.4), 1))
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    x_ref, P_ref, _, _ = kf.rts_smoother(np.array(xs), np.array(Ps), np.array([F] * n),
                                         np.array([Q] * n))
    x_s, P_s = rts_smooth(np.array(xs), np.array(Ps), np.array(xp), np.array(Pp),
                          np.array([F] * n), VectorSpace(2))
    np.testing.assert_allclose(x_s, x_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P_s, P_ref, rtol=1e-9, atol=1e-12)


def _variance_after_a_gap(inserted: int) -> np.ndarray:
    """Attitude, velocity and position variance growth over a 0.5 s IMU gap (200 Hz either
    side, at rest), with ``inserted`` measurement epochs splitting the gap."""
    t = np.concatenate([np.arange(0.0, 1.0, 0.005), np.arange(1.5, 2.0, 0.005)])
    f = np.tile([0.0, 0.0, -9.80665], (len(t), 1))
    imu = ImuSamples(t, np.zeros((len(t), 3)), f)
    epochs = list(np.linspace(1.0, 1.5, inserted + 2)[1:-1])
    grid_t, gyro, accel, index = imu.with_times([0.0, *epochs, t[-1]])
    grid = ImuGrid.on(imu.t, grid_t, gyro, accel, gap_s=0.05, rate_sigma=0.1, accel_sigma=3.0)
    state = NominalState(0.0, np.zeros(3), np.zeros(3), np.array([0.0, 0, 0, 1]), np.zeros(3),
                         np.zeros(3))
    esk = ErrorStateKalmanFilter(state, np.eye(15) * 1e-12, ImuNoise(0, 0, 0, 0, 0, 0),
                                 EarthModel())
    gaps = 0
    for i0, i1 in pairwise(index):
        gaps += esk.propagate(grid, int(i0), int(i1))[1]
    assert gaps == 1
    return np.diag(esk.P)[[6, 3, 0]]


def test_an_imu_gap_inflates_the_covariance_however_the_epochs_split_it():
    """At the end of a 0.5 s gap the attitude variance has grown by (σ_ω T)² with or without
    measurement epochs inside it (before, the epochs cut the gap into intervals too short to
    count, and it grew by nothing). Velocity and position grow by at least their direct terms
    (σ_a T)² and (σ_a T²/2)²; with epochs inside, the attitude error acts on them during the gap
    instead of only from its end, so more."""
    whole, split = _variance_after_a_gap(0), _variance_after_a_gap(9)
    gap = 0.505  # from the last sample before 1 s to 1.5 s
    np.testing.assert_allclose(split[0], whole[0], rtol=1e-9)
    np.testing.assert_allclose(whole[0], (0.1 * gap) ** 2, rtol=1e-3)
    assert (3.0 * gap) ** 2 <= whole[1] <= split[1]
    assert (3.0 * gap**2 / 2) ** 2 <= whole[2] <= split[2]


def test_a_kernels_cache_is_dropped_when_code_it_calls_changes(tmp_path):
    """numba invalidates a cache only when its own file changes, yet the cache holds the code of
    the functions it calls (``fusion._jit_cache``)."""
    module, dependency = tmp_path / "loop.py", tmp_path / "step.py"
    module.write_text("# calls step\n")
    dependency.write_text("def step(): return 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    entries = [cache / "loop.run-12.py311.nbi", cache / "loop.run-12.py311.1.nbc"]
    other = cache / "step.step-1.py311.nbi"
    for path in (*entries, other):
        path.write_bytes(b"compiled")
    assert drop_stale_caches(str(module), [str(dependency)])  # no stamp yet: built from unknown code
    assert not any(p.exists() for p in entries) and other.exists()
    for path in entries:
        path.write_bytes(b"compiled")
    assert not drop_stale_caches(str(module), [str(dependency)])  # unchanged: kept
    assert all(p.exists() for p in entries)
    dependency.write_text("def step(): return 2\n")
    assert drop_stale_caches(str(module), [str(dependency)])
    assert not any(p.exists() for p in entries)
