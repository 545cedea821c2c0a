"""The filter's update and the smoother against filterpy, the reference implementation."""

import numpy as np
from filterpy.kalman import KalmanFilter

from fusion.earth import EarthModel
from fusion.error_state import ATT, ImuNoise, NominalState, reset_jacobian
from fusion.eskf import ErrorStateKalmanFilter, gate_threshold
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
