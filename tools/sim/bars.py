"""Ideal grey-level profiles across a threshold bar and across a runway edge: a known boundary
to measure the detector's stripe models against, free of the renderer's own approximations."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

from vision.detect import DetectorConfig
from vision.detect.profiles import Profiles


def _ideal_profiles(config: DetectorConfig, seed: list[int], levels: tuple[float, float, float],
                    paint_px: float, blur_px: float, noise_dn: float, profiles: int
                    ) -> tuple[Profiles, NDArray[np.float64]]:
    """Profiles across a boundary uniform within ±½ px of their centre, and that boundary:
    ``levels`` (inside, paint, outside) DN, the paint ``paint_px`` wide ending at the boundary,
    Gaussian-blurred by ``blur_px``, ``noise_dn`` of white noise (seeded by ``seed``), searched
    within 6 px of the centre."""
    rng = np.random.default_rng(seed)
    steps = np.arange(-16.0, 16.01, config.step_px)
    t0 = rng.uniform(-0.5, 0.5, profiles)
    t = steps[None, :] - t0[:, None]
    inside, paint, outside = levels
    profile = (inside + (paint - inside) * (ndtr((t + paint_px) / blur_px) - ndtr(t / blur_px))
               + (outside - inside) * ndtr(t / blur_px) + rng.normal(0.0, noise_dn, t.shape))
    window = np.broadcast_to(np.abs(steps) <= 6.0, profile.shape)
    return Profiles.across(profile, window, steps, config), t0


def bar_boundary_errors(config: DetectorConfig, length_px: float, blur_px: float,
                        noise_dn: float = 1.0, profiles: int = 300) -> NDArray[np.float64]:
    """The boundary's error (px, + outward) that the threshold's stripe model (the bars'
    length searched, as :class:`vision.detect.LineTracker` runs it) makes on ``profiles``
    ideal profiles across a bar ``length_px`` long: bright paint (160 DN) over pavement (100)
    inside, a stopway (110) outside, Gaussian-blurred by ``blur_px``, ``noise_dn`` of white
    noise, the boundary uniform within ±½ px of the profile's centre. Seeded by the arguments."""
    seed = [7, int(100 * length_px), int(100 * blur_px), int(10 * noise_dn)]
    prof, t0 = _ideal_profiles(config, seed, (100.0, 160.0, 110.0), length_px, blur_px,
                               noise_dn, profiles)
    rows, ks = prof.peaks(-1)
    offsets, _, _ = prof.boundary(rows, ks, -1, np.full(len(rows), length_px), width_free=True)
    return offsets - t0[rows]


def edge_stripe_boundary_errors(config: DetectorConfig, width_px: float, blur_px: float,
                                noise_dn: float = 3.0, profiles: int = 600
                                ) -> NDArray[np.float64]:
    """The boundary's error (px, + outward) that an edge's stripe model (its outer flank, the
    stripe's nominal width known, as :class:`vision.detect.LineTracker` runs it) makes on
    ``profiles`` ideal profiles across a runway edge: asphalt inside (82 DN), a painted side
    stripe ``width_px`` wide (226) ending at the boundary, a paved shoulder outside (112: the
    renderer's levels), Gaussian-blurred by ``blur_px``, ``noise_dn`` of white noise, the
    boundary uniform within ±½ px of the profile's centre; one point per profile that has a
    peak, before any line fit (RANSAC's inliers are the caller's). Seeded by the arguments."""
    seed = [11, int(100 * width_px), int(100 * blur_px), int(10 * noise_dn)]
    prof, t0 = _ideal_profiles(config, seed, (82.0, 226.0, 112.0), width_px, blur_px, noise_dn,
                               profiles)
    rows, ks = prof.peaks(-1)
    offsets, _, _ = prof.boundary(rows, ks, -1, np.full(len(rows), width_px))
    return offsets - t0[rows]
