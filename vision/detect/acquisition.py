"""Acquisition: the runway in a full frame with no predicted pose (see the package docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.camera import Camera
from vision.detect.detection import INCONSISTENT, LOW_CONTRAST, Detection, DetectorConfig, not_found
from vision.detect.profiles import median, percentile
from vision.detect.tracker import LineTracker, distort_ideal
from vision.errors import InvalidInputError, VisionError
from vision.lines import ImageLine, RunwayLines
from vision.pose import solve_pose
from vision.runway import Runway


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
                  min_length_px: float = 12.0) -> list[Segment]:
    """Line segments in a raw grey image, end points undistorted.

    * ``ridge`` (default): thin bright lines (a white top-hat of 5 px, thresholded at 5σ above
      its mean, then :func:`cv2.HoughLinesP`): runway edge stripes and centrelines, which field
      boundaries and terrain texture do not have;
    * ``hough``: Canny edges with thresholds from the gradient's 97th percentile, then
      :func:`cv2.HoughLinesP`;
    * ``lsd``: OpenCV's line segment detector.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img)
    if method == "ridge":
        tophat = cv2.morphologyEx(img, cv2.MORPH_TOPHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5)))
        mean, std = cv2.meanStdDev(tophat)
        level = max(10.0, float(mean[0, 0] + 5.0 * std[0, 0]))
        binary = cv2.threshold(tophat, level, 255, cv2.THRESH_BINARY)[1]
        found = cv2.HoughLinesP(binary, 1, np.pi / 360, 12, minLineLength=int(min_length_px),
                                maxLineGap=3)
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
        raise InvalidInputError(f"unknown segment method {method!r} (ridge, hough, lsd)")
    raw = np.zeros((0, 4)) if found is None else found.reshape(-1, 4).astype(float)
    if len(raw) == 0:
        return []
    ends = camera.undistort(raw.reshape(-1, 2)).reshape(-1, 4)
    out = [Segment(e[:2], e[2:]) for e in ends]
    return [s for s in out if s.length >= min_length_px]


def _pose_plausible(R_cw: NDArray, p: NDArray, runway: Runway, prior: ApproachPrior) -> bool:
    R_cr, p_r = runway.to_rectangle_frame(R_cw, p)
    ahead = p_r[1] - runway.half_length  # distance before the threshold
    height = -p_r[2]
    if not (prior.range_m[0] <= ahead <= prior.range_m[1]) or height <= 0:
        return False
    glide = math.degrees(math.atan2(height, ahead))
    if not prior.glide_deg[0] <= glide <= prior.glide_deg[1]:
        return False
    if abs(p_r[0]) > prior.max_lateral_ratio * ahead + 50.0:
        return False
    # the optical axis points down the runway (-y_r), roughly level
    axis_r = R_cr[2]  # optical axis in r
    heading = math.degrees(math.atan2(axis_r[0], -axis_r[1]))
    if abs(heading) > prior.max_heading_deg:
        return False
    x_r = R_cr[0]  # image right in r: roll tilts it out of the ground plane
    roll = math.degrees(math.asin(np.clip(x_r[2], -1.0, 1.0)))
    return abs(roll) <= prior.max_roll_deg


def acquire(image: ArrayLike, camera: Camera, runway: Runway, config: DetectorConfig | None = None,
            prior: ApproachPrior | None = None, method: str = "ridge", max_segments: int = 40,
            max_hypotheses: int = 10) -> Detection:
    """The runway in a full frame, with no predicted pose (see the module docstring).

    Each hypothesis's pose is tracked with a loose prior; the winner has the best support,
    contrast and share of painted stripes along its lines, and shows the runway's markings
    where it is large enough to (:attr:`ApproachPrior.markings_from_px`)."""
    # a hypothesis's pose comes from the segments themselves: its predicted threshold angle
    # carries no evidence to check the fitted one against
    config = replace(config if config is not None else DetectorConfig(), threshold_angle_sigmas=0.0)
    tracker = LineTracker(camera, runway, config)
    prior = prior if prior is not None else ApproachPrior()
    img = tracker.prepare(image)
    raw = np.asarray(image)
    segments = find_segments(raw if raw.ndim == 2 else img, camera, method)
    if len(segments) < 2:
        return not_found(LOW_CONTRAST)
    segments = sorted(segments, key=lambda s: -s.length)[:max_segments]
    hypotheses = _hypotheses(segments, camera, runway, prior)
    if not hypotheses:
        return not_found(INCONSISTENT)
    # rank by what a runway looks like before tracking any: a centreline in the middle, no
    # threshold bars beyond the edges (cheap: a few dozen samples each)
    blurred = cv2.GaussianBlur(img, (3, 3), 0.7)
    hypotheses = sorted(hypotheses, key=lambda h: -_runway_likeness(blurred, camera, runway, h))
    best: Detection | None = None
    best_score = 0.0
    for _, R_cw, p in hypotheses[:max_hypotheses]:
        distance = float(np.linalg.norm(p - runway.corners_w[:2].mean(axis=0)))
        cov = np.diag([1e-3**2] * 3 + [(0.01 * distance + 0.5) ** 2] * 3)
        try:
            det = tracker.track(img, R_cw, p, cov, prepared=img)
        except VisionError:
            continue
        if not det.found:
            continue
        # every line must be supported: the geometric mean, not the sum
        score = float(np.exp(np.mean([np.log(f.support * f.contrast * (0.25 + f.stripe_share) + 1e-9)
                                      for f in det.fits.values()])))
        try:
            pose = solve_pose(det.lines, camera.ideal, runway)
        except VisionError:
            continue
        if not _pose_plausible(pose.R_cw, pose.position_w, runway, prior):
            continue
        centre = _centreline_contrast(blurred, camera, runway, pose)
        if not _marked(det, centre, prior):
            continue
        score *= 1.0 + max(centre, 0.0) / 5.0
        score *= max(1.0 - _threshold_overhang(blurred, camera, runway, pose), 0.0)
        if score > best_score:
            best, best_score = det, score
    if best is None:
        return not_found(INCONSISTENT)
    return best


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


def _runway_likeness(img: NDArray, camera: Camera, runway: Runway, hypothesis) -> float:
    evidence, R_cw, p = hypothesis
    pose = _Pose(R_cw, p)
    centre = max(_centreline_contrast(img, camera, runway, pose), 0.0)
    overhang = _threshold_overhang(img, camera, runway, pose)
    return math.sqrt(evidence) * (1.0 + centre / 5.0) * max(1.0 - overhang, 0.05)


@dataclass(frozen=True)
class _Pose:
    R_cw: NDArray[np.float64]
    position_w: NDArray[np.float64]


def _threshold_overhang(img: NDArray, camera: Camera, runway: Runway, pose) -> float:
    """How much of the threshold's step (the bars, 15 m inside, against the approach side, 15 m
    out) continues beyond the hypothesized edges, as a share of the step between them: near 0
    for a runway, near 1 for a part of one (an edge and the centreline). ``img`` is lightly
    blurred (once per frame, by the caller)."""
    c = runway.corners_w
    across = c[1] - c[0]
    along = (c[3] - c[0]) / np.linalg.norm(c[3] - c[0])
    u = np.concatenate([np.linspace(0.1, 0.9, 16), np.linspace(-0.4, -0.1, 6),
                        np.linspace(1.1, 1.4, 6)])
    base = c[0] + u[:, None] * across
    pts = np.concatenate([base + 15.0 * along, base - 15.0 * along])
    px = camera.project(pts, pose.R_cw, pose.position_w, distort=False)
    if not np.all(np.isfinite(px)):
        return 0.0
    raw = distort_ideal(camera, px).astype(np.float32)
    vals = cv2.remap(img, raw[:, 0:1], raw[:, 1:2], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).ravel()
    step = vals[:len(u)] - vals[len(u):]
    inside = median(step[:16])
    if inside <= 1.0:
        return 0.0
    left, right = median(step[16:22]), median(step[22:])
    return float(np.clip(max(left, right) / inside, 0.0, 1.0))


def _centreline_contrast(img: NDArray, camera: Camera, runway: Runway, pose) -> float:
    """How much brighter the runway's centreline is than the pavement either side of it (DN,
    median over its length): the signature that tells a runway from half of one (an edge and
    the centreline) or from a taxiway, whose middle is plain. ``img`` is lightly blurred."""
    c = runway.corners_w
    near, far = (c[0] + c[1]) / 2, (c[3] + c[2]) / 2
    across = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    s = np.linspace(0.05, 0.6, 48)[:, None]
    axis = near + s * (far - near)
    offsets = np.array([0.0, -0.2, 0.2, -0.3, 0.3]) * runway.half_width * 2
    pts = axis[:, None, :] + offsets[None, :, None] * across
    px = camera.project(pts.reshape(-1, 3), pose.R_cw, pose.position_w, distort=False)
    if not np.all(np.isfinite(px)):
        return 0.0
    raw = distort_ideal(camera, px).astype(np.float32)
    inside = ((raw[:, 0] >= 0) & (raw[:, 0] <= camera.width - 1) & (raw[:, 1] >= 0)
              & (raw[:, 1] <= camera.height - 1)).reshape(len(s), -1).all(axis=1)
    if inside.sum() < 8:
        return 0.0
    vals = cv2.remap(img, raw[:, 0:1], raw[:, 1:2], cv2.INTER_LINEAR).reshape(len(s), -1)[inside]
    # the dashes cover 60 % of the length: the 70th percentile of the contrast along it
    return percentile(vals[:, 0] - vals[:, 1:].mean(axis=1), 70)


def _hypotheses(segments: list[Segment], camera: Camera, runway: Runway, prior: ApproachPrior
                ) -> list[tuple[float, NDArray, NDArray]]:
    """Edge pairs converging above them, the threshold across their lower ends: the plausible
    poses, most evidence first (the pair's length, and a centreline between them)."""
    out = []
    lines = [s.line for s in segments]
    lows = np.array([s.a if s.a[1] > s.b[1] else s.b for s in segments])
    highs = np.array([s.b if s.a[1] > s.b[1] else s.a for s in segments])
    d = highs - lows
    steep = np.abs(d[:, 1]) >= 0.15 * np.hypot(d[:, 0], d[:, 1])  # edges are not near-horizontal
    candidates = np.flatnonzero(steep)
    lengths = np.array([s.length for s in segments])
    pairs = _edge_pairs(np.array([line.coeffs for line in lines])[candidates], lows[candidates],
                        highs[candidates], lengths[candidates])
    for a, b in zip(*pairs, strict=True):
        i, j = int(candidates[a]), int(candidates[b])
        vp = lines[i].intersect(lines[j])
        v = vp[:2] / vp[2]
        li, lj = segments[i].length, segments[j].length
        bottom = max(lows[i][1], lows[j][1])
        pl, pr = _at_row(lines[i], bottom), _at_row(lines[j], bottom)
        if pl is None or pr is None or pr[0] - pl[0] < 4.0:
            continue
        try:
            threshold = ImageLine.through(pl, pr)
            pose = solve_pose(RunwayLines(lines[i], lines[j], threshold), camera.ideal, runway)
        except VisionError:
            continue
        if not _pose_plausible(pose.R_cw, pose.position_w, runway, prior):
            continue
        evidence = 2.0 * min(li, lj)
        # a centreline: a segment between them through the same vanishing point
        for m in np.flatnonzero(steep):
            if m in (i, j) or not (lows[i][0] < lows[m][0] < lows[j][0]):
                continue
            if abs(lines[m].distance(v[None])[0]) < 3.0:
                evidence += 1.5 * min(segments[m].length, li, lj)
                break
        out.append((evidence, pose.R_cw, pose.position_w))
    out.sort(key=lambda h: -h[0])
    return out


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


def _at_row(line: ImageLine, v: float) -> NDArray | None:
    a, b, c = line.coeffs
    if abs(a) < 1e-9:
        return None
    return np.array([-(b * v + c) / a, v])
