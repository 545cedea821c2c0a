"""The detector's frame-error model fitted to lines whose errors follow a known model."""

import dataclasses

import numpy as np

from tools.line_calibration import TrackedLines, fit, normalized_errors
from vision.detect import DetectorConfig, frame_error_variances

TRUE = DetectorConfig(frame_scatter_scale=(0.5, 0.8, 1.5, 0.6), frame_offset_px=(0.05, 0.2),
                      frame_end_px=(0.03, 0.06), frame_angle_rad=(0.0005, 0.002),
                      frame_unresolved_px=(0.3, 1.0), frame_contrast_offset_px=(0.1, 0.8, 0.2),
                      frame_contrast_end_px=(0.2, 0.5, 0.1), frame_thin_px=(0.9, 0.8),
                      frame_inner_px=(0.6, 0.5))


def _lines(rng: np.random.Generator, n: int = 12000) -> TrackedLines:
    """Lines of cells as the accuracy command's (two widths, two conditions, three bands), their
    errors drawn from ``TRUE``'s variances; farther bands fainter, smaller and less resolved."""
    band = rng.integers(0, 3, n)
    width = rng.choice([1280, 640], n)
    cells = [(int(w), c, int(1000 * b)) for w, c, b in
             zip(width, rng.choice(["clear", "haze"], n), band, strict=True)]
    haze = np.array([c[1] == "haze" for c in cells])
    scale = (1.0 + band) * (1280 / width)
    thin = rng.random(n) < np.where((width == 640) & (band > 0), 0.8, 0.1)
    outer = rng.random(n) < 0.7
    inner = ~outer * 0.5 / scale  # an inner flank's inward drift: the stripe's width
    lines = TrackedLines(
        cells, rng.random(n) < 0.3, outer, np.zeros(n), np.zeros(n),
        0.03 * scale * rng.lognormal(0, 0.4, n), 2e-4 * scale * rng.lognormal(0, 0.4, n),
        300.0 / scale * rng.lognormal(0, 0.2, n),
        (0.1 + 0.4 * haze * band) * rng.lognormal(0, 0.3, n), 15.0 / scale * rng.lognormal(0, 0.1, n),
        # far lines at the lower resolution over stripes thinner than the noise resolves
        np.stack([thin * 0.05 * rng.lognormal(0, 0.5, n), thin * 5e-4 * rng.lognormal(0, 0.5, n),
                  inner * rng.lognormal(0, 0.2, n), np.zeros(n)],
                 axis=1))
    var_offset, var_angle = frame_error_variances(TRUE, lines.threshold, lines.outer,
                                                  lines.scatter_offset, lines.scatter_angle,
                                                  lines.half_length, lines.faded, lines.along_px,
                                                  lines.drifts)
    return dataclasses.replace(lines, offset_error=rng.normal(0, np.sqrt(var_offset)),
                               angle_error=rng.normal(0, np.sqrt(var_angle)))


def _cell_variances(lines: TrackedLines, config: DetectorConfig) -> np.ndarray:
    z_offset, z_angle = normalized_errors(lines, config)
    out = []
    for cell in set(lines.cells):
        for threshold in (False, True):
            mask = np.array([c == cell for c in lines.cells]) & (lines.threshold == threshold)
            out += [np.var(z_offset[mask]), np.var(z_angle[mask])]
    return np.array(out)


def test_the_fit_makes_every_cells_normalized_errors_honest():
    """Started from the true model's terms all a third of theirs, under which every cell's
    normalized errors have a variance near 9, the fitted model brings every cell (edges and
    threshold apart) within 0.77-1.32 of 1 on lines drawn afresh from the same model
    (measured; 300-700 lines a cell), and finds the constant offsets and tilts and the
    unresolved markings' terms within 6 % (the scatter's scales and the ends' terms trade off
    against the others)."""
    rng = np.random.default_rng(3)
    keys = ("frame_scatter_scale", "frame_offset_px", "frame_end_px", "frame_angle_rad",
            "frame_unresolved_px", "frame_contrast_offset_px", "frame_contrast_end_px",
            "frame_thin_px", "frame_inner_px")
    third = dataclasses.replace(TRUE, **{k: tuple(v / 3 for v in getattr(TRUE, k)) for k in keys})
    start = _cell_variances(_lines(rng), third)
    assert start.min() > 4.0, start
    fitted = fit(_lines(rng), third)
    checked = _cell_variances(_lines(rng), fitted)
    assert np.all((checked > 0.65) & (checked < 1.45)), checked
    for key in ("frame_offset_px", "frame_angle_rad", "frame_unresolved_px"):
        np.testing.assert_allclose(getattr(fitted, key), getattr(TRUE, key), rtol=0.15, err_msg=key)
    # the drifts' offsets trade off against each other (thin -37 %, inner -6 %; measured), the
    # thin stripe's tilt within 5 %; the inner flank's tilt, which no line has, is left alone
    np.testing.assert_allclose(fitted.frame_inner_px[0], TRUE.frame_inner_px[0], rtol=0.15)
    thin = np.array(fitted.frame_thin_px) / TRUE.frame_thin_px - 1
    assert abs(thin[0]) < 0.45 and abs(thin[1]) < 0.15, thin
    assert fitted.frame_inner_px[1] == third.frame_inner_px[1]
