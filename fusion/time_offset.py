"""The camera-IMU time offset as a filter state (Li & Mourikis 2014; OpenVINS's ``calib_camimu_dt``).

A frame's exposure, on the IMU clock, is at ``t_e = stamp - latency_s + t_d``: ``latency_s`` is the
known part (:class:`fusion.config.FilterConfig`), ``t_d`` the unknown rest, estimated as a
constant (error component :data:`fusion.error_state.TIME_OFFSET`). The filter meets the frame at
``t_k = stamp - latency_s`` (the epochs are laid into the IMU grid once) and predicts it from the
state extrapolated to ``t_k + t̂_d`` with the IMU's own motion:

    p(t_k + τ) = p + v τ,    C(t_k + τ) = C exp([∫ω dt]x),    ω = ω_meas - b_g,

(the acceleration term ``a τ²/2`` is a millimetre for the tens of milliseconds an offset spans),
and ``ω_w = C(t_k + τ) ω(t_k + τ)``. The error of the extrapolated state is then
``δp_e = δp + τ δv + v δt_d`` and ``δθ_e = δθ + ω_w δt_d``, so a camera measurement's ``H``,
computed by its model at the extrapolated state, becomes

    H_full = [H_p, H_v + τ H_p, H_θ, H_ba, H_bg, H_p v + H_θ ω_w].

A state initialised from the first frames' solves (:func:`fusion.initialisation.initialise_from_lines`)
was taken at the wrong times as well, so its errors are ``δp = -v t_d`` and ``δθ = -ω̄_w t_d``
(``ω̄_w`` the mean rate over the initialisation's window, whose fixes it averages) and the prior
must say so (:func:`correlate_initial_state`), or the first frames contradict it and the gate
rejects them.

An offset moves a position fix by ``v t_d``: with a constant velocity that is a constant position
error, indistinguishable from one, so the offset is observed through the changes of ``v`` and,
in the tightly coupled mode, through the rotation the image sees (``ω_w t_d``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from fusion.error_state import (
    ATT,
    POS,
    TIME_OFFSET,
    VEL,
    _quaternion_product,
    _rotvec_quaternion,
    quaternion_matrix,
)
from fusion.measurements import MeasurementMatrices


def extrapolate(x: NDArray[np.float64], t: NDArray[np.float64], gyro: NDArray[np.float64],
                t_k: float, tau: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The nominal vector ``x`` at ``t_k`` moved to ``t_k + tau`` (module docstring), and the
    world-frame rate there. The attitude turns by the measured rate (``gyro`` at times ``t``,
    less the state's bias) integrated over the interval, not by one sample's rate times ``tau``:
    in turbulence the rate changes by ~0.1 rad/s² and over 30 ms the difference is a few times
    the attitude's σ in the tightly coupled mode."""
    rates = gyro - x[13:16]
    t_e = t_k + tau
    lo, hi = min(t_k, t_e), max(t_k, t_e)
    inside = t[(t > lo) & (t < hi)]
    nodes = np.concatenate([[lo], inside, [hi]])
    w = np.column_stack([np.interp(nodes, t, rates[:, c]) for c in range(3)])
    turn_b = np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(nodes)[:, None], axis=0)
    turn_b = turn_b if tau >= 0 else -turn_b
    C = quaternion_matrix(x[6:10])
    out = x.copy()
    out[0:3] = x[0:3] + x[3:6] * tau
    # C(t_k + τ) = C exp([θ_b]x) = exp([C θ_b]x) C
    out[6:10] = _quaternion_product(_rotvec_quaternion(C @ turn_b), x[6:10])
    rate_e = np.array([np.interp(t_e, t, rates[:, c]) for c in range(3)])
    return out, quaternion_matrix(out[6:10]) @ rate_e


def with_offset_column(m: MeasurementMatrices, velocity_w: NDArray[np.float64],
                       omega_w: NDArray[np.float64], tau: float) -> MeasurementMatrices:
    """``H`` of a camera measurement made at the extrapolated state, on the error state with the
    time offset (module docstring)."""
    H = m.H
    full = np.zeros((H.shape[0], H.shape[1] + 1))
    full[:, :H.shape[1]] = H
    full[:, VEL] += tau * H[:, POS]
    full[:, -1] = H[:, POS] @ velocity_w + H[:, ATT] @ omega_w
    return replace(m, H=full)


def correlate_initial_state(P: NDArray[np.float64], sensitivity: NDArray[np.float64]
                            ) -> NDArray[np.float64]:
    """The prior ``P`` (the offset's variance at :data:`fusion.error_state.TIME_OFFSET`,
    uncorrelated; the lines' error states may follow it) of a state
    solved from frames stamped with the same offset: ``δx ← δx - J δt_d`` with ``J`` the state's
    ``sensitivity`` to the frames' times (:attr:`fusion.initialisation.Initialisation.time_sensitivity`:
    ``v`` for the position, the window's mean ``ω_w`` for the attitude)."""
    T = np.eye(len(P))
    T[:len(sensitivity), TIME_OFFSET] = -np.asarray(sensitivity, float)
    return T @ P @ T.T
