"""Synthetic runway observations: poses in the approach envelope, noisy corners and edge lines.

Shared by the tests, the benchmarks and the approach simulator, so that all of them measure the
same thing (the habit of smsfusion's ``benchmark`` package). Everything is deterministic given a
``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vision.camera import Camera
from vision.frames import world_to_camera_matrix
from vision.lines import ImageLine, RunwayLines, fit_line
from vision.runway import LINE_CORNERS, Runway


@dataclass(frozen=True)
class ApproachEnvelope:
    """Ranges of camera poses on approach. Angles in degrees (edge units), distances in metres.

    ``range_m`` is the distance before the threshold along the centreline; the height follows a
    glide path of ``glide_deg`` (uniform in the range) through the threshold.
    """

    roll_deg: tuple[float, float] = (-10.0, 10.0)
    heading_deg: tuple[float, float] = (-10.0, 10.0)
    pitch_deg: tuple[float, float] = (-10.0, 0.0)
    range_m: tuple[float, float] = (300.0, 5000.0)
    lateral_m: tuple[float, float] = (-100.0, 100.0)
    glide_deg: tuple[float, float] = (2.0, 4.0)

    def sample(self, rng: np.random.Generator, n: int, runway: Runway
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``n`` poses: ``R_cw`` (n, 3, 3) = C_w^c and camera centres (n, 3) in ``w``."""
        u = lambda bounds: rng.uniform(bounds[0], bounds[1], n)  # noqa: E731
        roll, heading, pitch = (np.radians(u(b)) for b in
                                (self.roll_deg, self.heading_deg, self.pitch_deg))
        rng_m = u(self.range_m)
        height = rng_m * np.tan(np.radians(u(self.glide_deg)))
        p = np.column_stack([u(self.lateral_m), runway.half_length + rng_m, -height])
        return world_to_camera_matrix(roll, heading, pitch), p


@dataclass(frozen=True)
class NoisyObservation:
    """One frame of noisy image data of the runway (undistorted pixels)."""

    corners_px: NDArray[np.float64]  # (4, 2) noisy corners, order of vision.runway.CORNER_NAMES
    edge_points: dict[str, NDArray[np.float64]]  # per line name, (n, 2) noisy points
    lines: RunwayLines  # lines fitted through the edge points, with covariance


def observe(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray, sigma_px: float,
            rng: np.random.Generator, spacing_px: float = 1.0, max_points: int = 400
            ) -> NoisyObservation:
    """Project the surveyed runway, add isotropic pixel noise ``sigma_px`` to the corners and to
    edge points spaced ``spacing_px`` along each side, fit the four lines.

    Image bounds are not applied: the solver's accuracy, not the field of view, is under test.
    """
    corners = camera.project(runway.corners_w, R_cw, position_w, distort=False)
    if not np.all(np.isfinite(corners)):
        raise ValueError("a runway corner is behind the camera")
    noisy_corners = corners + rng.normal(0.0, sigma_px, corners.shape)
    points: dict[str, NDArray] = {}
    fitted = {}
    for name, (i, j) in LINE_CORNERS.items():
        # sample uniformly along the world segment so that perspective spacing is realistic
        length = float(np.linalg.norm(corners[j] - corners[i]))
        n = int(min(max_points, max(3, math.ceil(length / spacing_px) + 1)))
        s = np.linspace(0.0, 1.0, n)
        Xw = runway.corners_w[i] + s[:, None] * (runway.corners_w[j] - runway.corners_w[i])
        px = camera.project(Xw, R_cw, position_w, distort=False)
        px = px + rng.normal(0.0, sigma_px, px.shape)
        points[name] = px
        fitted[name] = fit_line(px, sigma_px)
    return NoisyObservation(noisy_corners, points, RunwayLines(**fitted))


def perturb_lines(lines: RunwayLines, rng: np.random.Generator) -> RunwayLines:
    """Draw lines from their own covariances (for Monte Carlo checks).

    Each line is turned about its reference point and shifted along its normal there
    (:meth:`ImageLine.local_uncertainty`), the error model of a fitted segment; drawing ``(θ, ρ)``
    directly would add a second-order offset ``ρ δθ²/2`` to short lines far from the origin.
    """
    out = {}
    for name, line in lines.items():
        if line.cov is None:
            out[name] = line
            continue
        point, s_angle, s_offset = line.local_uncertainty()
        theta = line.theta + rng.normal(0.0, s_angle)
        normal = np.array([math.cos(theta), math.sin(theta)])
        rho = float(normal @ point) + rng.normal(0.0, s_offset)
        out[name] = ImageLine.from_polar(theta, rho, line.cov)
    return RunwayLines(**out)
