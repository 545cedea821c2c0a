"""Runway line detection on rendered approaches: accuracy, consistency and speed.

    python -m tools.bench_detect accuracy [--seeds 2] [--every 8] [--config TOML]
    python -m tools.bench_detect covariance [--seeds 2] [--every 8] [--config TOML]
    python -m tools.bench_detect speed [--frames 40]
    python -m tools.bench_detect bias [--seed 2]
    python -m tools.bench_detect edge-thirds [--seed 0] [--near 2100] [--far 2700]
    python -m tools.bench_detect correlation [--seed 0] [--render CONDITION] [--pipeline]
    python -m tools.bench_detect acquisition [--seeds 2] [--every 8] [--method ridge]
                                             [--max-segments 60] [--max-hypotheses 5]
                                             [--no-early-stop] [--camera WxH]
    python -m tools.bench_detect misses [--seeds 2] [--every 8]
    python -m tools.bench_detect ranking [--seeds 2] [--every 8]
    python -m tools.bench_detect stripes [--seeds 2] [--every 8]
    python -m tools.bench_detect edge-stripes [--noise 1 3]
    python -m tools.bench_detect first-pass [--seed 0] [--track-back] [--acquisition-range M]
                                            [--render PRESET]
    python -m tools.bench_detect fix-bias [--seed 0] [--acquisition-range 0] [--stopway M]
    python -m tools.bench_detect lock [--seed 0] [--frames 12] [--contrast-offset 0.4 0]
                                      [--contrast-end 0.55 0]

``accuracy``: for each condition (clear; haze, 6 km visibility; low sun with glare; a 10 m/s
crosswind, the nose crabbed 8°), all with the parallel taxiway and road as distractors:

* tracking from a filter-like prediction (the true pose moved by a draw from 0.3 mrad, 0.3 m +
  0.05 % of the range): share of in-view frames with lines, line error (distance of the true
  threshold corners from each detected line, px) by range band, and the variance of the
  normalized offset and angle errors (1 when the covariance tells the truth; the stated
  covariance is the frame's own, ``vision.lines.ImageLine.cov``), that of their bulk (the
  squared normalized MAD) and the share beyond 5 (gross errors: a line on another feature);
* acquisition with no prior, frames closer than 3 km: right (all corner errors < 2 px), wrong
  (a false detection) or none.

``covariance``: the accuracy command's tracked lines by condition, range band, line (edges,
threshold) and the flank the points came from (``vision.detect.LineFit.flank``): the RMS offset
and angle errors against their stated σ (the frame's own, ``ImageLine.cov``) and the σ of the
points' scatter alone, and the mean square of the errors normalized by each: where the stated
covariance is cautious or overconfident. ``python -m tools.line_calibration`` fits the stated
covariance's model to the same kind of frames.

``bias``: the mean signed error of each line, outward positive (away from the runway across
an edge, toward the approach across the threshold), tracked from the true pose on a 1.5 km
approach: the part of the error every frame shares, which a filter cannot average away.

``edge-thirds``: the edges tracked from the true pose, every 6th frame of a default approach
between two ranges: their inlier points' mean outward offset over the near, middle and far third
of each edge (a tilt of the fitted edges, which moves the vanishing point, shows as thirds of
different size).

``correlation``: every frame of a default approach tracked from a filter-like prediction drawn
afresh for each frame, or with ``--pipeline`` the lines ``runway-nav process`` finds in it (the
filter's prior, smooth from frame to frame, guiding them); per range band and line component
(angle, offset), the error normalized by the frame's own covariance: its mean square, its mean
and its autocorrelation over 1, 4 and 8 s: how far from white the detector's errors are, which
the filter's model of them (``vision.detect.CORRELATED_ERRORS``, ``fusion.line_bias``) must
cover.

``acquisition``: acquisition alone on the accuracy command's frames, with the segment method
and the number of segments and tracked hypotheses of :func:`vision.detect.acquire` chosen
(``--no-early-stop``: every one tracked, none ending the search as conclusive): right, wrong
and none by condition and range, and ms per frame.

``misses``: the acquisition frames acquisition misses, one row each: the true pose judged as a
hypothesis would be (:func:`vision.detect.judge_hypothesis`: does the runway pass the checks at
all?) and, at each ridge level (:data:`vision.detect.RIDGE_LEVELS`), the segments (both true
edges among them? among the longest, which are paired?), the first hypothesis within
:data:`NEAR_TRUTH_PX` of the truth, where it stands in the order acquisition tracks them
(:func:`vision.detect.tracked_hypotheses`) and how it is judged.

``ranking``: on the same frames, the rank of the first right hypothesis of the twenty that
:func:`vision.detect.rank_hypotheses` ranks first, with its weights and with the previous ones;
and at 1-3 km the frames whose two runway edges are among the ``MAX_SEGMENTS`` longest ridge
segments (acquisition's), with gaps of 3 and of 6 px bridged.

``stripes``: on the same frames, the first ten hypotheses tracked as acquisition tracks them:
how their threshold stripes, where wide enough to see, match the Annex 14 pattern, the right
ones against the others, and how many of each the acquisition's ``min_match`` refuses.

``edge-stripes``: an edge's stripe model on ideal blurred profiles across a runway edge
(:func:`tools.sim.bars.edge_stripe_boundary_errors`: asphalt, a side stripe of known width, a
shoulder, white noise): the boundary points' mean and median error (+ outward) and the share
more than 1 px off, by the stripe's width in the image, blur and noise. Free of the renderer:
what the detector itself makes of a stripe too thin to resolve.

``first-pass``: ``runway-nav process``'s first detection pass
(:class:`tools.process.FrameDetector`, one process, gyro-aided from the simulated IMU as
``process`` is from the log's) over every frame of a default approach, JPEG-compressed as the
simulated log holds them: frames with lines (and of them tracked back from a later lock),
acquisition tries, lines more than 2 px from the truth (the largest distance of a true threshold
corner from its line), the 95th percentile of that distance, the farthest frame with lines, and
the time; acquiring out to ``process``'s ``acquisition_range_m`` unless ``--acquisition-range``
says otherwise.

``fix-bias``: the same pass's lines (acquiring as far as the detector does, by default)
solved for the camera's position with the true attitude (what the paper's design measures):
mean error (height up) and spread by range band, and the along-track error as a share of the
range: a bias the frames share, which the filter's model of the lines' errors must hold.

``lock``: the first pass's first lock on the same frames, with and without the gyro's rotation
between frames, with and without the fading-line term of the lines' covariance: over the frames
after it, the largest (and median) distance of the predicted
edges' ends from the true edges, and of the true threshold corners from the fitted edges.

``speed``: ms per 1280x720 frame on the same rendered frames, best of 3: the renderer,
acquisition (on all of them, and on those closer than 3 km, where its rate is judged; farther
out it searches every level in vain), tracking, and OpenCV's LSD and Canny + HoughLinesP (the
segment detectors an acquisition could start from) for scale.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tools.sim.render import frame_truth
from tools.sim.scenario import RENDER_PRESETS, Scenario
from tools.sim.simulator import Simulation, simulate
from vision.detect import (
    MAX_SEGMENTS,
    RIDGE_LEVELS,
    ApproachPrior,
    CameraRotations,
    DetectorConfig,
    LineTracker,
    acquire,
    find_segments,
    hypothesis_covariance,
    hypothesis_tracker,
    judge_hypothesis,
    predicted_corners,
    prepare_frame,
    rank_hypotheses,
    searches_next_level,
    tracked_hypotheses,
)
from vision.lines import ImageLine
from vision.uncertainty import apply_pose_error

CONDITIONS = {
    "clear": {},
    "haze": {"render": RENDER_PRESETS["haze"]},
    "low-sun": {"render": RENDER_PRESETS["low-sun"]},
    "crosswind": {"approach": {"crosswind_mps": 10.0}},
}
BANDS = ((0, 1000), (1000, 2000), (2000, 3000), (3000, 4500))


def _corner_errors(lines, truth) -> np.ndarray:
    c = truth.corners_ideal
    threshold = [] if lines.threshold is None else [np.abs(lines.threshold.distance(c[:2]))]
    return np.concatenate([np.abs(lines.left.distance(c[[0]])), np.abs(lines.right.distance(c[[1]])),
                           *threshold])


def _normalized(lines, truth) -> list[float]:
    out = []
    for name, line in lines.items():
        point, s_angle, s_offset = line.local_uncertainty()
        true = getattr(truth.lines, name)
        out += [true.distance(point[None])[0] / s_offset,
                ((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2) / s_angle]
    return out


def robust_variance(z: np.ndarray) -> float:
    """The square of the normalized MAD: the variance of the bulk, which a few gross errors (a
    line on the wrong feature) do not set."""
    return float((1.4826 * np.median(np.abs(z - np.median(z)))) ** 2)


def _distance(sim: Simulation, frame) -> float:
    return float(frame.position_w[1] - sim.runway.half_length)


def _acquired(det, truth) -> str:
    """An acquisition's verdict: right when every corner error is under 2 px."""
    if not det.found:
        return "none"
    return "right" if np.max(_corner_errors(det.lines, truth)) < 2.0 else "wrong"


def _acquisition_frame(f, every: int, d: float) -> bool:
    """Whether frame ``f`` (``d`` m out, in view) is one acquisition is judged on: closer than
    3 km, every ``2 every``-th frame."""
    return d < 3000 and f.index % (2 * every) == 0


def _filter_like_prior(f, d: float, rng: np.random.Generator):
    """Frame ``f``'s true pose (``d`` m out) moved by a draw from the covariance a converged
    filter might give (0.3 mrad, 0.3 m + 0.05 % of the range): ``(R_cw, position_w, cov)``."""
    cov = np.diag([0.3e-3**2] * 3 + [(0.3 + 5e-4 * d) ** 2] * 3)
    R, p = apply_pose_error(f.R_cw, f.position_w, rng.multivariate_normal(np.zeros(6), cov))
    return R, p, cov


def tracked_frames(name: str, seeds: int | range, every: int, config: DetectorConfig | None = None,
                   camera: tuple[int, int] | None = None):
    """The ``accuracy`` command's frames of condition ``name``, each tracked from a filter-like
    prior (:func:`_filter_like_prior`, seeded per seed) with ``config`` (None: the default), of
    seeds ``0 .. seeds - 1`` (or those of a range), at the default camera's resolution or
    ``camera`` (width, height): ``(simulation, frame, truth, metres out, range band, image,
    detection)``."""
    size = {} if camera is None else {"camera": {"width": camera[0], "height": camera[1]}}
    for seed in (range(seeds) if isinstance(seeds, int) else seeds):
        sim = simulate(Scenario(seed=seed).replace(**CONDITIONS[name], **size))
        tracker = LineTracker(sim.camera, sim.runway, config)
        rng = np.random.default_rng([seed, 17])
        for f in sim.frames[::every]:
            truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
            d = _distance(sim, f)
            band = next((b for b in BANDS if b[0] <= d < b[1]), None)
            if not truth.in_view or band is None:
                continue
            img = sim.image(f)
            yield sim, f, truth, d, band, img, tracker.track(img, *_filter_like_prior(f, d, rng))


def found_detections(seeds: int | range, every: int, config: DetectorConfig | None = None,
                     camera: tuple[int, int] | None = None):
    """:func:`tracked_frames` of every condition where lines were found: ``(condition, range
    band, a tracker of the simulation with ``config`` (for its ``scatter_line``), truth,
    detection)``."""
    for name in CONDITIONS:
        tracker, owner = None, None
        for sim, _f, truth, _d, band, _img, det in tracked_frames(name, seeds, every, config,
                                                                  camera):
            if not det.found:
                continue
            if owner is not sim:
                tracker, owner = LineTracker(sim.camera, sim.runway, config), sim
            yield name, band, tracker, truth, det


def run_condition(name: str, seeds: int, every: int, config: DetectorConfig | None = None
                  ) -> dict:
    tracked: dict[tuple[int, int], list] = {b: [] for b in BANDS}
    acq = {"right": 0, "wrong": 0, "none": 0}
    acq_bands = {b: {"right": 0, "wrong": 0, "none": 0} for b in BANDS[:3]}
    for sim, f, truth, d, band, img, det in tracked_frames(name, seeds, every, config):
        tracked[band].append(None if not det.found else
                             (_corner_errors(det.lines, truth), _normalized(det.lines, truth)))
        if _acquisition_frame(f, every, d):
            key = _acquired(acquire(img, sim.camera, sim.runway, config), truth)
            acq[key] += 1
            acq_bands[band][key] += 1
    return {"tracked": tracked, "acquisition": acq, "acquisition_bands": acq_bands}


def _acquisition_frames(seeds: int, every: int, camera: tuple[int, int] | None = None):
    """The frames acquisition is judged on (:func:`_acquisition_frame`), condition by condition
    and seed by seed, at the default camera's resolution or ``camera`` (width, height):
    ``(condition, simulation, frame, truth, metres out)``."""
    size = {} if camera is None else {"camera": {"width": camera[0], "height": camera[1]}}
    for name in CONDITIONS:
        for seed in range(seeds):
            sim = simulate(Scenario(seed=seed).replace(**CONDITIONS[name], **size))
            for f in sim.frames[::every]:
                truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
                d = _distance(sim, f)
                if truth.in_view and _acquisition_frame(f, every, d):
                    yield name, sim, f, truth, d


def acquisition(seeds: int, every: int, method: str, max_segments: int, max_hypotheses: int,
                early_stop: bool = True, camera: tuple[int, int] | None = None) -> str:
    """Acquisition alone (the ``accuracy`` command's frames and verdicts) with these settings;
    without ``early_stop`` every ranked hypothesis is tracked (no conclusive runway ends the
    search); ``camera`` (width, height) renders the frames at another resolution."""
    prior = None if early_stop else ApproachPrior(conclusive_match=0.0, conclusive_alike=0.0)
    rows = [f"segments {method}, {max_segments} longest, {max_hypotheses} hypotheses tracked"
            f"{'' if early_stop else ', all of them'}"
            f"{'' if camera is None else f', {camera[0]}x{camera[1]}'}", "",
            "| condition | range m | frames | right | wrong | none |", "|---|---|---|---|---|---|"]
    elapsed, count = 0.0, 0
    verdicts = {(name, b): {"right": 0, "wrong": 0, "none": 0} for name in CONDITIONS
                for b in BANDS[:3]}
    for name, sim, f, truth, d in _acquisition_frames(seeds, every, camera):
        img = sim.image(f)
        t0 = time.perf_counter()
        a = acquire(img, sim.camera, sim.runway, prior=prior, method=method,
                    max_segments=max_segments, max_hypotheses=max_hypotheses)
        elapsed, count = elapsed + time.perf_counter() - t0, count + 1
        verdicts[name, next(b for b in BANDS if b[0] <= d < b[1])][_acquired(a, truth)] += 1
    for (name, band), a in verdicts.items():
        rows.append(f"| {name} | {band[0]}–{band[1]} | {sum(a.values())} | {a['right']} | "
                    f"{a['wrong']} | {a['none']} |")
    rows += ["", f"{1e3 * elapsed / max(count, 1):.1f} ms a frame (mean of {count})"]
    return "\n".join(rows)


#: a hypothesis whose corners all lie this close to the true ones (px) is the runway's own
NEAR_TRUTH_PX = 4.0


def _near_truth(ranked, camera, runway, corners: np.ndarray) -> int | None:
    """The rank of ``ranked``'s first hypothesis within :data:`NEAR_TRUTH_PX` of the true
    undistorted ``corners`` (None: none is)."""
    for k in range(len(ranked)):
        c, _ = predicted_corners(camera, runway, ranked.R_cw[k], ranked.position_w[k], None)
        if np.max(np.abs(c - corners)) < NEAR_TRUTH_PX:
            return k
    return None


def _verdict_text(verdict, conclusive_only: bool) -> str:
    if verdict.rejected is not None:
        return verdict.rejected
    if verdict.conclusive:
        return "conclusive"
    return "not conclusive" + (" (only a conclusive one counts here)" if conclusive_only else "")


def _level_story(sim, truth, img, frame, level: int, searched: bool, max_hypotheses: int
                 ) -> tuple[str, int]:
    """What ridge ``level`` (:data:`vision.detect.RIDGE_LEVELS`) has of the runway on a missed
    frame: its segments, whether both true edges are among them (and among the longest, which
    are paired), the first hypothesis near the truth, where it stands in the order acquisition
    tracks them and how it is judged (``frame``: :func:`vision.detect.prepare_frame`'s).
    Returns the text and the level's segment count."""
    lvl, prior = RIDGE_LEVELS[level], ApproachPrior()
    corners = truth.corners_ideal
    segments = find_segments(img, sim.camera, "ridge", sigmas=lvl.sigmas, along_px=lvl.along_px,
                             angle_step=lvl.angle_step)
    longest = sorted(segments, key=lambda seg: -seg.length)[:MAX_SEGMENTS]
    edges = ("among the longest" if _edges_among(longest, corners) else
             "among them" if _edges_among(segments, corners) else "not among them")
    text = f"{len(segments)} segments, edges {edges}" + ("" if searched else " (not searched)")
    ranked = rank_hypotheses(img, sim.camera, sim.runway, prior, level=lvl)
    k = None if ranked.reason is not None else _near_truth(ranked, sim.camera, sim.runway,
                                                           corners)
    if k is None:
        return text + "; no hypothesis near the truth", len(segments)
    order = list(tracked_hypotheses(ranked, max_hypotheses, conclusive_only=level > 0))
    where = (f"tracked as no. {order.index(k) + 1}" if k in order else "not worth a track")
    verdict = judge_hypothesis(ranked.R_cw[k], ranked.position_w[k], frame, sim.camera,
                               sim.runway, prior)
    return (text + f"; rank {k + 1} near the truth, {where}: {_verdict_text(verdict, level > 0)}",
            len(segments))


def misses(seeds: int, every: int, max_hypotheses: int = 5) -> str:
    """The ``misses`` command: acquisition's frames closer than 3 km that it misses (none or
    wrong), and why, level by level (:func:`_level_story`), with the true pose judged as a
    hypothesis would be."""
    rows = ["| condition | seed | frame | m out | acquired | the true pose judged | "
            + " | ".join(f"level {k + 1}" for k in range(len(RIDGE_LEVELS))) + " |",
            "|---" * (6 + len(RIDGE_LEVELS)) + "|"]
    truth_passes = missed = 0
    for name, sim, f, truth, d in _acquisition_frames(seeds, every):
        img = sim.image(f)
        found = _acquired(acquire(img, sim.camera, sim.runway), truth)
        if found == "right":
            continue
        missed += 1
        frame = prepare_frame(img, sim.camera, sim.runway)
        oracle = judge_hypothesis(f.R_cw, f.position_w, frame, sim.camera, sim.runway,
                                  ApproachPrior())
        truth_passes += oracle.rejected is None
        cells, searched = [], True
        for level in range(len(RIDGE_LEVELS)):
            text, count = _level_story(sim, truth, img, frame, level, searched, max_hypotheses)
            cells.append(text)
            searched = searched and searches_next_level(level, count)
        rows.append(f"| {name} | {sim.scenario.seed} | {f.index} | {d:.0f} | {found} | "
                    f"{_verdict_text(oracle, False)} | " + " | ".join(cells) + " |")
    rows += ["", f"{missed} frames missed; the true pose passes every check on {truth_passes}"]
    return "\n".join(rows)


def _edges_among(segments, corners: np.ndarray) -> bool:
    """Whether both true edges (undistorted corners (4, 2)) have a segment within 1.5 px."""
    def found(a, b) -> bool:
        edge = ImageLine.through(corners[a], corners[b])
        return any(max(abs(edge.distance(s.a[None])[0]), abs(edge.distance(s.b[None])[0])) < 1.5
                   for s in segments)
    return found(0, 3) and found(1, 2)


def ranking(seeds: int, every: int, depth: int = 20) -> str:
    """Where acquisition's ranking puts the runway (the ``accuracy`` command's acquisition
    frames): of the first ``depth`` hypotheses, each tracked as acquisition tracks them and
    judged like it, the first right one's rank, with :func:`rank_hypotheses`'s weights and
    with the previous ones (the threshold's overhang at full weight, the centreline's at 5
    DN); and at 1-3 km, the frames whose two edges are among the ``MAX_SEGMENTS`` longest ridge segments
    with gaps of 3 and of 6 px bridged."""
    from vision.detect.acquisition import RANK_CENTRELINE_DN, RANK_OVERHANG_FLOOR

    weights = {f"now (centreline {RANK_CENTRELINE_DN:g} DN, overhang floor "
               f"{RANK_OVERHANG_FLOOR:g})": {},
               "before (centreline 5 DN, overhang floor 0.05)": {"centreline_dn": 5.0,
                                                                 "overhang_floor": 0.05}}
    first = {k: [] for k in weights}
    edges, far = {3: 0, 6: 0}, 0
    tracker = None
    for _, sim, f, truth, d in _acquisition_frames(seeds, every):
        if tracker is None or tracker.camera is not sim.camera:
            tracker = hypothesis_tracker(sim.camera, sim.runway)
        img = sim.image(f)
        for label, w in weights.items():
            ranked = rank_hypotheses(img, sim.camera, sim.runway, **w)
            rank = None
            for k in range(min(depth, len(ranked))):
                R_cw, p = ranked.R_cw[k], ranked.position_w[k]
                det = tracker.track(img, R_cw, p,
                                    hypothesis_covariance(sim.camera, sim.runway, R_cw, p))
                if _acquired(det, truth) == "right":
                    rank = k
                    break
            first[label].append(rank)
        if 1000 <= d < 3000:
            far += 1
            for gap in edges:
                segments = sorted(find_segments(img, sim.camera, max_gap_px=gap),
                                  key=lambda s: -s.length)[:MAX_SEGMENTS]
                edges[gap] += _edges_among(segments, truth.corners_ideal)
    n = len(next(iter(first.values())))
    rows = [f"| ranking ({n} frames) | first | among 3 | among 5 | among {depth} |",
            "|---|---|---|---|---|"]
    for label, ranks in first.items():
        r = np.array([depth if k is None else k for k in ranks])
        rows.append(f"| {label} | {np.sum(r == 0)} | {np.sum(r < 3)} | {np.sum(r < 5)} | "
                    f"{np.sum(r < depth)} |")
    rows += ["", f"1-3 km, {far} frames: both edges among the {MAX_SEGMENTS} longest segments with gaps of "
             f"3 px {edges[3]}, of 6 px {edges[6]}"]
    return "\n".join(rows)


def stripes(seeds: int, every: int, depth: int = 10) -> str:
    """How the threshold stripes of acquisition's tracked hypotheses match the Annex 14 pattern
    (the ``accuracy`` command's acquisition frames; the first ``depth`` hypotheses of each
    frame tracked as acquisition tracks them, those with edges too short skipped): the right
    ones' against the others', where the stripes are wide enough to match, and how many of
    each :attr:`ApproachPrior.min_match` refuses (``vision.detect.acquisition``)."""
    from vision.detect import ApproachPrior
    from vision.detect.acquisition import MIN_EDGE_SHARE, _threshold_pattern_match
    from vision.errors import VisionError
    from vision.pose import solve_pose

    matches = {"right": [], "other": []}
    for _, sim, f, truth, _ in _acquisition_frames(seeds, every):
        img, blurred, tracker = prepare_frame(sim.image(f), sim.camera, sim.runway)
        ranked = rank_hypotheses(img, sim.camera, sim.runway)
        for k in range(min(depth, len(ranked))):
            if ranked.edge_share[k] < MIN_EDGE_SHARE:
                continue
            R_cw, p = ranked.R_cw[k], ranked.position_w[k]
            det = tracker.track(img, R_cw, p, hypothesis_covariance(sim.camera, sim.runway, R_cw, p),
                                prepared=img)
            if not det.found:
                continue
            try:
                pose = solve_pose(det.lines, sim.camera.ideal, sim.runway)
            except VisionError:
                continue
            match = _threshold_pattern_match(blurred, sim.camera, sim.runway, pose)
            if np.isfinite(match):
                matches["right" if _acquired(det, truth) == "right" else "other"].append(match)
    limit = ApproachPrior().min_match
    rows = ["| tracked hypotheses with stripes to match | count | min | 1 % | 50 % | 99 % | max | "
            f"refused (< {limit:g}) |", "|---|---|---|---|---|---|---|---|"]
    for label, values in matches.items():
        v = np.array(values)
        q = np.percentile(v, [1, 50, 99]) if len(v) else [np.nan] * 3
        rows.append(f"| {label} | {len(v)} | {v.min():.2f} | {q[0]:.2f} | {q[1]:.2f} | "
                    f"{q[2]:.2f} | {v.max():.2f} | {int(np.sum(v < limit))} |")
    return "\n".join(rows)


class _Jpeg:
    """A frame as a log holds it: JPEG bytes, decoded on demand."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def gray(self) -> np.ndarray:
        import cv2

        return cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_GRAYSCALE)


def _approach_prior(acquisition_range_m: float):
    """The acquisition envelope out to ``acquisition_range_m`` (0: the detector's own)."""
    from tools import process

    if acquisition_range_m <= 0:
        return None
    return process.ProcessConfig(acquisition_range_m=acquisition_range_m).approach_prior


def _first_pass_lines(seed: int, track_back: bool, acquisition_range_m: float,
                      render: dict | None = None):
    """The first pass over a default approach's JPEG frames (its ``[render]`` keys replaced by
    ``render``): the simulation, each frame's ``(lines, reason, quality)``, the detector and
    the seconds it took."""
    import cv2

    from tools import process

    sim = simulate(Scenario(seed=seed).replace(render=render or {}))
    quality = [cv2.IMWRITE_JPEG_QUALITY, sim.scenario.render.jpeg_quality]
    images = [_Jpeg(cv2.imencode(".jpg", sim.image(f), quality)[1].tobytes()) for f in sim.frames]
    stamps = np.array([f.stamp for f in sim.frames])
    detector = process.FrameDetector(sim.camera, sim.runway, process.DetectorConfig(),
                                     keep_locks=track_back,
                                     rotations=CameraRotations(sim.imu.t, sim.imu.gyro, sim.R_cb),
                                     prior=_approach_prior(acquisition_range_m))
    t0 = time.perf_counter()
    out = [detector(image, float(t)) for image, t in zip(images, stamps, strict=True)]
    if track_back:
        out = detector.track_back(images, stamps, out)
    return sim, out, detector, time.perf_counter() - t0


def first_pass(seed: int, track_back: bool, acquisition_range_m: float,
               render: str | None = None) -> str:
    """The first detection pass over a default approach's JPEG frames, against the truth,
    acquiring out to ``acquisition_range_m`` (0: as far as the detector does), rendered with
    the ``render`` preset (None: the default's keys)."""
    sim, out, detector, elapsed = _first_pass_lines(
        seed, track_back, acquisition_range_m, None if render is None else RENDER_PRESETS[render])
    errors, farthest, back = [], 0.0, 0
    for f, (lines, reason, _) in zip(sim.frames, out, strict=True):
        if lines is None:
            continue
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        errors.append(float(np.max(_corner_errors(lines, truth))))
        farthest = max(farthest, _distance(sim, f))
        back += reason.startswith("found (tracked back")
    e = np.array(errors)
    return "\n".join([
        f"| seed {seed}{', track_back' if track_back else ''}"
        f"{'' if render is None else ', render ' + render}, acquisition to "
        f"{acquisition_range_m:.0f} m (0: the detector's reach) | value |", "|---|---|",
        f"| frames | {len(out)} |", f"| frames with lines | {len(e)} |",
        f"| of them tracked back from a later lock | {back} |",
        f"| acquisition tries | {detector.acquisitions} |",
        f"| lines more than 2 px off | {int(np.sum(e > 2.0))} |",
        f"| 95th percentile of the corner distance px | {np.percentile(e, 95):.2f} |",
        f"| farthest frame with lines m | {farthest:.0f} |",
        f"| time s | {elapsed:.1f} |"])


def _outward_offsets(lines, truth, names: tuple[str, ...] = ("left", "right", "threshold")
                     ) -> list[float]:
    """Each line's offset from the true one at its decoupling point (px), positive away from
    the runway (``names`` of left, right, threshold)."""
    inside = {"left": 1, "right": 0, "threshold": 3}
    out = []
    for name in names:
        k = inside[name]
        line, true = getattr(lines, name), getattr(truth.lines, name)
        point, _, _ = line.local_uncertainty()
        outward = -np.sign(true.distance(truth.corners_ideal[[k]])[0])
        out.append(float(outward * true.distance(point[None])[0]))
    return out


def fix_bias(seed: int, acquisition_range_m: float, stopway_m: float | None = None) -> str:
    """The first pass's lines (as :func:`first_pass`) solved for the camera's position with the
    true attitude (eqs. 19-21, what the paper's design measures): by range band, the mean error
    and its spread, the mean along-track error as a share of the range, and the lines' mean
    outward offsets (the threshold's sets the along-track position, the edges' the rest).
    ``stopway_m`` replaces the scenario's paved stopway before the threshold (0: none, and none
    of its chevrons)."""
    from vision.pose import solve_position

    render = {} if stopway_m is None else {"stopway_m": stopway_m}
    sim, out, _, _ = _first_pass_lines(seed, False, acquisition_range_m, render)
    rows = []
    for f, (lines, _, _) in zip(sim.frames, out, strict=True):
        if lines is not None and lines.has_triangle:
            p = solve_position(lines, sim.camera.ideal, sim.runway, f.R_cw)
            truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
            rows.append((_distance(sim, f), *(np.asarray(p) - f.position_w),
                         *_outward_offsets(lines, truth)))
    r = np.array(rows).reshape(-1, 7)
    table = [f"| range m (seed {seed}) | frames | mean error cross / along / height m | "
             "sd m | along / range | outward offset left / right / threshold px |",
             "|---|---|---|---|---|---|"]
    for lo, hi in ((0, 500), (500, 1000), (1000, 1500), (1500, 2000), (2000, 2300), (2300, 3000)):
        m = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if m.any():
            mean, sd = r[m, 1:4].mean(axis=0), r[m, 1:4].std(axis=0)
            off = r[m, 4:].mean(axis=0)
            table.append(f"| {lo}–{hi} | {int(m.sum())} | {mean[0]:+.2f} / {mean[1]:+.2f} / "
                         f"{-mean[2]:+.2f} | {sd[0]:.2f} / {sd[1]:.2f} / {sd[2]:.2f} | "
                         f"{100 * mean[1] / r[m, 0].mean():+.2f} % | {off[0]:+.3f} / "
                         f"{off[1]:+.3f} / {off[2]:+.3f} |")
    return "\n".join(table)


def _edge_offsets(sim: Simulation, frame, corners: np.ndarray) -> np.ndarray:
    """Distances (px) of undistorted corners (4, 2) from the true edges at their ends."""
    truth = frame_truth(sim.camera, sim.runway, frame.R_cw, frame.position_w)
    return np.abs(np.concatenate([truth.lines.left.distance(corners[[0, 3]]),
                                  truth.lines.right.distance(corners[[1, 2]])]))


def lock(seed: int, frames: int, contrast_offset: tuple[float, float] = (0.4, 0.0),
         contrast_end: tuple[float, float] = (0.55, 0.0)) -> str:
    """The first pass's first lock on a default approach's JPEG frames, with and without the
    gyro's rotations, the detector as configured by default and with the fading-line term
    (:class:`DetectorConfig` ``contrast_*``, which moves the lock's start): the largest
    distance of the predicted edges' ends from the true edges, and of the true threshold
    corners from the fitted edges, over the frames after it."""
    import copy

    import cv2

    from tools import process

    sim = simulate(Scenario(seed=seed))
    quality = [cv2.IMWRITE_JPEG_QUALITY, sim.scenario.render.jpeg_quality]
    rows = [f"| seed {seed}, {frames} frames after the lock | lock m | predicted edges px, max "
            "(median) | fitted edges px, max (median) |", "|---|---|---|---|"]
    gyro = CameraRotations(sim.imu.t, sim.imu.gyro, sim.R_cb)
    fading = process.DetectorConfig(contrast_offset_px=tuple(contrast_offset),
                                    contrast_end_px=tuple(contrast_end))
    for label, rotations, config in (
            ("pose track alone", None, process.DetectorConfig()),
            ("gyro-aided", gyro, process.DetectorConfig()),
            ("pose track alone, fading-line term", None, fading),
            ("gyro-aided, fading-line term", gyro, fading)):
        detector = process.FrameDetector(sim.camera, sim.runway, config, rotations=rotations)
        predicted, fitted, at = [], [], None
        for f in sim.frames:
            if detector.track is not None:
                ahead = copy.deepcopy(detector.track)
                detector.predict(ahead, float(f.stamp))
                corners, _ = predicted_corners(sim.camera, sim.runway, ahead.R_cw,
                                               ahead.position_w, None)
                predicted.append(_edge_offsets(sim, f, corners).max())
            image = _Jpeg(cv2.imencode(".jpg", sim.image(f), quality)[1].tobytes())
            lines, _, _ = detector(image, float(f.stamp))
            if predicted and lines is not None:
                truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
                fitted.append(float(np.max(_corner_errors(lines, truth)[:2])))
            if at is None and detector.track is not None:
                at = _distance(sim, f)
            if len(predicted) >= frames:
                break
        p, e = np.array(predicted), np.array(fitted)
        rows.append(f"| {label} | {at:.0f} | {p.max():.2f} ({np.median(p):.2f}) | "
                    f"{e.max():.2f} ({np.median(e):.2f}) |")
    return "\n".join(rows)


def accuracy(seeds: int, every: int, config: DetectorConfig | None = None) -> str:
    """The ``accuracy`` command's tables, detecting with ``config`` (None: the default)."""
    rows = ["| condition | range m | lines found | error median px | p95 px | var z offset | "
            "var z angle | robust var z offset / angle | % beyond 5 σ offset / angle |",
            "|---|---|---|---|---|---|---|---|---|"]
    acq_rows = ["| condition | frames < 3 km | right | wrong | none |", "|---|---|---|---|---|"]
    band_rows = ["| condition | range m | frames | right | wrong | none |", "|---|---|---|---|---|---|"]
    for name in CONDITIONS:
        res = run_condition(name, seeds, every, config)
        for band, items in res["tracked"].items():
            ok = [i for i in items if i is not None]
            if not items:
                continue
            if ok:
                e = np.concatenate([i[0] for i in ok])
                z = np.concatenate([i[1] for i in ok])
                z_offset, z_angle = z[0::2], z[1::2]
                cells = (f"{np.median(e):.2f} | {np.percentile(e, 95):.2f} | {np.var(z_offset):.2f} | "
                         f"{np.var(z_angle):.2f} | {robust_variance(z_offset):.2f} / "
                         f"{robust_variance(z_angle):.2f} | {100 * np.mean(np.abs(z_offset) > 5):.1f} / "
                         f"{100 * np.mean(np.abs(z_angle) > 5):.1f}")
            else:
                cells = "— | — | — | — | — | —"
            rows.append(f"| {name} | {band[0]}–{band[1]} | {len(ok)}/{len(items)} | {cells} |")
        a = res["acquisition"]
        n = sum(a.values())
        acq_rows.append(f"| {name} | {n} | {a['right']} ({100 * a['right'] / max(n, 1):.0f} %) | "
                        f"{a['wrong']} | {a['none']} |")
        for band, a in res["acquisition_bands"].items():
            band_rows.append(f"| {name} | {band[0]}–{band[1]} | {sum(a.values())} | {a['right']} | "
                             f"{a['wrong']} | {a['none']} |")
    return "\n".join(["Tracking from a filter-like prediction", "", *rows, "",
                      "Acquisition with no prior", "", *acq_rows, "", "Acquisition by range", "",
                      *band_rows])


def _line_errors(tracker: LineTracker, fit, line: ImageLine, true: ImageLine) -> tuple:
    """One fitted line against the truth: the offset (px) and angle (rad) errors at the point
    where they decouple, their stated σ, and their σ from the points' scatter alone
    (:meth:`vision.detect.LineTracker.scatter_line`; the floors add to it at the same point)."""
    point, sa_scatter, so_scatter = tracker.scatter_line(fit).local_uncertainty()
    _, sa, so = line.local_uncertainty()
    angle = (line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2
    return float(true.distance(point[None])[0]), float(angle), so, sa, so_scatter, sa_scatter


def covariance(seeds: int, every: int, config: DetectorConfig | None = None) -> str:
    """The ``covariance`` command: the accuracy command's tracked lines by condition, range
    band, line kind and the flank its points came from: RMS error against the stated σ and the
    σ of the points' scatter alone, and E[z²] of each."""
    cells: dict[tuple, list] = {}
    for name, band, tracker, truth, det in found_detections(seeds, every, config):
        for line_name, fit in det.fits.items():
            line = getattr(det.lines, line_name)
            if line is None:
                continue
            kind = "threshold" if line_name == "threshold" else "edges"
            cells.setdefault((name, band, kind, fit.flank), []).append(
                _line_errors(tracker, fit, line, getattr(truth.lines, line_name)))
    rows = ["| condition | range m | lines | flank | n | offset: RMS error px | stated σ | "
            "scatter σ | E[z²] stated / scatter | angle: RMS error mrad | stated σ | scatter σ | "
            "E[z²] stated / scatter |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    order = list(CONDITIONS)
    for (name, band, kind, flank), records in sorted(
            cells.items(), key=lambda c: (order.index(c[0][0]), *c[0][1:])):
        e_off, e_ang, so, sa, so_s, sa_s = np.array(records).T
        rows.append(
            f"| {name} | {band[0]}–{band[1]} | {kind} | {flank} | {len(records)} | "
            f"{np.sqrt(np.mean(e_off**2)):.3f} | {np.median(so):.3f} | {np.median(so_s):.3f} | "
            f"{np.mean((e_off / so) ** 2):.2f} / {np.mean((e_off / so_s) ** 2):.2f} | "
            f"{1e3 * np.sqrt(np.mean(e_ang**2)):.1f} | {1e3 * np.median(sa):.1f} | "
            f"{1e3 * np.median(sa_s):.1f} | {np.mean((e_ang / sa) ** 2):.2f} / "
            f"{np.mean((e_ang / sa_s) ** 2):.2f} |")
    return "\n".join(rows)


def bias(seed: int) -> str:
    sim = simulate(Scenario(seed=seed).replace(approach={"start_distance_m": 1500.0}))
    tracker = LineTracker(sim.camera, sim.runway)
    errors: dict[str, list[tuple[float, float]]] = {k: [] for k in ("left", "right", "threshold")}
    for f in sim.frames[::10]:
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        if not truth.in_view:
            continue
        det = tracker.track(sim.image(f), f.R_cw, f.position_w,
                            np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
        if not det.found:
            continue
        names = tuple(name for name in errors if getattr(det.lines, name) is not None)
        for name, e in zip(names, _outward_offsets(det.lines, truth, names), strict=True):
            _, _, s_offset = getattr(det.lines, name).local_uncertainty()
            errors[name].append((e, e / s_offset))
    rows = [f"| line (seed {seed}, 1.5 km approach, every 10th frame) | frames | outward bias px | "
            "σ px | mean z | σ z |", "|---|---|---|---|---|---|"]
    for name, items in errors.items():
        a = np.array(items)
        rows.append(f"| {name} | {len(a)} | {a[:, 0].mean():+.3f} | {a[:, 0].std():.3f} | "
                    f"{a[:, 1].mean():+.2f} | {a[:, 1].std():.2f} |")
    return "\n".join(rows)


def bars(margins: tuple[float, ...]) -> str:
    """The threshold's stripe model on ideal blurred bars (:mod:`tools.sim.bars`): the
    boundary's mean error (px, + outward) by bar length and blur, for each
    ``threshold_width_margin``."""
    from tools.sim.bars import bar_boundary_errors

    lengths = (0.8, 1.0, 1.3, 1.5, 1.8, 2.3, 3.0, 4.6)
    rows = ["| margin | blur σ px | " + " | ".join(f"bar {v:g} px" for v in lengths) + " |",
            "|---|---|" + "---|" * len(lengths)]
    for margin in margins:
        config = DetectorConfig(threshold_width_margin=margin)
        for blur in (0.7, 0.9, 1.1):
            rows.append(f"| {margin:g} | {blur:g} | " + " | ".join(
                f"{bar_boundary_errors(config, v, blur).mean():+.3f}" for v in lengths) + " |")
    return "\n".join(rows)


def edge_stripes(noises: tuple[float, ...]) -> str:
    """An edge's stripe model on ideal blurred profiles (:mod:`tools.sim.bars`): the boundary
    points' mean and median error (px, + outward) and their share more than 1 px off, by the
    side stripe's width in the image, the blur and the noise (DN)."""
    from tools.sim.bars import edge_stripe_boundary_errors

    widths = (0.2, 0.3, 0.4, 0.6, 0.9)
    rows = ["| noise DN | blur σ px | " + " | ".join(f"stripe {v:g} px" for v in widths) + " |",
            "|---|---|" + "---|" * len(widths)]
    config = DetectorConfig()
    for noise in noises:
        for blur in (0.5, 0.7, 0.9):
            cells = []
            for width in widths:
                e = edge_stripe_boundary_errors(config, width, blur, noise)
                cells.append(f"{np.mean(e):+.3f} / {np.median(e):+.3f} / "
                             f"{100 * np.mean(np.abs(e) > 1.0):.0f} %")
            rows.append(f"| {noise:g} | {blur:g} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _range_bias_one(args: tuple[int, float]) -> list[tuple[float, ...]]:
    seed, margin = args
    sim = simulate(Scenario(seed=seed))
    tracker = LineTracker(sim.camera, sim.runway, DetectorConfig(threshold_width_margin=margin))
    out = []
    for f in sim.frames[::4]:
        d = _distance(sim, f)
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        if not (200.0 <= d < 2600.0 and truth.in_view):
            continue
        det = tracker.track(sim.image(f), f.R_cw, f.position_w,
                            np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
        if det.found and det.lines.threshold is not None:
            out.append((d, *_outward_offsets(det.lines, truth)))
    return out


def range_bias(seeds: int, margins: tuple[float, ...]) -> str:
    """The lines' outward errors by range (seeds ``0..seeds-1`` of the default approach, every
    4th frame tracked from the true pose, 200 m bands): the threshold's mean and spread, and
    the two edges' sum (the runway's apparent width), for each ``threshold_width_margin``."""
    from concurrent.futures import ProcessPoolExecutor

    bands = list(range(200, 2600, 200))
    rows = ["| margin | " + " | ".join(f"{b}-{b + 200} m" for b in bands) + " |",
            "|---|" + "---|" * len(bands)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        for margin in margins:
            r = np.array([row for rows in pool.map(_range_bias_one,
                                                   [(s, margin) for s in range(seeds)])
                          for row in rows])
            cells = []
            for b in bands:
                m = (r[:, 0] >= b) & (r[:, 0] < b + 200)
                cells.append(f"{r[m, 3].mean():+.2f} ± {r[m, 3].std():.2f}, edges "
                             f"{(r[m, 1] + r[m, 2]).mean():+.2f}" if m.any() else "—")
            rows.append(f"| {margin:g} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def edge_flanks(seeds: int, every: int, conditions: tuple[str, ...] = ("clear", "haze")) -> str:
    """Where the tracked edges come from (:attr:`vision.detect.LineFit.flank`), by condition
    and range, and each flank's outward error (px): the ``accuracy`` command's frames and
    filter-like prior; the edges' median gradient (DN per px) beside them."""
    rows = ["| condition | range m | edges | median gradient DN/px | flank: edges, outward "
            "mean ± sd px |", "|---|---|---|---|---|"]
    for name in conditions:
        found: dict[tuple[int, int], list] = {b: [] for b in BANDS[:3]}
        for _, _, truth, _, band, _, det in tracked_frames(name, seeds, every):
            if det.found and band in found:
                outward = _outward_offsets(det.lines, truth, ("left", "right"))
                found[band] += [(det.fits[side].flank, e, det.fits[side].contrast)
                                for side, e in zip(("left", "right"), outward, strict=True)]
        for band, items in found.items():
            cells = []
            for flank in ("outer", "inner", "either"):
                e = np.array([x[1] for x in items if x[0] == flank])
                if len(e):
                    cells.append(f"{flank} {len(e)}, {e.mean():+.2f} ± {e.std():.2f}")
            gradient = np.median([x[2] for x in items]) if items else np.nan
            rows.append(f"| {name} | {band[0]}–{band[1]} | {len(items)} | {gradient:.1f} | "
                        + "; ".join(cells) + " |")
    return "\n".join(rows)


def edge_thirds(seed: int, near: float, far: float) -> str:
    """The edges' inlier points' mean outward offset from the true edge over the near, middle
    and far thirds of each edge (from its threshold corner), tracked from the true pose, every
    6th frame between ``near`` and ``far`` metres out: a tilt of the fitted edges shows as
    thirds of different sign or size."""
    sim = simulate(Scenario(seed=seed))
    tracker = LineTracker(sim.camera, sim.runway)
    thirds: dict[str, list[list[float]]] = {"left": [], "right": []}
    for f in sim.frames[::6]:
        if not near <= _distance(sim, f) < far:
            continue
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        det = tracker.track(sim.image(f), f.R_cw, f.position_w,
                            np.diag([0.3e-3**2] * 3 + [1.0] * 3))
        if not truth.in_view or not det.found:
            continue
        c = truth.corners_ideal
        for name, (a, b, other) in (("left", (0, 3, 1)), ("right", (1, 2, 0))):
            fit, true = det.fits[name], getattr(truth.lines, name)
            points = fit.points[fit.inliers]
            outward = -np.sign(true.distance(c[[other]])[0])
            along = (points - c[a]) @ (c[b] - c[a]) / np.sum((c[b] - c[a]) ** 2)
            offset = outward * true.distance(points)
            thirds[name].append([float(np.mean(offset[(along >= k / 3) & (along < (k + 1) / 3)]))
                                 if np.any((along >= k / 3) & (along < (k + 1) / 3)) else np.nan
                                 for k in range(3)])
    rows = [f"| edge (seed {seed}, {near:.0f}-{far:.0f} m, every 6th frame) | frames | near third px "
            "| middle third px | far third px |", "|---|---|---|---|---|"]
    for name, values in thirds.items():
        m = np.nanmean(np.array(values), axis=0) if values else np.full(3, np.nan)
        rows.append(f"| {name} | {len(values)} | {m[0]:+.3f} | {m[1]:+.3f} | {m[2]:+.3f} |")
    return "\n".join(rows)


def _prior_drawn_lines(sim: Simulation, seed: int) -> list:
    """Each frame's lines tracked from a filter-like prior drawn afresh for it (None where
    none were found, or out of the bands)."""
    tracker = LineTracker(sim.camera, sim.runway)
    rng = np.random.default_rng([seed, 23])
    out = []
    for f in sim.frames:
        d = _distance(sim, f)
        if not frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w).in_view \
                or d >= BANDS[-1][0]:
            out.append(None)
            continue
        cov = np.diag([0.3e-3**2] * 3 + [(0.3 + 5e-4 * d) ** 2] * 3)
        R, p = apply_pose_error(f.R_cw, f.position_w, rng.multivariate_normal(np.zeros(6), cov))
        det = tracker.track(sim.image(f), R, p, cov)
        out.append(det.lines if det.found else None)
    return out


def _pipeline_lines(sim: Simulation, process_config: str | None = None) -> list:
    """The lines ``runway-nav process`` finds in the simulation written as a log with JPEG
    images and no lines, with the config file ``process_config`` (None: the defaults, one pass
    guided by the running filter)."""
    from tools.process import load_config
    from tools.sim.log import process_simulation

    res = process_simulation(sim, load_config(process_config))
    if len(res.frames.lines) != len(sim.frames):
        raise RuntimeError(f"the log has {len(res.frames.lines)} frames, the simulation "
                           f"{len(sim.frames)}")
    return list(res.frames.lines)


def correlation(seed: int, render: str | None = None, pipeline: bool = False,
                process_config: str | None = None) -> str:
    """The ``correlation`` command: each frame's lines tracked from a prior drawn afresh, or
    (``pipeline``) the lines ``runway-nav process`` finds (with ``process_config``), the
    filter's prior guiding them."""
    scenario = Scenario(seed=seed)
    sim = simulate(scenario if render is None else scenario.replace(**CONDITIONS[render]))
    rate = sim.scenario.camera.rate_hz
    found = _pipeline_lines(sim, process_config) if pipeline else _prior_drawn_lines(sim, seed)
    rows = []  # per frame in the bands: distance, then (z angle, z offset) per line (NaN: none)
    for f, lines in zip(sim.frames, found, strict=True):
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        d = _distance(sim, f)
        if not truth.in_view or d >= BANDS[-1][0]:
            continue
        z = []
        for name in ("left", "right", "threshold"):
            line = getattr(lines, name) if lines is not None else None
            if line is None:
                z += [np.nan, np.nan]
                continue
            true = getattr(truth.lines, name)
            point, s_angle, s_offset = line.local_uncertainty()
            z += [((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2) / s_angle,
                  true.distance(point[None])[0] / s_offset]
        rows.append([d, *z])
    a = np.array(rows)
    lags_s = (1.0, 4.0, 8.0)
    where = ("" if render is None else f", {render}") + (", process's lines" if pipeline else "")
    out = [f"| range m (seed {seed}{where}, every frame, {rate:.0f} Hz) | component | frames | "
           "E[z²] | mean z | " + " | ".join(f"ρ {lag:g} s" for lag in lags_s) + " |",
           "|---|---|---|---|---|" + "---|" * len(lags_s)]
    names = ("left angle", "left offset", "right angle", "right offset", "threshold angle",
             "threshold offset")
    for lo, hi in BANDS[:-1]:
        sel = (a[:, 0] >= lo) & (a[:, 0] < hi)
        for k, name in enumerate(names):
            z = a[sel, 1 + k]
            ok = np.isfinite(z)
            if ok.sum() < 20:
                continue
            zc = np.where(ok, z, 0.0)
            power = float(np.mean(zc[ok] ** 2))
            rho = []
            for lag in lags_s:
                n = round(lag * rate)
                both = ok[:-n] & ok[n:]
                rho.append(np.mean(zc[:-n][both] * zc[n:][both]) / power if both.sum() > 10
                           else np.nan)
            out.append(f"| {lo}–{hi} | {name} | {ok.sum()} | {power:.2f} | {np.mean(zc[ok]):+.2f} | "
                       + " | ".join(f"{r:.2f}" for r in rho) + " |")
    return "\n".join(out)


def _best(fn, frames, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for f in frames:
            fn(f)
        best = min(best, (time.perf_counter() - t0) / len(frames))
    return best * 1e3


def speed(n_frames: int) -> str:
    import cv2

    sim = simulate(Scenario(seed=0))
    frames = [f for f in sim.frames if f.visible][:: max(1, sum(f.visible for f in sim.frames)
                                                          // n_frames)][:n_frames]
    images = {f.index: sim.image(f) for f in frames}
    near = [f for f in frames if _distance(sim, f) < 3000]
    tracker = LineTracker(sim.camera, sim.runway)
    lsd = cv2.createLineSegmentDetector()
    timings = {
        "render (tools.sim.render)": _best(lambda f: sim.image(f), frames, 1),
        "acquisition (vision.detect.acquire)": _best(
            lambda f: acquire(images[f.index], sim.camera, sim.runway), frames),
        f"acquisition, the {len(near)} of them closer than 3 km": _best(
            lambda f: acquire(images[f.index], sim.camera, sim.runway), near),
        "tracking (LineTracker.track)": _best(
            lambda f: tracker.track(images[f.index], f.R_cw, f.position_w,
                                    np.diag([0.3e-3**2] * 3 + [1.0] * 3)), frames),
        "acquisition's segments alone (ridge top-hat + HoughLinesP)": _best(
            lambda f: find_segments(images[f.index], sim.camera, "ridge"), frames),
        "the same with gaps of 3 px bridged (the previous setting)": _best(
            lambda f: find_segments(images[f.index], sim.camera, "ridge", max_gap_px=3), frames),
        "OpenCV LSD (createLineSegmentDetector().detect)": _best(
            lambda f: lsd.detect(images[f.index]), frames),
        "OpenCV Canny + HoughLinesP": _best(
            lambda f: cv2.HoughLinesP(cv2.Canny(images[f.index], 40, 120), 1, np.pi / 720, 15,
                                      minLineLength=12, maxLineGap=2), frames),
    }
    rows = [f"| 1280x720, {len(frames)} frames of the default approach | ms/frame |", "|---|---|"]
    rows += [f"| {k} | {v:.1f} |" for k, v in timings.items()]
    return "\n".join(rows)


def detector_config(path: str | None) -> DetectorConfig | None:
    """The ``[detector]`` keys of the process config file ``path`` (None: the default)."""
    if path is None:
        return None
    from tools.process import load_config

    return load_config(path).detector


def image_size(text: str) -> tuple[int, int]:
    """``WxH`` as (width, height)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return width, height


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_detect", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    a = sub.add_parser("accuracy")
    a.add_argument("--seeds", type=int, default=2)
    a.add_argument("--every", type=int, default=8, help="every N-th frame")
    a.add_argument("--config", default=None, metavar="TOML",
                   help="detect with the [detector] keys of this `runway-nav process` config file")
    v = sub.add_parser("covariance")
    v.add_argument("--seeds", type=int, default=2)
    v.add_argument("--every", type=int, default=8, help="every N-th frame")
    v.add_argument("--config", default=None, metavar="TOML",
                   help="detect with the [detector] keys of this `runway-nav process` config file")
    m = sub.add_parser("misses")
    m.add_argument("--seeds", type=int, default=2)
    m.add_argument("--every", type=int, default=8, help="every N-th frame")
    s = sub.add_parser("speed")
    s.add_argument("--frames", type=int, default=40)
    c = sub.add_parser("correlation")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--render", choices=sorted(CONDITIONS), default=None,
                   help="the approach in this condition (default: the default scenario)")
    c.add_argument("--pipeline", action="store_true",
                   help="the lines runway-nav process finds in the approach written as a log "
                        "(the filter's prior guiding them), not each tracked from a prior drawn "
                        "afresh")
    c.add_argument("--process-config", default=None, metavar="FILE",
                   help="with --pipeline: process the log with this `runway-nav process` config")
    q = sub.add_parser("acquisition")
    q.add_argument("--seeds", type=int, default=2)
    q.add_argument("--every", type=int, default=8, help="every N-th frame")
    q.add_argument("--method", default="ridge", choices=("ridge", "hough", "lsd", "ridge+lsd"))
    q.add_argument("--max-segments", type=int, default=MAX_SEGMENTS)
    q.add_argument("--max-hypotheses", type=int, default=5)
    q.add_argument("--no-early-stop", action="store_true",
                   help="track every ranked hypothesis (no conclusive runway ends the search)")
    q.add_argument("--camera", type=image_size, default=None, metavar="WxH",
                   help="render at this resolution (default: the default camera's)")
    t = sub.add_parser("stripes")
    t.add_argument("--seeds", type=int, default=2)
    t.add_argument("--every", type=int, default=8, help="every N-th frame")
    r = sub.add_parser("ranking")
    r.add_argument("--seeds", type=int, default=2)
    r.add_argument("--every", type=int, default=8, help="every N-th frame")
    p = sub.add_parser("first-pass")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--track-back", action="store_true")
    p.add_argument("--acquisition-range", type=float, default=None, metavar="M",
                   help="acquire out to M metres (default: runway-nav process's; 0: as far as "
                        "the detector does)")
    p.add_argument("--render", choices=sorted(RENDER_PRESETS), default=None,
                   help="a [render] preset (default: the default scenario's keys)")
    x = sub.add_parser("fix-bias")
    x.add_argument("--seed", type=int, default=0)
    x.add_argument("--acquisition-range", type=float, default=0.0, metavar="M",
                   help="acquire out to M metres (default 0: as far as the detector does)")
    x.add_argument("--stopway", type=float, default=None, metavar="M",
                   help="the paved stopway before the threshold, M metres (0: none, nor its "
                        "chevrons; default: the scenario's 60)")
    k = sub.add_parser("lock")
    k.add_argument("--seed", type=int, default=0)
    k.add_argument("--frames", type=int, default=12, help="frames after the lock")
    k.add_argument("--contrast-offset", type=float, nargs=2, default=(0.4, 0.0),
                   metavar=("EDGES", "THRESHOLD"), help="the fading-line term's offset part, px")
    k.add_argument("--contrast-end", type=float, nargs=2, default=(0.55, 0.0),
                   metavar=("EDGES", "THRESHOLD"), help="its part at the segment's ends, px")
    b = sub.add_parser("bias")
    b.add_argument("--seed", type=int, default=2)
    bb = sub.add_parser("bars")
    bb.add_argument("--margins", type=float, nargs="+", default=(1.0, 0.5),
                    help="threshold_width_margin values")
    st = sub.add_parser("edge-stripes")
    st.add_argument("--noise", type=float, nargs="+", default=(1.0, 3.0),
                    help="white noise σ of the profiles, DN")
    ef = sub.add_parser("edge-flanks")
    ef.add_argument("--seeds", type=int, default=2)
    ef.add_argument("--every", type=int, default=8, help="every N-th frame")
    rb = sub.add_parser("range-bias")
    rb.add_argument("--seeds", type=int, default=4)
    rb.add_argument("--margins", type=float, nargs="+", default=(1.0, 0.5),
                    help="threshold_width_margin values")
    e = sub.add_parser("edge-thirds")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--near", type=float, default=2100.0, help="metres out, from")
    e.add_argument("--far", type=float, default=2700.0, help="metres out, to")
    args = parser.parse_args()
    if args.what == "accuracy":
        print(accuracy(args.seeds, args.every, detector_config(args.config)))
    elif args.what == "covariance":
        print(covariance(args.seeds, args.every, detector_config(args.config)))
    elif args.what == "misses":
        print(misses(args.seeds, args.every))
    elif args.what == "acquisition":
        print(acquisition(args.seeds, args.every, args.method, args.max_segments,
                          args.max_hypotheses, not args.no_early_stop, args.camera))
    elif args.what == "ranking":
        print(ranking(args.seeds, args.every))
    elif args.what == "stripes":
        print(stripes(args.seeds, args.every))
    elif args.what == "first-pass":
        from tools.process import ProcessConfig

        reach = (ProcessConfig().acquisition_range_m if args.acquisition_range is None
                 else args.acquisition_range)
        print(first_pass(args.seed, args.track_back, reach, args.render))
    elif args.what == "fix-bias":
        print(fix_bias(args.seed, args.acquisition_range, args.stopway))
    elif args.what == "lock":
        print(lock(args.seed, args.frames, args.contrast_offset, args.contrast_end))
    elif args.what == "bias":
        print(bias(args.seed))
    elif args.what == "bars":
        print(bars(tuple(args.margins)))
    elif args.what == "edge-stripes":
        print(edge_stripes(tuple(args.noise)))
    elif args.what == "edge-flanks":
        print(edge_flanks(args.seeds, args.every))
    elif args.what == "range-bias":
        print(range_bias(args.seeds, tuple(args.margins)))
    elif args.what == "edge-thirds":
        print(edge_thirds(args.seed, args.near, args.far))
    elif args.what == "correlation":
        print(correlation(args.seed, args.render, args.pipeline, args.process_config))
    else:
        print(speed(args.frames))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
