"""What detection returns: the lines of a frame with their evidence, or why there are none;
and the detector's configuration."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from vision.errors import InvalidInputError
from vision.lines import ImageLine, RunwayLines

OUT_OF_VIEW, TOO_SMALL, LOW_CONTRAST, INCONSISTENT = (
    "runway out of view", "runway too small", "low contrast", "inconsistent geometry")
#: acquisition found runways whose threshold stripes all refute them (ApproachPrior.min_match)
UNLIKE_ANNEX_14 = ("threshold stripes unlike the Annex 14 pattern (a runway with other "
                   "threshold markings needs acquisition_min_match = 0)")
LINE_NAMES = ("left", "right", "threshold")

#: The detector's errors correlated from frame to frame, as a first-order Gauss-Markov process per
#: angle and offset of each line: (stationary σ in units of the line's σ for a filter, its
#: ``filter_cov``, for the left angle, left offset, right angle, right offset, threshold angle,
#: threshold offset; correlation time s). A line's stated covariance describes one frame;
#: consecutive frames fit the same paint, texture and blur. Measured on the default approach
#: (``python -m tools.bench_detect correlation``,
#: seeds 0 and 1): the edges' offsets keep a correlation of ~0.9 over 1 s and ~0.5 over 4 s
#: inside 1 km (mean square 0.25 of their σ²: σ 0.5), the edges' angles ~0.5 over 1 s inside 1 km
#: and ~0.7 over 8 s beyond 2 km (mean square ~1: σ 0.75); the threshold's angle is nearly white
#: and its offset white inside 1 km, ~0.45 correlated beyond 2 km (σ 0.4 and 0.3). The filter
#: estimates them as states (``fusion.line_bias``; docs/BENCHMARKS.md for what it does to NEES
#: and RMSE on detected lines). Those correlations were mostly the renderer's: its edge stripes
#: were drawn inside out beyond ~3 km from the camera. On converged frames (third session of
#: 2026-12-15, same command, seed 0) the errors are nearly white (ρ over 1 s 0.0-0.4) and the
#: model is cautious; it stays until it is measured on real imagery.
CORRELATED_ERRORS = ((0.75, 0.5, 0.75, 0.5, 0.4, 0.3), 5.0)


@dataclass(frozen=True)
class DetectorConfig:
    """Tuning of the line measurement. Pixels are undistorted pixels."""

    search_sigmas: float = 4.0  # half-width of the search window in predicted σ
    min_search_px: float = 4.0
    max_search_px: float = 40.0
    sample_spacing_px: float = 2.0  # between profiles along a line
    #: between the threshold's profiles: its bars and their gaps alternate every 1.8 m, and
    #: profiles as far apart as a bar is wide beat against them (a profile on a gap sees the
    #: bars' blurred ends 0.3-0.7 px from where one on a bar does), tilting the line by 3-7
    #: mrad 0.5-1.5 km out at 1280x720; a profile every half pixel averages the beat out
    #: (docs/BENCHMARKS.md, seventeenth session)
    threshold_spacing_px: float = 0.5
    max_profiles: int = 160  # per line
    step_px: float = 0.5  # along a profile
    derivative_sigma_px: float = 1.0
    min_gradient: float = 2.0  # DN per pixel
    #: a profile's gradient floor is this times its own gradient noise, between half of
    #: min_gradient and min_gradient (Profiles._gradient_floor); 0: min_gradient everywhere
    floor_noise_factor: float = 0.5
    relative_peak: float = 0.5  # a peak counts if it reaches this share of the profile's largest
    corner_margin_px: float = 3.0  # profiles this close to a corner are not used
    ransac_threshold_px: float = 1.0
    ransac_iterations: int = 64
    min_inliers: int = 6
    min_inlier_fraction: float = 0.5
    min_threshold_width_px: float = 16.0  # narrower: bars and digits merge, "too small"
    correlation_px: float = 3.0  # along-line correlation length of the point errors
    #: A line's stated covariance (``ImageLine.cov``) is its error in this frame: its inlier
    #: points' scatter (the robust spread, inflated by ``correlation_px``) scaled by
    #: ``frame_scatter_scale`` (offset and angle of the edges, then of the threshold), plus
    #: ``frame_offset_px`` at the point where offset and angle decouple, ``frame_end_px`` at the
    #: segment's ends and ``frame_angle_rad`` to the angle, ``frame_unresolved_px / a²`` to the
    #: offset and at the ends, ``a`` the pixels per 100 m along the runway at the threshold
    #: (markings the blur does not resolve; edges, threshold), plus for a fading
    #: line ``frame_contrast_offset_px · (g / C)²`` and ``frame_contrast_end_px · (g / C)²`` at
    #: the ends (an edge fitted from its stripe's outer flank, from an inner flank or either
    #: polarity, the threshold; g the ``min_gradient``, C the inliers' median gradient). Fitted
    #: to the errors of lines tracked on rendered frames at 1280x720 and 640x360, with frames of
    #: other seeds to check it (``python -m tools.line_calibration``; docs/BENCHMARKS.md,
    #: fifteenth session). An edge's stripe moves its points (``vision.detect.stripe_drifts``):
    #: outward by ``max(0, thin_stripe_px - w)`` where it is thinner than the noise resolves,
    #: inward by up to ``w`` where a lone inner flank's peak stands for the boundary (``w`` the
    #: stripe's predicted width); carried through the line's fit, each drift's offset and tilt
    #: times ``frame_thin_px`` and ``frame_inner_px`` (offset, tilt) are added to the edge's
    #: (docs/BENCHMARKS.md, sixteenth and seventeenth sessions). The threshold's terms are as
    #: fitted before its profiles were sampled every half pixel: refitted, they held fewer of
    #: the checking frames' cells (seventeenth session)
    frame_scatter_scale: tuple[float, float, float, float] = (4.91e-06, 0.391, 1.04, 0.49)
    frame_offset_px: tuple[float, float] = (0.0271, 0.126)
    frame_end_px: tuple[float, float] = (0.000503, 0.0419)
    frame_angle_rad: tuple[float, float] = (0.000896, 0.00164)
    frame_unresolved_px: tuple[float, float] = (4.1e-06, 0.00683)
    frame_contrast_offset_px: tuple[float, float, float] = (0.132, 0.384, 0.0923)
    frame_contrast_end_px: tuple[float, float, float] = (0.237, 0.7, 0.073)
    frame_thin_px: tuple[float, float] = (1.04, 0.832)  # offset, tilt; per px of drift
    frame_inner_px: tuple[float, float] = (3.96, 3.86)
    thin_stripe_px: float = 0.35
    #: The covariance for a filter (``ImageLine.filter_cov``): "floors", as follows, or "frame":
    #: the frame's own times ``filter_frame_scale``². On 8 clear seeds the frame's own makes both
    #: filter modes overconfident (NEES 7-12), three times it honest but 0.1-0.2 m less accurate
    #: along the track than the floors (docs/BENCHMARKS.md, fifteenth session)
    filter_covariance: Literal["floors", "frame"] = "floors"
    filter_frame_scale: float = 1.0
    #: A filter taking frames as independent needs another covariance: the same paint, texture
    #: and blur are fitted frame after frame, and part of the error repeats. The line's
    #: ``ImageLine.filter_cov`` is the scatter as above, unscaled, plus the floors that follow,
    #: with which the filters and their model of the lines' correlated errors
    #: (:data:`CORRELATED_ERRORS`) were tuned (docs/BENCHMARKS.md: lower floors make both filter
    #: modes overconfident). σ of a line's offset bias (edge location) for the edges and for the
    #: threshold, whose boundary is broken by the bars' gaps (measured: tools/bench_detect bias)
    offset_floor_px: tuple[float, float] = (0.2, 0.4)
    end_floor_px: float = 0.1  # σ of the bias at a segment's ends (the angle's)
    #: offset bias of unresolved markings, px × (px per 100 m along the runway)²: edges, threshold
    unresolved_bias: tuple[float, float] = (0.6, 3.0)
    #: σ (px) of the bias of a fading line, added to the offset and at the segment's ends to the
    #: angle: ``contrast_offset_px · (g / C)²`` and ``contrast_end_px · (g / C)²``, g the
    #: ``min_gradient``, C the inliers' median gradient (edges, threshold). As a line fades
    #: toward the peak floor (haze, distance) neighbouring peaks pull it, and its points move
    #: together, which their scatter does not show. Off by default: the floors above are
    #: cautious in clear air, where far lines fade as much, and the term costs accuracy there.
    #: (0.4, 0) and (0.55, 0), fitted to the accuracy command's frames (JPEG) so that no cell
    #: is overconfident, take the edges' normalized offset / angle variance at 1.2-2.4 km in 6 km
    #: visibility from 1.9 / 5.0 to 1.2 / 2.4 (tests/test_detect.py::
    #: test_a_fading_edge_states_its_bias_in_haze) and a hazy log's attitude NEES from 8.8 to
    #: 4.0, but the default approach's smoothed height RMSE from 0.49 to 0.74 m
    #: (docs/BENCHMARKS.md). The threshold's would let the tilted-threshold check keep
    #: thresholds caught on a neighbouring feature (haze, 2-3 km: p95 2.5 px without, 3.6 px
    #: with 0.7 on its angle). With ``lone_inner_flank_model`` both terms make the tightly
    #: coupled filter honest in haze (docs/BENCHMARKS.md, thirteenth session)
    contrast_offset_px: tuple[float, float] = (0.0, 0.0)
    contrast_end_px: tuple[float, float] = (0.0, 0.0)
    #: the search window's cap: this share of the runway's width (edges) or of 50 m along it
    #: (threshold) in pixels
    feature_fraction: float = 0.15
    edge_stripe_m: float = 0.9  # runway side stripe width (Annex 14: 0.9 m, 0.45 m if narrow)
    #: where an edge's outer flank is too faint to count, fit the stripe from its inner flank
    #: (LineTracker._edge_points); acquisition, without a prior to hold such a fit to, does not
    inner_flank_stripes: bool = True
    #: an inner flank with no outer flank to partner it turned into the stripe's outer side by
    #: the stripe model (Profiles._lone_inner_flanks) instead of taken itself, 0.6-0.9 px
    #: inward in haze 1-3 km out. Off by default: it makes the tightly coupled filter in haze
    #: more accurate and honest, but the paper's design loses along-track and height there,
    #: because the hazy edges keep a common outward bias from the noise (0.1-0.2 px 1.5-2.5
    #: km out) that the inward flanks had offset, and which stripe_level_tolerance_dn halves
    #: (docs/BENCHMARKS.md, thirteenth session)
    lone_inner_flank_model: bool = False
    #: an edge's stripe model (Profiles._stripe_fit) drops a candidate whose stripe level is
    #: not above the pavement's, less this many DN of the samples' noise (times the level's σ
    #: per unit noise). 0: paint is brighter, no tolerance. The level of a stripe the blur does
    #: not resolve is poorly separated from the step beside it, and under noise the strict rule
    #: keeps the placements the noise lifted: 0.1-0.2 px outward in haze 1.5-2.5 km out. Twice
    #: the sensor's noise σ or so (6 for the simulated camera, ~3 DN) halves that
    #: (docs/BENCHMARKS.md, thirteenth session); where the texture is what varies (clear air),
    #: a tolerance that followed the profiles' gradient noise let far fits wander
    stripe_level_tolerance_dn: float = 0.0
    #: a threshold fitted at an angle this many σ (its own and the prediction's, combined) from
    #: the predicted one is dropped and the frame keeps its edges: a straight line through the
    #: threshold on one side and a neighbouring feature on the other (a chevron, the bars' far
    #: end) has no scatter to show it. 0 disables
    threshold_angle_sigmas: float = 5.0
    #: the threshold's stripe model (``Profiles._stripe_fit``) searches the bars' length from
    #: 0.5 to 2 times the nominal 30 m (they run into the designation where unresolved), and
    #: takes another than the nominal only where it leaves less than this share of the
    #: nominal's residual; 1: the least residual wins. For an unresolved bar only its centre
    #: and its length times its brightness are measured, so the least residual picked a length
    #: by the noise and moved the boundary with it: on ideal blurred bars 0.8-1.8 px long the
    #: boundary was -0.21 to +0.21 px off (0.5: within 0.05), and beyond 800 m the default
    #: approach's tracked thresholds swung from -0.16 to +0.20 px by range (0.5: -0.02 to
    #: +0.14, their scatter halved; ``python -m tools.bench_detect bars | range-bias``).
    #: Acquisition keeps 1 (:func:`hypothesis_tracker`)
    threshold_width_margin: float = 0.5

    def validate(self) -> None:
        for name in ("search_sigmas", "min_search_px", "max_search_px", "sample_spacing_px",
                     "threshold_spacing_px",
                     "step_px", "derivative_sigma_px", "ransac_threshold_px", "correlation_px"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"detector {name} must be positive")
        if self.max_search_px < self.min_search_px:
            raise InvalidInputError("detector max_search_px must be >= min_search_px")
        if not self.floor_noise_factor >= 0:
            raise InvalidInputError("detector floor_noise_factor must be >= 0")
        if not 0 <= self.stripe_level_tolerance_dn < math.inf:
            raise InvalidInputError("detector stripe_level_tolerance_dn must be a number >= 0")
        for name in ("offset_floor_px", "unresolved_bias", "contrast_offset_px", "contrast_end_px",
                     "frame_offset_px", "frame_end_px", "frame_angle_rad", "frame_unresolved_px"):
            if len(getattr(self, name)) != 2 or not all(v >= 0 for v in getattr(self, name)):
                raise InvalidInputError(f"detector {name} must be two numbers >= 0 "
                                        "(edges, threshold)")
        for name in ("frame_thin_px", "frame_inner_px"):
            if len(getattr(self, name)) != 2 or not all(v >= 0 for v in getattr(self, name)):
                raise InvalidInputError(f"detector {name} must be two numbers >= 0 "
                                        "(an edge's offset, its tilt)")
        if not 0 <= self.thin_stripe_px < math.inf:
            raise InvalidInputError("detector thin_stripe_px must be a number >= 0")
        flanks = "three numbers >= 0 (an edge's outer flank, its inner flank or either, the threshold)"
        for name, count, what in (
                ("frame_scatter_scale", 4,
                 "four numbers >= 0 (the edges' offset and angle, the threshold's)"),
                ("frame_contrast_offset_px", 3, flanks), ("frame_contrast_end_px", 3, flanks)):
            value = getattr(self, name)
            if len(value) != count or not all(v >= 0 for v in value):
                raise InvalidInputError(f"detector {name} must be {what}")
        if self.filter_covariance not in ("floors", "frame"):
            raise InvalidInputError(f"detector filter_covariance must be 'floors' or 'frame', "
                                    f"not {self.filter_covariance!r}")
        if not 0 < self.filter_frame_scale < math.inf:
            raise InvalidInputError("detector filter_frame_scale must be a positive number")
        if not 0 < self.threshold_width_margin <= 1:
            raise InvalidInputError("detector threshold_width_margin must be in (0, 1]")
        if not self.threshold_angle_sigmas >= 0:
            raise InvalidInputError("detector threshold_angle_sigmas must be >= 0")
        if not 0 < self.relative_peak <= 1 or not 0 < self.min_inlier_fraction <= 1:
            raise InvalidInputError("detector relative_peak and min_inlier_fraction are in (0, 1]")


@dataclass(frozen=True)
class LineFit:
    """One fitted line and its evidence: the undistorted edge points and which are inliers."""

    line: ImageLine
    points: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    profiles: int  # profiles searched
    contrast: float  # median |gradient| at the inliers, DN per pixel
    stripe_share: float = 0.0  # share of the inliers on a painted stripe's outer side
    #: the flank the points came from: "outer" (darkening outward: a stripe's outer side),
    #: "inner" (a stripe's inner flank, its outer one too faint, turned into the outer side by
    #: the stripe model) or "either" (the majority polarity: no markings)
    flank: str = "outer"
    #: per point, the markings' predicted width across the line (px): an edge's side stripe,
    #: the threshold's bars along the runway (None: not known)
    stripe_px: NDArray[np.float64] | None = None
    #: per point, how far inward of the boundary it may lie (px): the stripe's width where the
    #: point is a peak where the image brightens outward standing for the boundary itself (a
    #: lone inner flank, not modelled; the majority of either polarity), else 0
    inward_px: NDArray[np.float64] | None = None

    @property
    def support(self) -> float:
        """Share of the searched profiles that gave an inlier."""
        return float(self.inliers.sum()) / max(self.profiles, 1)


@dataclass(frozen=True)
class Detection:
    """The lines of one frame (undistorted, with covariance) or why there are none."""

    lines: RunwayLines | None
    quality: float  # in [0, 1]: the worst line's support
    reason: str | None = None
    fits: dict[str, LineFit] = field(default_factory=dict)
    pose: tuple[NDArray, NDArray] | None = None  # the (R_cw, position_w) the search started from

    @property
    def found(self) -> bool:
        return self.lines is not None


def not_found(reason: str, fits: dict | None = None, pose=None) -> Detection:
    return Detection(None, 0.0, reason, fits or {}, pose)
