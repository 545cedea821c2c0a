"""The detector's model of a line's error in one frame, fitted to rendered truth and checked.

    python -m tools.line_calibration [--fit-seeds 2] [--check-seeds 2] [--every 8]
                                     [--cameras 1280x720 640x360] [--config TOML] [--no-fit]

A line's stated covariance (``vision.lines.ImageLine.cov``) is meant to be its error in the frame
it was fitted in: normalized by it, the errors of many lines should have a variance of 1. The
model (:func:`vision.detect.frame_error_variances`, :class:`vision.detect.DetectorConfig`'s
``frame_*`` keys) scales the inlier points' scatter and adds what the points share: a constant
offset and tilt, one that grows as the markings shrink toward the pixel, and one that grows as
a line fades toward the gradient floor (haze, range): one for an edge's stripe's outer flank,
one for an edge fitted from an inner flank or either polarity, one for the threshold.

Every condition of ``tools.bench_detect accuracy`` (clear, haze, low sun, crosswind; taxiway and
road distractors) is tracked from a filter-like prior on every ``--every``-th frame of the
fitting seeds (``0 .. fit-seeds - 1``) and of the checking seeds after them, at each of the
``--cameras`` resolutions (the model holds across them or not at all: real imagery comes at any
resolution). The parameters of
the edges and of the threshold are fitted, each by least squares on the log of the normalized
errors' robust variance (the MAD's, squared) per condition and range band, weighted by the
square root of the band's count: the robust variance, because a line fitted to the wrong feature
(a gross error: a filter's gate is what catches it) would otherwise set the σ of every other
line. The table gives, for each band of the fitting and the checking frames, the robust variance,
the plain variance and the share of normalized errors beyond 5 (the gross errors) of the offsets
and angles; then the fitted keys, as a ``[detector]`` table ``runway-nav process --config``
accepts.

For imagery with a surveyed truth (a flight with a reference trajectory), :func:`fit` takes any
:class:`TrackedLines`: :func:`line_terms` reads what the model needs off each detection.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from tools.bench_detect import (
    BANDS,
    CONDITIONS,
    detector_config,
    found_detections,
    image_size,
    robust_variance,
)
from vision.detect import (
    Detection,
    DetectorConfig,
    LineTracker,
    frame_error_variances,
    stripe_drifts,
)
from vision.lines import fit_line

#: The fitted keys of each kind of line: (key, index into its tuple) per parameter.
EDGE_PARAMETERS = (("frame_scatter_scale", 0), ("frame_scatter_scale", 1), ("frame_offset_px", 0),
                   ("frame_end_px", 0), ("frame_angle_rad", 0), ("frame_unresolved_px", 0),
                   ("frame_contrast_offset_px", 0),
                   ("frame_contrast_offset_px", 1), ("frame_contrast_end_px", 0),
                   ("frame_contrast_end_px", 1), ("frame_thin_px", 0), ("frame_thin_px", 1),
                   ("frame_inner_px", 0), ("frame_inner_px", 1))
THRESHOLD_PARAMETERS = (("frame_scatter_scale", 2), ("frame_scatter_scale", 3),
                        ("frame_offset_px", 1), ("frame_end_px", 1), ("frame_angle_rad", 1),
                        ("frame_unresolved_px", 1), ("frame_contrast_offset_px", 2),
                        ("frame_contrast_end_px", 2))
GROSS_Z = 5.0


@dataclasses.dataclass(frozen=True)
class TrackedLines:
    """Tracked lines against the truth, one element per line: the cell (image width, condition,
    band's lower bound), whether it is the threshold, whether an edge came from its stripe's
    outer flank, its offset (px) and angle (rad) errors where they decouple, its scatter's σ of
    both, its inlier points' half-length (px) about that point, ``(min_gradient / contrast)²``,
    the predicted pixels per 100 m along the runway at the threshold and an edge's
    :func:`vision.detect.stripe_drifts` (n, 4)."""

    cells: list[tuple[int, str, int]]
    threshold: NDArray[np.bool_]
    outer: NDArray[np.bool_]
    offset_error: NDArray[np.float64]
    angle_error: NDArray[np.float64]
    scatter_offset: NDArray[np.float64]
    scatter_angle: NDArray[np.float64]
    half_length: NDArray[np.float64]
    faded: NDArray[np.float64]
    along_px: NDArray[np.float64]
    drifts: NDArray[np.float64]

    def subset(self, mask: NDArray[np.bool_]) -> TrackedLines:
        return TrackedLines([c for c, m in zip(self.cells, mask, strict=True) if m],
                            *(getattr(self, f.name)[mask] for f in dataclasses.fields(self)[1:]))


def line_terms(tracker: LineTracker, det: Detection, name: str) -> tuple:
    """What :func:`vision.detect.frame_error_variances` takes for line ``name`` of the
    detection ``det`` by ``tracker``: whether it is the threshold, whether it came from its
    stripe's outer flank, its scatter's σ of offset and angle, its inlier points' half-length
    about the point where they decouple, ``(min_gradient / contrast)²`` and the pixels per
    100 m along the runway at the threshold from the pose the search started from, and its
    :func:`vision.detect.stripe_drifts` (zeros for the threshold)."""
    fit = det.fits[name]
    _, s_angle, s_offset = tracker.scatter_line(fit).local_uncertainty()
    inliers = fit.points[fit.inliers]
    unit = fit_line(inliers, 1.0)
    point, _, _ = unit.local_uncertainty()
    tangent = np.array([-unit.coeffs[1], unit.coeffs[0]])
    half = max(float(np.max(np.abs((inliers - point) @ tangent))), 1.0)
    faded = (tracker.config.min_gradient / max(fit.contrast, 1e-3)) ** 2
    drifts = (np.zeros(4) if name == "threshold" or fit.stripe_px is None else
              stripe_drifts(tracker.config, fit.stripe_px[fit.inliers],
                            fit.inward_px[fit.inliers], (inliers - point) @ tangent))
    return (name == "threshold", fit.flank == "outer", s_offset, s_angle, half, faded,
            tracker.along_px(*det.pose), drifts)


def _line_records(seeds: range, every: int, config: DetectorConfig, camera: tuple[int, int]
                  ) -> Iterator[tuple]:
    for condition, band, tracker, truth, det in found_detections(seeds, every, config, camera):
        for name, line in det.lines.items():
            true = getattr(truth.lines, name)
            point, _, _ = line.local_uncertainty()
            angle = (line.theta - true.theta + math.pi / 2) % math.pi - math.pi / 2
            threshold, outer, *terms = line_terms(tracker, det, name)
            yield ((camera[0], condition, band[0]), threshold, outer,
                   float(true.distance(point[None])[0]), angle, *terms)


def tracked_lines(seeds: range, every: int, config: DetectorConfig,
                  cameras: tuple[tuple[int, int], ...]) -> TrackedLines:
    """The lines tracked on the accuracy command's conditions, seeds ``seeds``, at each of the
    ``cameras``' resolutions."""
    records = [r for camera in cameras for r in _line_records(seeds, every, config, camera)]
    columns = list(zip(*records, strict=True))
    return TrackedLines(list(columns[0]), *(np.array(c) for c in columns[1:]))


def normalized_errors(lines: TrackedLines, config: DetectorConfig
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    var_offset, var_angle = frame_error_variances(config, lines.threshold, lines.outer,
                                                  lines.scatter_offset, lines.scatter_angle,
                                                  lines.half_length, lines.faded,
                                                  lines.along_px, lines.drifts)
    return lines.offset_error / np.sqrt(var_offset), lines.angle_error / np.sqrt(var_angle)


def with_parameters(config: DetectorConfig, parameters: tuple, values: NDArray) -> DetectorConfig:
    """``config`` with ``parameters`` (key, index) set to ``values``."""
    keys: dict[str, list[float]] = {}
    for (key, index), value in zip(parameters, values, strict=True):
        keys.setdefault(key, list(keys.get(key, getattr(config, key))))[index] = float(value)
    return dataclasses.replace(config, **{k: tuple(v) for k, v in keys.items()})


def _cell_masks(lines: TrackedLines, min_lines: int) -> list[NDArray[np.bool_]]:
    index: dict[tuple, int] = {}
    cells = np.array([index.setdefault(c, len(index)) for c in lines.cells])
    masks = [cells == k for k in range(len(index))]
    return [m for m in masks if m.sum() >= min_lines]


def _residuals(log_values: NDArray, lines: TrackedLines, config: DetectorConfig,
               parameters: tuple, masks: list[NDArray[np.bool_]]) -> NDArray[np.float64]:
    z_offset, z_angle = normalized_errors(
        lines, with_parameters(config, parameters, np.exp(log_values)))
    out = []
    for mask in masks:
        weight = math.sqrt(mask.sum())
        out += [weight * math.log(robust_variance(z_offset[mask])),
                weight * math.log(robust_variance(z_angle[mask]))]
    return np.array(out)


def fit(lines: TrackedLines, config: DetectorConfig, min_lines: int = 10) -> DetectorConfig:
    """``config`` with the edges' and the threshold's ``frame_*`` parameters fitted to ``lines``
    (module docstring): cells of fewer than ``min_lines`` lines are left out, and so is a
    parameter whose term none of the lines has (an inner flank's drift where every edge came
    from its outer flank): it would only slow the fit and leave it short of the optimum."""
    for threshold, parameters in ((False, EDGE_PARAMETERS), (True, THRESHOLD_PARAMETERS)):
        subset = lines.subset(lines.threshold == threshold)
        masks = _cell_masks(subset, min_lines)
        start = np.log([max(getattr(config, k)[i], 1e-4) for k, i in parameters])
        at_start = _residuals(start, subset, config, parameters, masks)
        used = [p for j, p in enumerate(parameters)
                if not np.allclose(_residuals(start + np.eye(len(start))[j], subset, config,
                                              parameters, masks), at_start, rtol=0, atol=1e-12)]
        start = np.log([max(getattr(config, k)[i], 1e-4) for k, i in used])
        result = least_squares(_residuals, start, args=(subset, config, used, masks),
                               bounds=(np.log(1e-6), np.log(10.0)))
        config = with_parameters(config, used, np.exp(result.x))
    return config


def table(lines: TrackedLines, config: DetectorConfig, label: str) -> list[str]:
    z_offset, z_angle = normalized_errors(lines, config)
    rows = []
    for kind, is_threshold in (("edges", False), ("threshold", True)):
        for cell in sorted(set(lines.cells),
                           key=lambda c: (-c[0], list(CONDITIONS).index(c[1]), c[2])):
            mask = np.array([c == cell for c in lines.cells]) & (lines.threshold == is_threshold)
            if not mask.any():
                continue
            band = next(b for b in BANDS if b[0] == cell[2])
            zo, za = z_offset[mask], z_angle[mask]
            rows.append(
                f"| {label} | {cell[0]} | {cell[1]} | {band[0]}–{band[1]} | {kind} | {mask.sum()} | "
                f"{robust_variance(zo):.2f} / {robust_variance(za):.2f} | "
                f"{np.var(zo):.2f} / {np.var(za):.2f} | "
                f"{100 * np.mean(np.abs(zo) > GROSS_Z):.1f} / {100 * np.mean(np.abs(za) > GROSS_Z):.1f} |")
    return rows


def _toml(config: DetectorConfig) -> str:
    keys = sorted({k for k, _ in EDGE_PARAMETERS + THRESHOLD_PARAMETERS})
    body = [f"{k} = [{', '.join(f'{v:.3g}' for v in getattr(config, k))}]" for k in keys]
    return "\n".join(["[detector]", *body])


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.line_calibration", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fit-seeds", type=int, default=2, help="seeds 0 .. N-1 to fit on")
    parser.add_argument("--check-seeds", type=int, default=2, help="the N seeds after them")
    parser.add_argument("--cameras", type=image_size, nargs="+",
                        default=[(1280, 720), (640, 360)], metavar="WxH",
                        help="render at these resolutions (default: 1280x720 640x360)")
    parser.add_argument("--every", type=int, default=8, help="every N-th frame")
    parser.add_argument("--config", default=None, metavar="TOML",
                        help="track with the [detector] keys of this `runway-nav process` "
                             "config file, and start the fit from its frame_* keys")
    parser.add_argument("--no-fit", action="store_true",
                        help="check the configuration's frame_* keys as they are")
    args = parser.parse_args()
    config = detector_config(args.config) or DetectorConfig()
    cameras = tuple(args.cameras)
    fitted_on = tracked_lines(range(args.fit_seeds), args.every, config, cameras)
    checked_on = tracked_lines(range(args.fit_seeds, args.fit_seeds + args.check_seeds),
                               args.every, config, cameras)
    model = config if args.no_fit else fit(fitted_on, config)
    header = ["| frames | width px | condition | range m | lines | n | robust variance offset / "
              "angle | variance offset / angle | % beyond 5 σ offset / angle |",
              "|---|---|---|---|---|---|---|---|---|"]
    print("\n".join([*header, *table(fitted_on, model, "fitted on"),
                     *table(checked_on, model, "checked on"), "", _toml(model)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
