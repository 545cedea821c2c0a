"""The lines' correlated errors as filter states (``fusion.line_bias``): the Gauss-Markov
propagation against the continuous Lyapunov equation, and the filter on lines whose errors are
correlated in time (the Monte Carlo with such lines is in ``tests/test_filter.py``)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fusion.errors import FusionError
from fusion.line_bias import N_LINE_BIAS, CorrelatedLineErrors


def test_propagation_against_the_lyapunov_equation():
    """``Ṗ = F P + P Fᵀ + Q_c`` with ``F = -I/τ`` and ``Q_c = 2σ²/τ`` on the error states (zero
    elsewhere: the INS part has its own propagation), integrated numerically, against the
    closed form; the estimate and the transition rows decay by ``exp(-Δt/τ)``."""
    sigma, tau, start, dt = 0.7, 5.0, 16, 0.37
    n = start + N_LINE_BIAS
    rng = np.random.default_rng(3)
    A = rng.normal(size=(n, n))
    P0 = A @ A.T + n * np.eye(n)
    F = np.zeros((n, n))
    F[start:, start:] = -np.eye(N_LINE_BIAS) / tau
    Qc = np.zeros((n, n))
    Qc[start:, start:] = 2.0 * sigma**2 / tau * np.eye(N_LINE_BIAS)
    ode = solve_ivp(lambda t, p: (F @ p.reshape(n, n) + p.reshape(n, n) @ F.T + Qc).ravel(),
                    (0.0, dt), P0.ravel(), rtol=1e-11, atol=1e-12)
    expected = ode.y[:, -1].reshape(n, n)
    model = CorrelatedLineErrors(sigma, tau, start)
    P, Phi = P0.copy(), np.eye(n)
    x = np.arange(n + 1, dtype=float)  # nominal: one longer (the quaternion)
    model.propagate(x, P, Phi, dt)
    np.testing.assert_allclose(P, expected, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(Phi, expm(F * dt), atol=1e-12)
    np.testing.assert_allclose(x[start + 1:], np.arange(start + 1, n + 1) * np.exp(-dt / tau))
    np.testing.assert_array_equal(x[:start + 1], np.arange(start + 1))
    # stationary: the prior's σ² stays σ²
    P = np.zeros((n, n))
    P[start:, start:] = model.prior()[1]
    model.propagate(np.zeros(n + 1), P, None, 3.0)
    np.testing.assert_allclose(np.diag(P)[start:], sigma**2)


@pytest.mark.parametrize("sigma, tau", [(-0.1, 5.0), (0.5, 0.0), (float("nan"), 5.0)])
def test_bad_parameters_are_named(sigma, tau):
    with pytest.raises(FusionError, match="line_bias"):
        CorrelatedLineErrors(sigma, tau, 15)
