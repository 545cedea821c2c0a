"""Acquisition: the runway in a full frame with no predicted pose (see the package docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.camera import Camera
from vision.detect.detection import (
    INCONSISTENT,
    LOW_CONTRAST,
    UNLIKE_ANNEX_14,
    Detection,
    DetectorConfig,
    not_found,
)
from vision.detect.tracker import LineTracker, distort_ideal
from vision.errors import InvalidInputError, VisionError
from vision.lines import ImageLine, canonical_coefficients
from vision.pose import solve_pose, solve_pose_batch
from vision.runway import Runway, threshold_stripes


@dataclass(frozen=True)
class ApproachPrior:
    """What an approach looks like, for rejecting pose hypotheses (degrees, metres)."""

    max_roll_deg: float = 35.0
    max_heading_deg: float = 35.0  # from the runway direction, crab included
    glide_deg: tuple[float, float] = (0.3, 15.0)  # elevation of the camera seen from the threshold
    max_lateral_ratio: float = 0.35  # |lateral| / distance to the threshold
    range_m: tuple[float, float] = (30.0, 15000.0)
    #: a runway whose threshold spans more pixels than this shows its markings: threshold bars
    #: (a stripe share of at least ``min_bar_share`` across the threshold) or a centreline (at
    #: least ``min_centreline_dn`` above the pavement beside it). Field boundaries and roads
    #: converge like a runway's edges, but have neither (0 disables the check). On the rendered
    #: acquisition frames (tools/bench_detect accuracy, 2 seeds) the runway's own candidates
    #: this wide always had a centreline of 4 DN or more, but a bar share of 0.23 (median);
    #: a third of the false ones reached a share of 0.3 (a road taken for the right edge, the
    #: threshold extended along a dark line to it), hence 0.5
    markings_from_px: float = 40.0
    min_bar_share: float = 0.5
    min_centreline_dn: float = 3.0
    #: a tracked hypothesis this much like a runway ends the search (:func:`_conclusive`; 0
    #: disables the test, and with both 0 every ranked hypothesis is tracked). Chosen between
    #: the right and the wrong hypotheses' values on the accuracy command's frames; with them
    #: as many frames are right and wrong as without, in 28 ms a frame instead of 49 (``python
    #: -m tools.bench_detect acquisition [--no-early-stop]``)
    conclusive_match: float = 0.85
    conclusive_alike: float = 0.9
    #: where its threshold stripes are too narrow to match, a conclusive runway's centreline
    #: stands at least this many pixels times its edges' median gradient (DN per px) above the
    #: pavement beside it, and at least ``conclusive_centreline_dn``: paint fades with haze
    #: alike on the centreline and the edges, so their ratio does not, where 3 DN of
    #: centreline (the previous test) is not left beyond 1.5 km in 6 km visibility. Of the
    #: hypotheses the lower ridge levels tracked on the acquisition command's frames (1280x720
    #: and 640x360) with edges alike and no overhang, the runway's own stood 0.2-2 px (most
    #: 0.5-1.3), the false ones 0.0-0.46 px but one; replayed, 0.4 and 0.5 took as many
    #: runways, 0.3 a false one (BENCHMARKS)
    conclusive_centreline_px: float = 0.5
    conclusive_centreline_dn: float = 1.0
    #: a tracked hypothesis whose threshold stripes are wide enough to match
    #: (:func:`_threshold_pattern_match`) but match the Annex 14 pattern less than this is not
    #: the runway. On the accuracy command's frames the runway's own matched at 0.79 or more
    #: and every other tracked hypothesis at 0.73 or less, 99 % at 0.59 or less (``python -m
    #: tools.bench_detect stripes``). 0 disables it: a
    #: runway whose threshold has other markings (piano keys of another count, a displaced
    #: threshold's arrows) needs it
    min_match: float = 0.6


#: the longest gap (px) the ``ridge`` segments bridge (:func:`find_segments`)
RIDGE_GAP_PX = 6


class RidgeLevel(NamedTuple):
    """One level of the ``ridge`` segments (:func:`find_segments`, :data:`RIDGE_LEVELS`)."""

    sigmas: float  # the top-hat's threshold, σ above its mean
    along_px: float  # σ (px) of a smoothing along the image columns first; 0: none
    angle_step: float  # the Hough transform's angle bins (rad)


#: the ``ridge`` stage's levels (:func:`acquire`). A frame where a level finds no runway is
#: searched again at the next, where only a conclusive runway (:func:`_conclusive`) is taken,
#: if that level gave fewer segments than its ``RIDGE_MIN_SEGMENTS``: a frame with many is
#: not short of contrast, and searching it again costs ~15 ms a level. At 5σ clear air
#: at 1280x720 gives 40-60, haze 7-26 beyond 1.5 km, where the edge stripes stand 2-4σ above
#: the mean; at 3.5σ haze gives 14-31 and clear air 100 or more. The second level is searched
#: whatever the first gave: 2.7-3 km out in clear air (40-55 segments at 5σ) a far runway's
#: edges are often among its segments only, and 78 m out the edge stripes' segments at 5σ end
#: where the threshold bars begin, 50 px short of the threshold. That found 361 runways of 424
#: instead of 348, none false, and costs frames with no runway ~25 ms (``python -m
#: tools.bench_detect acquisition``, ``speed``; BENCHMARKS). The last level smooths along
#: the columns, the way a far runway's edges run (within ~15° of them on approach, plus the
#: roll): the sensor noise falls by ``sqrt(2 sqrt(π) σ)`` (2.3 at 1.5 px) and a 1 px stripe
#: hardly at all, so that in haze at 1.5-2 km its edges are among the segments. Merging a lower
#: level's segments into the first's found more at 1280x720 but took false runways at 960x540
#: and 640x360 (``python -m tools.bench_detect acquisition [--camera WxH]``, BENCHMARKS).
#: The angle step is 0.5° but at the second level, 1°: a far or hazy edge stripe, sub-pixel
#: and broken, gathers its votes in coarser bins, and that level takes only a conclusive
#: runway. That found 368 runways of 424 instead of 362, none false, no cell fewer. 1° at every
#: level took 2 false runways inside 1 km; at both lower levels, 369 but the 78 m frame in
#: crosswind lost (``python -m tools.bench_detect acquisition``; BENCHMARKS)
RIDGE_LEVELS = (RidgeLevel(5.0, 0.0, math.pi / 360), RidgeLevel(3.5, 0.0, math.pi / 180),
                RidgeLevel(3.5, 1.5, math.pi / 360))
RIDGE_MIN_SEGMENTS = (math.inf, 80)
#: the top-hat's least level (DN) on a frame not smoothed: on a clean frame the mean + kσ is
#: noise; smoothed, it falls with the noise
RIDGE_FLOOR_DN = 10.0
#: the ranking's weights (:func:`_likeness`): the centreline contrast (DN) that doubles a
#: hypothesis's rank, and the least factor its threshold's overhang leaves of it
RANK_CENTRELINE_DN = 2.0
RANK_OVERHANG_FLOOR = 0.75
#: a hypothesis whose shorter edge segment is less than this share of the threshold width it
#: implies is not tracked: a runway's edges are several times longer than its threshold is
#: wide on approach. Far out, the five best-ranked hypotheses were mostly runways 90-260 m
#: away made of two short segments, each 3 ms to fail; skipped, acquisition's verdicts are the
#: same to the frame, in 22.2 instead of 24.8 ms (``python -m tools.bench_detect acquisition``)
MIN_EDGE_SHARE = 0.15
#: at the lower ridge levels, where only a conclusive runway counts, a hypothesis whose
#: centreline stands less than this share of :attr:`ApproachPrior.conclusive_centreline_dn`
#: above the pavement before it is tracked is not tracked. Of the 380 hypotheses those levels
#: tracked on the acquisition command's frames and the speed command's 8 beyond 3 km, the 30
#: conclusive ones stood 1.57 DN or more before tracking, and 142 of the 350 others less than 1
#: (a one-off count over ``python -m tools.bench_detect acquisition``'s frames; BENCHMARKS)
PRESCREEN_CENTRELINE = 1.0
#: the longest segments paired into hypotheses (:func:`rank_hypotheses`). Far out a runway's
#: edges are short; at 2-3 km, in about one frame of six, they were among a frame's segments
#: but not its 40 longest. 60 found 328 runways of 424 against 325, no false one, in the same
#: time; 80 and 120 found no more (``python -m tools.bench_detect acquisition --max-segments
#: N``)
MAX_SEGMENTS = 60
#: how well a hypothesis's lines are known in the image before it is tracked
#: (:func:`hypothesis_covariance`): px, and the threshold's tilt (rad, about 3°). Of 1 to 3
#: px, 1.5 found the most runways with no false one; of 0.05 and 0.1 rad, 0.05 (``python -m
#: tools.bench_detect acquisition``, BENCHMARKS)
HYPOTHESIS_SIGMA_PX = 1.5
HYPOTHESIS_SIGMA_ROLL = 0.05


@dataclass(frozen=True)
class Segment:
    """An image segment in undistorted pixels."""

    a: NDArray[np.float64]
    b: NDArray[np.float64]

    @property
    def length(self) -> float:
        return float(np.hypot(*(self.b - self.a)))

    @property
    def line(self) -> ImageLine:
        return ImageLine.through(self.a, self.b)


def find_segments(image: NDArray, camera: Camera, method: str = "ridge",
                  min_length_px: float = 12.0, max_gap_px: int = RIDGE_GAP_PX,
                  sigmas: float = RIDGE_LEVELS[0].sigmas,
                  along_px: float = RIDGE_LEVELS[0].along_px,
                  angle_step: float = RIDGE_LEVELS[0].angle_step) -> list[Segment]:
    """Line segments in a raw grey image, end points undistorted.

    * ``ridge`` (default): thin bright lines (a white top-hat of 5 px, thresholded at
      ``sigmas`` σ above its mean, then :func:`cv2.HoughLinesP` bridging gaps of up to
      ``max_gap_px`` in ``angle_step`` bins (rad); with ``along_px``, the frame first smoothed
      along its columns by a Gaussian of that σ, :data:`RIDGE_LEVELS`): runway
      edge stripes and centrelines, which field boundaries and terrain texture do not have. A
      far runway's sub-pixel edge stripe passes the threshold in pieces, hence 6 px, not 3
      (``python -m tools.bench_detect ranking`` counts the frames whose runway edges are among
      the segments);
    * ``hough``: Canny edges with thresholds from the gradient's 97th percentile, then
      :func:`cv2.HoughLinesP`;
    * ``lsd``: OpenCV's line segment detector;
    * ``ridge+lsd``: both (a far runway's step edges are LSD's, not the ridge stage's).
    """
    if method == "ridge+lsd":
        return (find_segments(image, camera, "ridge", min_length_px, max_gap_px)
                + find_segments(image, camera, "lsd", min_length_px))
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img)
    if method == "ridge":
        floor = RIDGE_FLOOR_DN
        if along_px > 0:
            img = cv2.GaussianBlur(img, (1, 2 * math.ceil(3 * along_px) + 1), sigmaX=0,
                                   sigmaY=along_px)
            floor /= math.sqrt(2 * math.sqrt(math.pi) * along_px)  # the noise's σ falls so
        tophat = cv2.morphologyEx(img, cv2.MORPH_TOPHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5)))
        mean, std = cv2.meanStdDev(tophat)
        level = max(floor, float(mean[0, 0] + sigmas * std[0, 0]))
        binary = cv2.threshold(tophat, level, 255, cv2.THRESH_BINARY)[1]
        found = cv2.HoughLinesP(binary, 1, angle_step, 12, minLineLength=int(min_length_px),
                                maxLineGap=int(max_gap_px))
    elif method == "hough":
        smooth = cv2.GaussianBlur(img, (5, 5), 1.0)
        mag = cv2.magnitude(cv2.Sobel(smooth, cv2.CV_32F, 1, 0), cv2.Sobel(smooth, cv2.CV_32F, 0, 1))
        high = max(float(np.percentile(mag[::4, ::4], 97)), 40.0)
        edges = cv2.Canny(smooth, 0.4 * high, high, L2gradient=True)
        found = cv2.HoughLinesP(edges, 1, np.pi / 720, 15, minLineLength=int(min_length_px),
                                maxLineGap=2)
    elif method == "lsd":
        found = cv2.createLineSegmentDetector().detect(img)[0]
    else:
        raise InvalidInputError(f"unknown segment method {method!r} (ridge, hough, lsd, ridge+lsd)")
    raw = np.zeros((0, 4)) if found is None else found.reshape(-1, 4).astype(float)
    if len(raw) == 0:
        return []
    ends = camera.undistort(raw.reshape(-1, 2)).reshape(-1, 4)
    ends = ends[np.hypot(ends[:, 2] - ends[:, 0], ends[:, 3] - ends[:, 1]) >= min_length_px]
    return [Segment(e[:2], e[2:]) for e in ends]


def _pose_plausible(R_cw: NDArray, p: NDArray, runway: Runway, prior: ApproachPrior) -> bool:
    return bool(_plausible(R_cw[None], p[None], runway, prior)[0])


def _plausible(R_cw: NDArray, p: NDArray, runway: Runway, prior: ApproachPrior) -> NDArray[np.bool_]:
    """Which poses ``(R_cw (n, 3, 3), position_w (n, 3))`` lie in the approach envelope (NaN
    poses do not)."""
    R_cr, p_r = runway.to_rectangle_frame(R_cw, p)
    ahead = p_r[:, 1] - runway.half_length  # distance before the threshold
    height = -p_r[:, 2]
    with np.errstate(invalid="ignore"):
        glide = np.degrees(np.arctan2(height, ahead))
        axis_r = R_cr[:, 2]  # the optical axis in r: down the runway (-y_r), roughly level
        heading = np.degrees(np.arctan2(axis_r[:, 0], -axis_r[:, 1]))
        # image right in r: roll tilts it out of the ground plane
        roll = np.degrees(np.arcsin(np.clip(R_cr[:, 0, 2], -1.0, 1.0)))
        return ((prior.range_m[0] <= ahead) & (ahead <= prior.range_m[1]) & (height > 0)
                & (prior.glide_deg[0] <= glide) & (glide <= prior.glide_deg[1])
                & (np.abs(p_r[:, 0]) <= prior.max_lateral_ratio * ahead + 50.0)
                & (np.abs(heading) <= prior.max_heading_deg) & (np.abs(roll) <= prior.max_roll_deg))


@dataclass(frozen=True)
class Hypotheses:
    """A frame's runway hypotheses, most like a runway first (:func:`_likeness`): poses
    ``R_cw`` (n, 3, 3) and ``position_w`` (n, 3), their ``likeness`` (n,), and why there are
    none (``reason``: too few segments, or no pair of them a plausible runway)."""

    R_cw: NDArray[np.float64]
    position_w: NDArray[np.float64]
    likeness: NDArray[np.float64]
    reason: str | None = None
    #: the shorter of each hypothesis's two edge segments as a share of the threshold's width
    #: it implies (n,)
    edge_share: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    #: how many segments the frame gave, before the longest were kept
    segment_count: int = 0
    #: each hypothesis's centreline contrast (DN, :func:`_centreline_contrasts`) before it is
    #: tracked (n,)
    centreline_dn: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.likeness)


def rank_hypotheses(image: ArrayLike, camera: Camera, runway: Runway,
                    prior: ApproachPrior | None = None, method: str = "ridge",
                    max_segments: int = MAX_SEGMENTS, max_gap_px: int = RIDGE_GAP_PX,
                    centreline_dn: float = RANK_CENTRELINE_DN,
                    overhang_floor: float = RANK_OVERHANG_FLOOR,
                    level: RidgeLevel = RIDGE_LEVELS[0]) -> Hypotheses:
    """The runway hypotheses of a raw grey image, ranked as :func:`acquire` ranks them before
    tracking any: each pair of the ``max_segments`` longest segments (:func:`find_segments`, at
    the ridge ``level``) with the threshold across their lower ends, solved for a pose and kept
    inside ``prior``'s envelope, ordered by :func:`_likeness` with these weights."""
    frame = prepare_frame(image, camera, runway)
    return _ranked(_grey(image, frame), frame.blurred, camera, runway,
                   prior if prior is not None else ApproachPrior(), method, max_segments,
                   max_gap_px, centreline_dn, overhang_floor, level)


class PreparedFrame(NamedTuple):
    """A frame as acquisition works on it (:func:`prepare_frame`): grey in float32, its light
    blur (the markings, centreline and edges' likeness are sampled on it) and the tracker the
    hypotheses are fitted with (:func:`hypothesis_tracker`)."""

    img: NDArray[np.float32]
    blurred: NDArray[np.float32]
    tracker: LineTracker


def prepare_frame(image: ArrayLike, camera: Camera, runway: Runway,
                  config: DetectorConfig | None = None) -> PreparedFrame:
    """``image`` (raw pixels) prepared for :func:`judge_hypothesis` and :func:`acquire`."""
    tracker = hypothesis_tracker(camera, runway, config)
    img = tracker.prepare(image)
    return PreparedFrame(img, cv2.GaussianBlur(img, (3, 3), 0.7), tracker)


def _grey(image: ArrayLike, frame: PreparedFrame) -> NDArray:
    """The frame the segments are found on: the raw image where it is grey (its own dtype),
    else the prepared one."""
    raw = np.asarray(image)
    return raw if raw.ndim == 2 else frame.img


def searches_next_level(level: int, segment_count: int) -> bool:
    """Whether acquisition, having found no runway at ridge level ``level`` (an index of
    :data:`RIDGE_LEVELS`) from ``segment_count`` segments, searches the next level: there is
    one, and this level gave fewer than its :data:`RIDGE_MIN_SEGMENTS`."""
    return level + 1 < len(RIDGE_LEVELS) and segment_count < RIDGE_MIN_SEGMENTS[level]


def _ranked(grey: NDArray, blurred: NDArray, camera: Camera, runway: Runway, prior: ApproachPrior,
            method: str, max_segments: int, max_gap_px: int,
            centreline_dn: float = RANK_CENTRELINE_DN,
            overhang_floor: float = RANK_OVERHANG_FLOOR,
            level: RidgeLevel = RIDGE_LEVELS[0]) -> Hypotheses:
    """:func:`rank_hypotheses` on a frame already grey (``grey``) and lightly blurred, its
    ridge segments at ``level`` (:data:`RIDGE_LEVELS`)."""
    segments = find_segments(grey, camera, method, max_gap_px=max_gap_px, sigmas=level.sigmas,
                             along_px=level.along_px, angle_step=level.angle_step)
    none = Hypotheses(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), segment_count=len(segments))
    if len(segments) < 2:
        return replace(none, reason=LOW_CONTRAST)
    lengths = np.array([s.length for s in segments])
    segments = [segments[k] for k in np.argsort(-lengths, kind="stable")[:max_segments]]
    evidence, R_cw, p, edge_share = _hypotheses(segments, camera, runway, prior)
    if not len(evidence):
        return replace(none, reason=INCONSISTENT)
    likeness, centre = _likeness(blurred, camera, runway, evidence, R_cw, p, centreline_dn,
                                 overhang_floor)
    order = np.argsort(-likeness, kind="stable")
    return Hypotheses(R_cw[order], p[order], likeness[order], None, edge_share[order],
                      len(lengths), centre[order])


def hypothesis_tracker(camera: Camera, runway: Runway, config: DetectorConfig | None = None
                       ) -> LineTracker:
    """The tracker :func:`acquire` fits a hypothesis's lines with: ``config`` without the
    threshold's angle check or the inner-flank fit, its bars' length chosen by the least
    residual alone. A hypothesis's pose comes from its segments themselves: its predicted
    threshold angle carries no evidence to check the fitted one against; nor can it hold an
    edge fitted from a stripe's inner flank (on the accuracy command's frames that took one
    false runway more), or a threshold held to the bars' nominal length (one false runway more,
    its threshold on the aiming point markings 3 km out: crosswind, seed 0, frame 288). Its
    threshold is sampled as sparsely as the edges: a dozen hypotheses a frame are judged, and
    the beat against the bars the denser profiles average out does not decide a runway."""
    base = config if config is not None else DetectorConfig()
    return LineTracker(camera, runway, replace(base, threshold_angle_sigmas=0.0,
                                               inner_flank_stripes=False,
                                               threshold_width_margin=1.0,
                                               threshold_spacing_px=base.sample_spacing_px))


def hypothesis_covariance(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray,
                          sigma_px: float = HYPOTHESIS_SIGMA_PX,
                          sigma_roll: float = HYPOTHESIS_SIGMA_ROLL) -> NDArray[np.float64]:
    """The prior a hypothesis's pose ``(R_cw = C_w^c, camera centre position_w in w)`` is
    tracked with (6x6 over ``[δθ_w, δp_w]``), stated in the image, where the hypothesis was
    formed: its lines are where its segments are to ``sigma_px``, except for the threshold's
    tilt, which no segment gave (its threshold is the image row through its edges' lower
    ends), hence ``sigma_roll`` (rad) about the optical axis.

    ``sigma_px`` is turned into metres in the runway's rectangle frame: ``d σ / f`` across and
    up (the image shifts by σ), ``d σ / (f sin γ)`` along the runway (the threshold's row moves
    by σ), with ``d`` the distance from the threshold (ahead and up) and ``γ`` the glide angle (at
    least 0.02 rad), plus 0.5 m in each axis and 1 mrad in attitude. A prior of 1 % of the
    distance in every axis (the previous one) is a σ of 11 px across and up at any range: the
    threshold was searched up to 40 px either side, a far runway's whole length, and settled
    on the touchdown markings or the far end (``python -m tools.bench_detect acquisition``:
    316 right and 1 wrong of 424 with it, 325 and 0 with this one; BENCHMARKS gives the
    variants tried)."""
    R_cw = np.asarray(R_cw, float)
    _, p_r = runway.to_rectangle_frame(R_cw, position_w)
    ahead, height = p_r[1] - runway.half_length, -p_r[2]
    distance = float(np.hypot(ahead, height))
    sin_glide = max(height / max(distance, 1e-9), 0.02)
    shift = sigma_px * distance / camera.fx
    position_cov_r = np.diag([shift**2, (shift / sin_glide) ** 2, shift**2])
    axis_w = R_cw[2]  # the optical axis in w
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * 1e-3**2 + sigma_roll**2 * np.outer(axis_w, axis_w)
    cov[3:, 3:] = runway.R_wr @ position_cov_r @ runway.R_wr.T + np.eye(3) * 0.5**2
    return cov


def acquire(image: ArrayLike, camera: Camera, runway: Runway, config: DetectorConfig | None = None,
            prior: ApproachPrior | None = None, method: str = "ridge", max_segments: int = MAX_SEGMENTS,
            max_hypotheses: int = 5) -> Detection:
    """The runway in a full frame, with no predicted pose (see the module docstring).

    The ``max_hypotheses`` most like a runway (:func:`rank_hypotheses`) are tracked with a prior
    stated in the image (:func:`hypothesis_covariance`), in that order; the winner has the best
    support, contrast and share of painted stripes along its lines, two edges that look alike
    (:func:`_edge_symmetries`), shows the runway's markings where it is large enough to
    (:attr:`ApproachPrior.markings_from_px`) and has no threshold bars before its threshold
    (:func:`_stripes_before_threshold`), and where its threshold stripes are wide enough to see,
    they match the Annex 14 pattern (:attr:`ApproachPrior.min_match`); one they refute does not
    count against ``max_hypotheses``, and one whose edge segments are too short for the
    threshold it implies (:data:`MIN_EDGE_SHARE`) is not tracked. A hypothesis that shows the
    runway conclusively (:func:`_conclusive`) wins at once. A frame with no runway is searched
    again at the second ridge level, and at the third if the second gave few segments; there
    only a conclusive runway counts, and only hypotheses with a centreline are tracked
    (:data:`RIDGE_LEVELS`, :data:`RIDGE_MIN_SEGMENTS`, :data:`PRESCREEN_CENTRELINE`)."""
    prior = prior if prior is not None else ApproachPrior()
    frame = prepare_frame(image, camera, runway, config)
    grey = _grey(image, frame)
    ranked = _ranked(grey, frame.blurred, camera, runway, prior, method, max_segments,
                     RIDGE_GAP_PX)
    det = _best_hypothesis(ranked, frame, camera, runway, prior, max_hypotheses)
    if det.found or method != "ridge":
        return det
    level = 0
    while searches_next_level(level, ranked.segment_count):
        level += 1
        ranked = _ranked(grey, frame.blurred, camera, runway, prior, method, max_segments,
                         RIDGE_GAP_PX, level=RIDGE_LEVELS[level])
        again = _best_hypothesis(ranked, frame, camera, runway, prior, max_hypotheses,
                                 conclusive_only=True)
        if again.found:
            return again
    return det


#: :attr:`Verdict.rejected` of a hypothesis whose threshold stripes refute it (it does not
#: count against :func:`acquire`'s ``max_hypotheses``)
REFUTED = "its threshold stripes unlike Annex 14"


@dataclass(frozen=True)
class Verdict:
    """One hypothesis tracked and judged as :func:`acquire` judges it
    (:func:`judge_hypothesis`): its detection (None where tracking raised), its score, whether
    it shows the runway conclusively (:func:`_conclusive`), and why it cannot be the runway
    (None: it can)."""

    detection: Detection | None
    score: float = 0.0
    conclusive: bool = False
    rejected: str | None = None


def judge_hypothesis(R_cw: NDArray, position_w: NDArray, frame: PreparedFrame, camera: Camera,
                     runway: Runway, prior: ApproachPrior) -> Verdict:
    """A hypothesis's pose ``(R_cw = C_w^c, camera centre position_w in w)`` tracked with its
    prior stated in the image (:func:`hypothesis_covariance`) on ``frame``
    (:func:`prepare_frame`) and judged: its score
    is the geometric mean over its lines of support x contrast x (0.25 + stripe share), raised
    by its centreline and the likeness of its edges, lowered by its threshold's overhang,
    weighed by its stripes' Annex 14 match where they are wide enough; it is rejected where it
    is not tracked, gives no pose, lies outside ``prior``'s envelope, lacks the markings its
    size would show, has threshold bars before its threshold or stripes unlike Annex 14
    (:data:`REFUTED`)."""
    img, blurred, tracker = frame
    try:
        det = tracker.track(img, R_cw, position_w,
                            hypothesis_covariance(camera, runway, R_cw, position_w), prepared=img)
    except VisionError as exc:
        return Verdict(None, rejected=f"not tracked ({exc})")
    if not det.found:
        return Verdict(det, rejected=f"not tracked ({det.reason})")
    # every line must be supported: the geometric mean, not the sum
    score = float(np.exp(np.mean([np.log(f.support * f.contrast * (0.25 + f.stripe_share) + 1e-9)
                                  for f in det.fits.values()])))
    try:
        pose = solve_pose(det.lines, camera.ideal, runway)
    except VisionError as exc:
        return Verdict(det, rejected=f"no pose ({exc})")
    if not _pose_plausible(pose.R_cw, pose.position_w, runway, prior):
        return Verdict(det, rejected="outside the approach envelope")
    centre = _centreline_contrast(blurred, camera, runway, pose)
    if not _marked(det, centre, prior):
        return Verdict(det, rejected="no markings where its size would show them")
    if _stripes_before_threshold(blurred, camera, runway, pose):
        return Verdict(det, rejected="threshold bars before its threshold")
    overhang = _threshold_overhang(blurred, camera, runway, pose)
    alike = float(_edge_symmetries(blurred, camera, runway, pose.R_cw[None],
                                   pose.position_w[None])[0])
    match = _threshold_pattern_match(blurred, camera, runway, pose)
    if prior.min_match > 0 and match < prior.min_match:  # NaN (too narrow to match) passes
        return Verdict(det, rejected=REFUTED)
    score *= (1.0 + max(centre, 0.0) / 5.0) * max(1.0 - overhang, 0.0) * alike
    if math.isfinite(match):
        score *= 0.5 + max(match, 0.0)
    edge_gradient = float(np.mean([det.fits[side].contrast for side in ("left", "right")]))
    return Verdict(det, score,
                   score > 0 and _conclusive(centre, overhang, alike, match, edge_gradient, prior))


def tracked_hypotheses(ranked: Hypotheses, max_hypotheses: int, conclusive_only: bool = False,
                       prior: ApproachPrior | None = None) -> NDArray[np.intp]:
    """The indices of ``ranked``'s hypotheses :func:`acquire` may track, in order, up to twice
    ``max_hypotheses`` (the refuted ones do not count against it): those whose edge segments
    are long enough for the threshold they imply (:data:`MIN_EDGE_SHARE`) and, with
    ``conclusive_only`` (the lower ridge levels), whose centreline stands out enough before
    tracking (:data:`PRESCREEN_CENTRELINE`)."""
    prior = prior if prior is not None else ApproachPrior()
    # a hypothesis its stripes refute does not count against max_hypotheses (up to twice as
    # many are tracked): near the runway its few thresholds' variants fill the first places.
    # Nor does one not worth a track: far out they filled the first places, and the runway
    # ranked below them was never tracked
    worth = ranked.edge_share >= MIN_EDGE_SHARE
    if conclusive_only:
        # only a conclusive runway counts here, and its centreline stands at least
        # conclusive_centreline_dn above the pavement once tracked: one with less before
        # tracking is not worth a track (PRESCREEN_CENTRELINE)
        worth &= ranked.centreline_dn >= PRESCREEN_CENTRELINE * prior.conclusive_centreline_dn
    return np.flatnonzero(worth)[:2 * max_hypotheses]


def _best_hypothesis(ranked: Hypotheses, frame: PreparedFrame, camera: Camera, runway: Runway,
                     prior: ApproachPrior, max_hypotheses: int, conclusive_only: bool = False
                     ) -> Detection:
    """:func:`acquire`'s choice among a frame's ranked hypotheses (:func:`judge_hypothesis`):
    the first conclusive one, else the best scored; with ``conclusive_only`` only a
    conclusive one."""
    if ranked.reason is not None:
        return not_found(ranked.reason)
    best: Detection | None = None
    best_score = 0.0
    refuted = 0
    for tracked, k in enumerate(tracked_hypotheses(ranked, max_hypotheses, conclusive_only,
                                                   prior)):
        if tracked - refuted >= max_hypotheses:
            break
        verdict = judge_hypothesis(ranked.R_cw[k], ranked.position_w[k], frame, camera, runway,
                                   prior)
        if verdict.rejected == REFUTED:
            refuted += 1
        if verdict.rejected is not None:
            continue
        if verdict.conclusive:
            return verdict.detection
        if not conclusive_only and verdict.score > best_score:
            best, best_score = verdict.detection, verdict.score
    if best is None:
        return not_found(UNLIKE_ANNEX_14 if refuted else INCONSISTENT)
    return best


def _likeness(blurred: NDArray, camera: Camera, runway: Runway, evidence: NDArray, R_cw: NDArray,
              p: NDArray, centreline_dn: float = RANK_CENTRELINE_DN,
              overhang_floor: float = RANK_OVERHANG_FLOOR
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """How much each hypothesis ``(evidence (n,), R_cw (n, 3, 3), position_w (n, 3))`` looks
    like a runway before any is tracked (a few dozen samples each, on the lightly blurred
    frame): its segments' evidence, a centreline in the middle (``centreline_dn`` of contrast
    doubles it), two edges alike (:func:`_edge_symmetries`) and, weakly, no threshold bars beyond
    its edges (``overhang_floor``): a hypothesis's threshold is where its edges' segments end,
    which may be short of the bars, so that a runway's own overhang was often high (``python -m
    tools.bench_detect ranking`` compares these weights with the overhang's full weight and the
    centreline's at 5 DN), and each one's centreline contrast (DN; 0 where too little of it is
    in view)."""
    contrast = _centreline_contrasts(blurred, camera, runway, R_cw, p)
    centre = np.maximum(contrast, 0.0)
    overhang = _threshold_overhangs(blurred, camera, runway, R_cw, p)
    return (np.sqrt(evidence) * (1.0 + centre / centreline_dn)
            * np.maximum(1.0 - overhang, overhang_floor)
            * _edge_symmetries(blurred, camera, runway, R_cw, p)), contrast


def _conclusive(centre_dn: float, overhang: float, alike: float, match: float,
                edge_gradient: float, prior: ApproachPrior) -> bool:
    """Whether a tracked hypothesis shows enough of a runway to stop looking: the Annex 14
    threshold stripes (:func:`_threshold_pattern_match` at least
    :attr:`ApproachPrior.conclusive_match`) and two edges alike (0.8, :func:`_edge_symmetries`)
    where its stripes are wide enough to match; where they are not, edges alike
    (:attr:`ApproachPrior.conclusive_alike`), a centreline as bright as its edges' gradient
    ``edge_gradient`` (DN per px) says paint is there
    (:attr:`ApproachPrior.conclusive_centreline_px`) and at most half its threshold's step
    beyond its edges."""
    if math.isfinite(match):
        return 0 < prior.conclusive_match <= match and alike >= 0.8
    centreline = max(prior.conclusive_centreline_dn, prior.conclusive_centreline_px * edge_gradient)
    return 0 < prior.conclusive_alike <= alike and centre_dn >= centreline and overhang < 0.5


def _marked(det: Detection, centre_dn: float, prior: ApproachPrior) -> bool:
    """Whether a detection large enough to show the runway's markings shows them
    (:attr:`ApproachPrior.markings_from_px`); an edges-only detection passes."""
    lines = det.lines
    if prior.markings_from_px <= 0 or lines.threshold is None:
        return True
    a, b = lines.threshold.intersect(lines.left), lines.threshold.intersect(lines.right)
    if abs(a[2]) < 1e-12 or abs(b[2]) < 1e-12:
        return True
    width = float(np.hypot(*(a[:2] / a[2] - b[:2] / b[2])))
    if width <= prior.markings_from_px:
        return True
    return (det.fits["threshold"].stripe_share >= prior.min_bar_share
            or centre_dn >= prior.min_centreline_dn)


def _project_each(camera: Camera, points_w: NDArray, R_cw: NDArray, p: NDArray
                  ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Raw pixels (n, k, 2) of the same ``k`` world points seen from each of ``n`` poses, and
    which poses see all of them in front of the camera (the others' rows are zeros)."""
    # (n, k, 3) @ (n, 3, 3): a batched product (einsum took three times as long)
    X = (points_w[None, :, :] - p[:, None, :]) @ np.swapaxes(R_cw, 1, 2)
    seen = np.all(X[..., 2] > 0, axis=1)
    raw = np.zeros((*X.shape[:2], 2), np.float32)
    if seen.any():
        ideal = camera.project_camera(X[seen].reshape(-1, 3), distort=False)
        raw[seen] = distort_ideal(camera, ideal).reshape(-1, X.shape[1], 2).astype(np.float32)
    return raw, seen


def _sample_each(img: NDArray, raw: NDArray, border: int = cv2.BORDER_CONSTANT) -> NDArray:
    """Bilinear samples of ``img`` at raw pixels (n, k, 2), one remap for all (the maps as an
    n x k image: OpenCV's remap takes fewer than 32767 rows, and a busy frame's hypotheses
    times their samples were more as one column)."""
    return cv2.remap(img, np.ascontiguousarray(raw[..., 0]), np.ascontiguousarray(raw[..., 1]),
                     cv2.INTER_LINEAR, borderMode=border)


def _runway_axes(runway: Runway) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(across, along)`` in ``w``: the threshold from its left to its right corner (full
    width), and the unit vector along the left edge from the threshold toward the far end."""
    c = runway.corners_w
    return c[1] - c[0], (c[3] - c[0]) / np.linalg.norm(c[3] - c[0])


def _threshold_overhangs(img: NDArray, camera: Camera, runway: Runway, R_cw: NDArray, p: NDArray
                         ) -> NDArray[np.float64]:
    """How much of the threshold's step (the bars, 15 m inside, against the approach side, 15 m
    out) continues beyond the hypothesized edges, as a share of the step between them, for each
    pose ``(R_cw (n, 3, 3), position_w (n, 3))``: near 0 for a runway, near 1 for a part of one
    (an edge and the centreline). ``img`` is lightly blurred (once per frame, by the caller)."""
    c = runway.corners_w
    across, along = _runway_axes(runway)
    u = np.concatenate([np.linspace(0.1, 0.9, 16), np.linspace(-0.4, -0.1, 6),
                        np.linspace(1.1, 1.4, 6)])
    base = c[0] + u[:, None] * across
    raw, seen = _project_each(camera, np.concatenate([base + 15.0 * along, base - 15.0 * along]),
                              R_cw, p)
    step = _sample_each(img, raw, cv2.BORDER_REPLICATE)
    step = step[:, :len(u)] - step[:, len(u):]
    inside = _row_percentiles(step[:, :16], 50)
    beyond = np.maximum(_row_percentiles(step[:, 16:22], 50), _row_percentiles(step[:, 22:], 50))
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.clip(beyond / inside, 0.0, 1.0)
    return np.where(seen & (inside > 1.0), share, 0.0)


def _centreline_contrasts(img: NDArray, camera: Camera, runway: Runway, R_cw: NDArray, p: NDArray
                          ) -> NDArray[np.float64]:
    """How much brighter the runway's centreline is than the pavement either side of it (DN,
    the 70th percentile over its length: the dashes cover 60 % of it), for each pose
    ``(R_cw (n, 3, 3), position_w (n, 3))``: the signature that tells a runway from half of one
    (an edge and the centreline) or from a taxiway, whose middle is plain. ``img`` is lightly
    blurred."""
    c = runway.corners_w
    near, far = (c[0] + c[1]) / 2, (c[3] + c[2]) / 2
    across = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    s = np.linspace(0.05, 0.6, 48)[:, None]
    axis = near + s * (far - near)
    offsets = np.array([0.0, -0.2, 0.2, -0.3, 0.3]) * runway.half_width * 2
    pts = (axis[:, None, :] + offsets[None, :, None] * across).reshape(-1, 3)
    raw, seen = _project_each(camera, pts, R_cw, p)
    inside = camera.in_image(raw).reshape(len(p), len(s), -1).all(axis=2)
    vals = _sample_each(img, raw).reshape(len(p), len(s), -1)
    contrast = vals[..., 0] - vals[..., 1:].mean(axis=2)
    count = inside.sum(axis=1)
    return np.where(seen & (count >= 8), _row_percentiles(contrast, 70, inside), 0.0)


def _row_percentiles(a: NDArray, q: float, valid: NDArray | None = None) -> NDArray[np.float64]:
    """Each row's ``q``-th percentile of its ``valid`` entries (all where None;
    :func:`numpy.percentile`'s linear interpolation, the median at 50, rows at once, without
    its per-call cost; NaN where a row has none)."""
    valid = np.ones(np.shape(a), bool) if valid is None else valid
    a = np.sort(np.where(valid, a, np.inf).astype(float), axis=1)
    n = valid.sum(axis=1)
    position = q / 100.0 * (n - 1)
    lo = np.floor(position).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    rows = np.arange(len(a))
    lo_c, hi_c = np.clip(lo, 0, a.shape[1] - 1), np.clip(hi, 0, a.shape[1] - 1)
    with np.errstate(invalid="ignore"):
        out = a[rows, lo_c] + (a[rows, hi_c] - a[rows, lo_c]) * (position - lo)
    return np.where(n > 0, out, np.nan)


def _edge_symmetries(img: NDArray, camera: Camera, runway: Runway, R_cw: NDArray, p: NDArray,
                     floor_dn: float = 6.0) -> NDArray[np.float64]:
    """How alike the two edges' steps are (the pavement 10 % of the width inside against the
    ground as far outside, DN, median along the near 60 % of each edge), for each pose: 1 when
    they are equal, toward 0 when one edge has a step and the other none. The two sides of a
    runway look alike; an edge and the centreline (half a runway) do not: the centreline has
    pavement on both sides. ``floor_dn`` keeps two faint steps alike."""
    c = runway.corners_w
    s = np.linspace(0.05, 0.6, 24)[:, None]
    left, right = c[0] + s * (c[3] - c[0]), c[1] + s * (c[2] - c[1])
    across = c[1] - c[0]
    pts = np.concatenate([left + 0.1 * across, left - 0.1 * across, right - 0.1 * across,
                          right + 0.1 * across])
    raw, seen = _project_each(camera, pts, R_cw, p)
    vals = _sample_each(img, raw, cv2.BORDER_REPLICATE).reshape(len(p), 4, len(s))
    step_left = np.median(vals[:, 0] - vals[:, 1], axis=1)
    step_right = np.median(vals[:, 2] - vals[:, 3], axis=1)
    alike = 1.0 - np.abs(step_left - step_right) / (np.abs(step_left) + np.abs(step_right) + floor_dn)
    return np.where(seen, alike, 1.0)


def _stripes_before_threshold(img: NDArray, camera: Camera, runway: Runway, pose,
                              min_dn: float = 40.0) -> bool:
    """Whether the pose's threshold has the threshold bars before it rather than after it: a
    threshold put on the designation's near side, the bars then lying on the approach side.

    Across the runway at 4 to 24 m before and after the threshold, the spread between the
    70th and 10th percentiles of 16 samples: bars (half the width or more painted) give a
    spread of the paint against the asphalt, a stopway's chevrons or the ground before it
    (a few samples on paint) far less. The bars are before the threshold when that spread is
    ``min_dn`` or more and twice the one after it."""
    c = runway.corners_w
    across, along = _runway_axes(runway)
    u = np.linspace(0.1, 0.9, 16)
    m = np.array([4.0, 8.0, 12.0, 16.0, 20.0, 24.0])
    pts = c[0] + u[None, :, None] * across + np.concatenate([-m, m])[:, None, None] * along
    raw, seen = _project_each(camera, pts.reshape(-1, 3), pose.R_cw[None], pose.position_w[None])
    if not seen[0]:
        return False
    inside = camera.in_image(raw[0]).reshape(2 * len(m), len(u)).all(axis=1)
    vals = _sample_each(img, raw)[0].reshape(2 * len(m), len(u))
    spread = np.where(inside, _row_percentiles(vals, 70) - _row_percentiles(vals, 10), 0.0)
    before, after = spread[:len(m)].max(), spread[len(m):].max()
    return bool(before >= min_dn and before >= 2.0 * after)


def _threshold_pattern(runway: Runway, u: NDArray) -> NDArray[np.float64]:
    """The Annex 14 threshold stripes (:func:`vision.runway.threshold_stripes`) at fractions
    ``u`` of the runway's width: 1 on a stripe, 0 between."""
    x = u * 2.0 * runway.half_width
    stripes = threshold_stripes(2.0 * runway.half_width)
    return np.any((x[:, None] >= stripes[:, 0]) & (x[:, None] < stripes[:, 1]), axis=1).astype(float)


def _threshold_pattern_match(img: NDArray, camera: Camera, runway: Runway, pose,
                             min_stripe_px: float = 2.5) -> float:
    """How well the pavement 8 and 16 m inside the pose's threshold matches the Annex 14
    stripes (normalized correlation across the runway, in [-1, 1]); NaN where the stripes are
    narrower than ``min_stripe_px`` in the image or not all in it."""
    c = runway.corners_w
    across, along = _runway_axes(runway)
    u = np.linspace(0.02, 0.98, 96)
    pts = np.concatenate([c[0] + u[:, None] * across + m * along for m in (8.0, 16.0)])
    raw, seen = _project_each(camera, pts, pose.R_cw[None], pose.position_w[None])
    if not seen[0]:
        return math.nan
    r = raw[0]
    stripes = threshold_stripes(2.0 * runway.half_width)
    stripe_px = float(np.hypot(*(r[len(u) - 1] - r[0]))) * float(
        stripes[0, 1] - stripes[0, 0]) / (2.0 * runway.half_width)
    pattern = _threshold_pattern(runway, u)
    if stripe_px < min_stripe_px or not np.all(camera.in_image(r)):
        return math.nan
    vals = _sample_each(img, raw)[0].reshape(2, len(u)).mean(axis=0)
    a, b = vals - vals.mean(), pattern - pattern.mean()
    norm = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(a @ b / norm) if norm > 0 else math.nan


def _centreline_contrast(img: NDArray, camera: Camera, runway: Runway, pose) -> float:
    return float(_centreline_contrasts(img, camera, runway, pose.R_cw[None],
                                       pose.position_w[None])[0])


def _threshold_overhang(img: NDArray, camera: Camera, runway: Runway, pose) -> float:
    return float(_threshold_overhangs(img, camera, runway, pose.R_cw[None],
                                      pose.position_w[None])[0])


def _hypotheses(segments: list[Segment], camera: Camera, runway: Runway, prior: ApproachPrior
                ) -> tuple[NDArray, NDArray, NDArray]:
    """Edge pairs converging above them, the threshold across their lower ends: the plausible
    poses ``(evidence (n,), R_cw (n, 3, 3), position_w (n, 3))``, most evidence first (the
    pair's length, and a centreline between them). All pairs are solved in one batch."""
    a_end, b_end = np.array([s.a for s in segments]), np.array([s.b for s in segments])
    ones = np.ones((len(segments), 1))
    lines = canonical_coefficients(np.cross(np.hstack([a_end, ones]), np.hstack([b_end, ones])))
    a_low = (a_end[:, 1] > b_end[:, 1])[:, None]
    lows, highs = np.where(a_low, a_end, b_end), np.where(a_low, b_end, a_end)
    d = highs - lows
    steep = np.abs(d[:, 1]) >= 0.15 * np.hypot(d[:, 0], d[:, 1])  # edges are not near-horizontal
    candidates = np.flatnonzero(steep)
    lengths = np.hypot(*(b_end - a_end).T)
    a, b = _edge_pairs(lines[candidates], lows[candidates], highs[candidates], lengths[candidates])
    i, j = candidates[a], candidates[b]
    # the threshold across the lower end of the pair, where the higher of their low ends is
    bottom = np.maximum(lows[i, 1], lows[j, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        ul = -(lines[i, 1] * bottom + lines[i, 2]) / lines[i, 0]
        ur = -(lines[j, 1] * bottom + lines[j, 2]) / lines[j, 0]
    keep = (np.abs(lines[i, 0]) >= 1e-9) & (np.abs(lines[j, 0]) >= 1e-9) & (ur - ul >= 4.0)
    i, j, ul, ur, bottom = i[keep], j[keep], ul[keep], ur[keep], bottom[keep]
    threshold = canonical_coefficients(np.stack([np.zeros_like(ul), ur - ul, -bottom * (ur - ul)], axis=1))
    batch = solve_pose_batch(np.stack([lines[i], lines[j], threshold], axis=1), camera.ideal, runway)
    ok = batch.ok & _plausible(batch.R_cw, batch.position_w, runway, prior)
    i, j = i[ok], j[ok]
    if not len(i):  # no pair of steep segments a plausible runway (perhaps none steep at all)
        return np.zeros(0), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0)
    R_cw, p = batch.R_cw[ok], batch.position_w[ok]
    li, lj = lengths[i], lengths[j]
    evidence = 2.0 * np.minimum(li, lj)
    # a centreline: the first steep segment between them through the same vanishing point
    vp = np.cross(lines[i], lines[j])
    v = vp[:, :2] / vp[:, 2:3]
    m = np.flatnonzero(steep)
    between = ((lows[i, 0][:, None] < lows[m, 0][None, :]) & (lows[m, 0][None, :] < lows[j, 0][:, None])
               & (m[None, :] != i[:, None]) & (m[None, :] != j[:, None])
               & (np.abs(v @ lines[m, :2].T + lines[m, 2][None, :]) < 3.0))
    has = between.any(axis=1)
    first = m[np.argmax(between, axis=1)]
    evidence = evidence + np.where(has, 1.5 * np.minimum(lengths[first], np.minimum(li, lj)), 0.0)
    edge_share = np.minimum(li, lj) / (ur - ul)[ok]
    order = np.argsort(-evidence, kind="stable")
    return evidence[order], R_cw[order], p[order], edge_share[order]


def _edge_pairs(coeffs: NDArray, lows: NDArray, highs: NDArray, lengths: NDArray
                ) -> tuple[NDArray, NDArray]:
    """Index pairs ``(i, j)`` (row-major, as two nested loops would meet them) of segments that
    could be a runway's left and right edges: ``i`` starts left of ``j``, they converge above
    both, are about as long, and a threshold can cross both near their lower ends. All pairs at
    once: the pose of each survivor is what costs."""
    vp = np.cross(coeffs[:, None, :], coeffs[None, :, :])  # (n, n, 3) intersections
    w = vp[..., 2]
    ok = (lows[:, 0][:, None] < lows[:, 0][None, :]) & (np.abs(w) >= 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        v_row = vp[..., 1] / np.where(ok, w, 1.0)
    ok &= v_row < np.minimum(highs[:, 1][:, None], highs[:, 1][None, :]) + 2.0
    ok &= np.minimum(lengths[:, None], lengths[None, :]) >= 0.4 * np.maximum(lengths[:, None],
                                                                               lengths[None, :])
    ok &= (np.abs(lows[:, 1][:, None] - lows[:, 1][None, :])
           <= 0.5 * np.abs(lows[:, 0][None, :] - lows[:, 0][:, None]) + 3.0)
    return np.nonzero(ok)
