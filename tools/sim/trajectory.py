"""Analytic truth trajectory of an approach, with exact derivatives.

Position and attitude are closed-form functions of time with closed-form first and second
derivatives, so that the ideal IMU samples (angular rate and specific force in the IMU frame) are
exactly consistent with the truth and a strapdown integration of them reproduces it to within
the integrator's own truncation error.

* Along track the aircraft flies toward -y at constant ground speed, in the runway's best-fit
  rectangle frame (``w`` itself for a runway given by its size; a surveyed runway's threshold and
  direction otherwise).
* Height above the runway follows the glide path through the aim point (``reference_point_m``
  past the threshold), ``h(s) = tan γ · λ · softplus(s / λ)`` with ``s`` the distance before the
  aim point: the linear glide path far out, a smooth flare of scale ``λ`` near the aim point
  (``λ = 0``: no flare).
* Turbulence: lateral and vertical path perturbations and roll/pitch/yaw perturbations, each a
  sum of sinusoids with random frequencies (log-uniform in a band), phases and amplitudes drawn
  from the scenario's seed.
* Attitude (body FRD): yaw = course + crab (crosswind) + perturbation, pitch = flight-path angle
  + angle of attack + perturbation, roll = perturbation; ``C_b^w = Rz(ψ - 90°) Ry(θ) Rx(φ)``, so
  that zero angles point the nose down the approach (-y_w), the right wing along +x_w.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tools.sim.scenario import Scenario


class SmoothNoise:
    """Sum of sinusoids with exact derivatives; RMS ``sigma`` over a long time."""

    def __init__(self, rng: np.random.Generator, sigma: float, f_lo: float, f_hi: float,
                 components: int) -> None:
        self.omega = 2 * np.pi * np.exp(rng.uniform(np.log(f_lo), np.log(f_hi), components))
        self.phase = rng.uniform(0, 2 * np.pi, components)
        weights = rng.uniform(0.5, 1.5, components)
        # RMS of Σ A_i sin(.) is sqrt(Σ A_i² / 2)
        self.amp = sigma * weights * math.sqrt(2.0 / np.sum(weights**2))

    def __call__(self, t: NDArray, order: int = 0) -> NDArray:
        arg = np.outer(t, self.omega) + self.phase
        w = self.omega**order
        if order % 4 == 0:
            return np.sin(arg) @ (self.amp * w)
        if order % 4 == 1:
            return np.cos(arg) @ (self.amp * w)
        if order % 4 == 2:
            return -np.sin(arg) @ (self.amp * w)
        return -np.cos(arg) @ (self.amp * w)


def _softplus(x: NDArray) -> NDArray:
    return np.logaddexp(0.0, x)


def _sigmoid(x: NDArray) -> NDArray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


@dataclass(frozen=True)
class TruthSample:
    """Truth at times ``t``: position, velocity, acceleration (n, 3) in ``w``; attitude ``C_b^w``;
    body angular rate relative to ``w`` (n, 3) in the body frame."""

    t: NDArray[np.float64]
    position_w: NDArray[np.float64]
    velocity_w: NDArray[np.float64]
    acceleration_w: NDArray[np.float64]
    rotation: Rotation
    omega_wb_b: NDArray[np.float64]


class ApproachTrajectory:
    """The truth of a scenario's approach, evaluated at any times."""

    def __init__(self, scenario: Scenario) -> None:
        a, turb = scenario.approach, scenario.turbulence
        self.scenario = scenario
        # the approach is flown in the runway's (best-fit rectangle) frame, then placed in w: a
        # surveyed runway's threshold and direction, not the nominal length, fix the path
        runway = scenario.runway.build()
        self.R_wr, self.origin_w = runway.R_wr, runway.origin_w
        self.half_length = runway.half_length
        self.y0 = self.half_length + a.start_distance_m
        self.speed = a.ground_speed_mps
        self.tan_gamma = math.tan(math.radians(a.glide_slope_deg))
        self.y_ref = self.half_length - a.reference_point_m
        self.flare = a.flare_length_m
        self.aoa = math.radians(a.angle_of_attack_deg)
        self.crab = -math.atan2(a.crosswind_mps, a.ground_speed_mps)
        rng = np.random.default_rng([scenario.seed, 1])
        band = (turb.min_frequency_hz, turb.max_frequency_hz, turb.components)
        att = math.radians(turb.attitude_sigma_deg)
        self.noise = {name: SmoothNoise(rng, sigma, *band) for name, sigma in (
            ("x", turb.path_sigma_m), ("z", turb.path_sigma_m),
            ("roll", att), ("pitch", att), ("yaw", att))}

    def _height(self, s: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """h(s), dh/ds, d²h/ds² of the glide path with flare."""
        if self.flare == 0.0:
            return self.tan_gamma * s, np.full_like(s, self.tan_gamma), np.zeros_like(s)
        x = s / self.flare
        sig = _sigmoid(x)
        return (self.tan_gamma * self.flare * _softplus(x), self.tan_gamma * sig,
                self.tan_gamma * sig * (1 - sig) / self.flare)

    def evaluate(self, t: NDArray) -> TruthSample:
        t = np.asarray(t, float)
        a = self.scenario.approach
        nx, nz = self.noise["x"], self.noise["z"]
        y = self.y0 - self.speed * t
        h, dh, d2h = self._height(y - self.y_ref)
        # positions and their derivatives (z down: z = -(height))
        p = np.column_stack([a.lateral_offset_m + nx(t), y, -(h + a.vertical_offset_m + nz(t))])
        # ds/dt = -V
        v = np.column_stack([nx(t, 1), np.full_like(t, -self.speed), -(-dh * self.speed + nz(t, 1))])
        acc = np.column_stack([nx(t, 2), np.zeros_like(t), -(d2h * self.speed**2 + nz(t, 2))])
        # course and flight-path angles and their rates from the velocity
        vh2 = v[:, 0] ** 2 + v[:, 1] ** 2
        vh = np.sqrt(vh2)
        course = np.arctan2(v[:, 0], -v[:, 1])
        course_rate = (acc[:, 0] * -v[:, 1] - v[:, 0] * -acc[:, 1]) / vh2
        gamma = np.arctan2(-v[:, 2], vh)
        vh_rate = (v[:, 0] * acc[:, 0] + v[:, 1] * acc[:, 1]) / vh
        gamma_rate = (-acc[:, 2] * vh + v[:, 2] * vh_rate) / (v[:, 2] ** 2 + vh2)
        n = self.noise
        yaw = course + self.crab + n["yaw"](t)
        pitch = gamma + self.aoa + n["pitch"](t)
        roll = n["roll"](t)
        yaw_d = course_rate + n["yaw"](t, 1)
        pitch_d = gamma_rate + n["pitch"](t, 1)
        roll_d = n["roll"](t, 1)
        rot = Rotation.from_matrix(self.R_wr) * Rotation.from_euler(
            "ZYX", np.column_stack([yaw - np.pi / 2, pitch, roll]))
        p, v, acc = p @ self.R_wr.T + self.origin_w, v @ self.R_wr.T, acc @ self.R_wr.T
        # ZYX Euler rates to body rates
        sp, cp = np.sin(pitch), np.cos(pitch)
        sr, cr = np.sin(roll), np.cos(roll)
        omega = np.column_stack([roll_d - yaw_d * sp,
                                 pitch_d * cr + yaw_d * sr * cp,
                                 -pitch_d * sr + yaw_d * cr * cp])
        return TruthSample(t, p, v, acc, rot, omega)
