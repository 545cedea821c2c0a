"""Ideal grey-level profiles across a threshold bar: a known boundary to measure the
detector's stripe model against, free of the renderer's own approximations."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

from vision.detect import DetectorConfig
from vision.detect.profiles import Profiles


def bar_boundary_errors(config: DetectorConfig, length_px: float, blur_px: float,
                        noise_dn: float = 1.0, profiles: int = 300) -> NDArray[np.float64]:
    """The boundary's error (px, + outward) that the threshold's stripe model (the bars'
    length searched, as :class:`vision.detect.LineTracker` runs it) makes on ``profiles``
    ideal profiles across a bar ``length_px`` long: bright paint (160 DN) over pavement (100)
    inside, a stopway (110) outside, Gaussian-blurred by ``blur_px``, ``noise_dn`` of white
    noise, the boundary uniform within ±½ px of the profile's centre. Seeded by the arguments."""
    rng = np.random.default_rng([7, int(100 * length_px), int(100 * blur_px), int(10 * noise_dn)])
    steps = np.arange(-16.0, 16.01, config.step_px)
    t0 = rng.uniform(-0.5, 0.5, profiles)
    t = steps[None, :] - t0[:, None]
    pavement, bar, stopway = 100.0, 160.0, 110.0
    profile = (pavement + (bar - pavement) * (ndtr((t + length_px) / blur_px) - ndtr(t / blur_px))
               + (stopway - pavement) * ndtr(t / blur_px) + rng.normal(0.0, noise_dn, t.shape))
    window = np.broadcast_to(np.abs(steps) <= 6.0, profile.shape)
    prof = Profiles.across(profile, window, steps, config)
    rows, ks = prof.peaks(-1)
    offsets, _ = prof.boundary(rows, ks, -1, np.full(len(rows), length_px), width_free=True)
    return offsets - t0[rows]
