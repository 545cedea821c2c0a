"""Fixed-interval Rauch-Tung-Striebel smoother over the filter's epochs, error-state form.

The filter stores, at every epoch ``k`` (each camera frame and attitude fix, whether it was used
or not), the predicted nominal state and covariance ``x⁻_k, P⁻_k``, the corrected ones
``x⁺_k, P⁺_k`` (after injection and reset) and the transition ``Φ_k`` from epoch ``k-1``: memory
grows with the camera rate, not the IMU rate. Backward, with ``⊟``/``⊞`` of the state space
(Särkkä 2013 §8.2; the error-state form as in Solà 2017 §7 and OpenVINS' docs):

    G_k   = P⁺_k Φ_(k+1)ᵀ (P⁻_(k+1))⁻¹
    Δ     = x^s_(k+1) ⊟ x⁻_(k+1)
    x^s_k = x⁺_k ⊞ G_k Δ
    P^s_k = J_r [P⁺_k + G_k (J_o P^s_(k+1) J_oᵀ - P⁻_(k+1)) G_kᵀ] J_rᵀ

``J_o`` re-expresses the smoothed covariance about ``x⁻_(k+1)`` instead of ``x^s_(k+1)`` and
``J_r`` about the new ``x^s_k`` (the reset Jacobians of the injected corrections); both are the
identity in a vector space, where this is the textbook RTS (the tests compare it with filterpy's).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fusion.error_state import ATT, difference, inject, reset_jacobian


class StateSpace(Protocol):
    def difference(self, a: NDArray, b: NDArray) -> NDArray: ...
    def inject(self, x: NDArray, dx: NDArray) -> NDArray: ...
    def offset_jacobian(self, offset: NDArray) -> NDArray: ...
    def reset_jacobian(self, dx: NDArray) -> NDArray: ...


class VectorSpace:
    """Plain vectors: ``⊟`` is ``-``, ``⊞`` is ``+``."""

    def __init__(self, n: int) -> None:
        self.n = n

    def difference(self, a: NDArray, b: NDArray) -> NDArray:
        return a - b

    def inject(self, x: NDArray, dx: NDArray) -> NDArray:
        return x + dx

    def offset_jacobian(self, offset: NDArray) -> NDArray:
        return np.eye(self.n)

    def reset_jacobian(self, dx: NDArray) -> NDArray:
        return np.eye(self.n)


class NavigationSpace:
    """The filter's nominal state with the error state of :mod:`fusion.error_state`."""

    def difference(self, a: NDArray, b: NDArray) -> NDArray:
        return difference(a, b)

    def inject(self, x: NDArray, dx: NDArray) -> NDArray:
        return inject(x, dx)

    def offset_jacobian(self, offset: NDArray) -> NDArray:
        # exp(δ⁻) = exp(δ^s) exp(Δ): δ⁻ ≈ δ^s + Δ - ½ [Δ]x δ^s
        return reset_jacobian(-offset[ATT], len(offset))

    def reset_jacobian(self, dx: NDArray) -> NDArray:
        return reset_jacobian(dx[ATT], len(dx))


def rts_smooth(x_post: NDArray, P_post: NDArray, x_pred: NDArray, P_pred: NDArray, Phi: NDArray,
               space: StateSpace) -> tuple[NDArray, NDArray]:
    """Smoothed states and covariances at every epoch.

    ``x_post, P_post`` (N, ...) are the corrected estimates; ``x_pred[k], P_pred[k]`` the prediction
    of epoch ``k`` from ``k-1`` through ``Phi[k]`` (entry 0 unused).
    """
    n = len(x_post)
    x_s = np.array(x_post, float, copy=True)
    P_s = np.array(P_post, float, copy=True)
    # the gains depend on the filter's covariances only: one batched solve
    gains = np.swapaxes(np.linalg.solve(P_pred[1:], Phi[1:] @ P_post[:-1]), 1, 2)
    for k in range(n - 2, -1, -1):
        G = gains[k]
        offset = space.difference(x_s[k + 1], x_pred[k + 1])
        J_o = space.offset_jacobian(offset)
        dx = G @ offset
        x_s[k] = space.inject(x_post[k], dx)
        P = P_post[k] + G @ (J_o @ P_s[k + 1] @ J_o.T - P_pred[k + 1]) @ G.T
        J_r = space.reset_jacobian(dx)
        P = J_r @ P @ J_r.T
        P_s[k] = 0.5 * (P + P.T)
    return x_s, P_s
