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

from fusion.line_bias import N_LINE_BIAS, moved_lines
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
    """One frame of noisy image data of the runway.

    ``corners_px`` are in the raw (distorted) image, ``corners_ideal_px`` undistorted; both (4, 2)
    in the order of :data:`vision.runway.CORNER_NAMES`, NaN where a corner is not seen.
    ``edge_points`` are the raw points per line name; ``lines`` were fitted to the undistorted
    points, with covariance. ``lines`` is None when an edge has too few points in view; its
    ``threshold`` is None when only the threshold has (it has left the bottom of the image).
    """

    corners_px: NDArray[np.float64]
    corners_ideal_px: NDArray[np.float64]
    edge_points: dict[str, NDArray[np.float64]]
    lines: RunwayLines | None


def _inside(camera: Camera, px: NDArray) -> NDArray[np.bool_]:
    return ((px[:, 0] >= 0) & (px[:, 0] <= camera.width - 1) & (px[:, 1] >= 0)
            & (px[:, 1] <= camera.height - 1))


def observe(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray, sigma_px: float,
            rng: np.random.Generator, spacing_px: float = 1.0, max_points: int = 400,
            clip_to_image: bool = False, min_points: int = 3) -> NoisyObservation:
    """Project the surveyed runway, add isotropic pixel noise ``sigma_px`` in the raw image to the
    corners and to edge points spaced about ``spacing_px`` along each side, undistort, fit lines.

    ``R_cw = C_w^c``, ``position_w`` the camera centre in ``w``. With ``clip_to_image`` only what
    falls inside the image is kept (as a detector would see it); otherwise image bounds are
    ignored, which is what an accuracy benchmark of the solver wants. The noise is isotropic in
    the raw image; the fitted covariance takes it as isotropic in the undistorted image too,
    which holds to the first order of the distortion's local scale.
    """
    ideal = camera.project(runway.corners_w, R_cw, position_w, distort=False)
    if not np.all(np.isfinite(ideal[:2])):
        raise ValueError("a threshold corner is behind the camera")
    raw_corners = camera.project(runway.corners_w, R_cw, position_w, distort=True)
    noisy_corners = raw_corners + rng.normal(0.0, sigma_px, raw_corners.shape)
    if clip_to_image:
        noisy_corners[~_inside(camera, noisy_corners)] = np.nan
    points: dict[str, NDArray] = {}
    fitted = {}
    for name, (i, j) in LINE_CORNERS.items():
        Xi, Xj = runway.corners_w[i], runway.corners_w[j]
        if not (np.all(np.isfinite(ideal[i])) and np.all(np.isfinite(ideal[j]))):
            continue  # a far corner behind the camera: no far end, edges end at the image border
        # spacing from the ideal segment's length, sampled uniformly along the world segment so
        # that perspective spacing is realistic
        length = float(np.linalg.norm(ideal[j] - ideal[i]))
        n = int(min(max_points, max(min_points, math.ceil(length / spacing_px) + 1)))
        s = np.linspace(0.0, 1.0, n)
        px = camera.project(Xi + s[:, None] * (Xj - Xi), R_cw, position_w, distort=True)
        px = px + rng.normal(0.0, sigma_px, px.shape)
        if clip_to_image:
            px = px[_inside(camera, px)]
        points[name] = px
        if len(px) >= min_points:
            fitted[name] = fit_line(camera.undistort(px), sigma_px)
    corners_ideal = camera.undistort(np.nan_to_num(noisy_corners))
    corners_ideal[~np.isfinite(noisy_corners).all(axis=1)] = np.nan
    # the edges alone once the threshold has left the image (the last metres, over the runway)
    lines = (RunwayLines(fitted["left"], fitted["right"], fitted.get("threshold"),
                         fitted.get("far_end")) if "left" in fitted and "right" in fitted
             else None)
    return NoisyObservation(noisy_corners, corners_ideal, points, lines)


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
    # a frame's threshold may be out of view (None: not among the items)
    return RunwayLines(out["left"], out["right"], out.get("threshold"), out.get("far_end"))


def with_correlated_errors(lines: list[RunwayLines | None], times: NDArray, sigma: float,
                           time_s: float, rng: np.random.Generator) -> list[RunwayLines | None]:
    """The frames' lines with errors correlated from frame to frame added: the model of
    :mod:`fusion.line_bias` (a first-order Gauss-Markov process per angle and offset of the left
    edge, the right edge and the threshold, stationary σ ``sigma`` in units of each line's own σ,
    correlation time ``time_s``), drawn exactly at the frames' ``times`` and applied as
    :func:`fusion.line_bias.moved_lines` defines them (each line turned about its reference point
    and shifted along its normal there); the covariances are left as they were (the white
    part's)."""
    b = rng.normal(0.0, sigma, N_LINE_BIAS)
    out: list[RunwayLines | None] = []
    previous = None
    for t, frame in zip(np.asarray(times, float), lines, strict=True):
        if previous is not None:
            phi = math.exp(-(t - previous) / time_s)
            b = phi * b + rng.normal(0.0, sigma * math.sqrt(1.0 - phi * phi), N_LINE_BIAS)
        previous = t
        out.append(None if frame is None else moved_lines(frame, b))
    return out
