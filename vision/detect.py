"""Runway lines in camera images: tracking with a predicted pose, acquisition without one.

Both end in the same measurement (:class:`LineTracker`): along each predicted line, grey-level
profiles are sampled across it in the *undistorted* image (through :class:`vision.camera.Camera`,
so lens distortion never bends a line); on each profile the edge is the outermost significant
peak of the derivative-of-Gaussian response, located to sub-pixel by a parabola; one polarity is
kept per line (the majority), RANSAC rejects markings and clutter, and a total-least-squares fit
of the inliers gives the line with its covariance.

* Edges: the outermost peak is the boundary of the paved runway, not the inner side of an edge
  stripe, 0.9 m inside it.
* Threshold: searched across the runway between the edges; the outermost peak toward the approach
  is the start of the threshold markings where there are markings (a stopway's far end has the
  other polarity and falls out with the polarity vote), else the end of the pavement.
* Covariance: point scatter from the inliers' robust spread, inflated for the correlation of
  neighbouring profiles (the image blur spans several samples) and floored for the sub-pixel
  bias of edge location; ``docs/BENCHMARKS.md`` checks it against rendered truth.

Acquisition (:func:`acquire`) finds line segments (Canny + probabilistic Hough; OpenCV's LSD is
measured beside it in ``tools/bench_detect.py``), forms edge-pair hypotheses that converge to a
vanishing point above them, puts the threshold across their lower ends, solves the pose in closed
form (:func:`vision.pose.solve_pose`), rejects poses outside the approach envelope and scores the
survivors by tracking them: the hypothesis whose lines the image supports best wins, which is what
separates the runway from a taxiway, a road or a field boundary.

Pose convention: ``R_cw = C_w^c``, ``position_w`` the camera centre in ``w``; a pose covariance
is 6x6 over ``[δθ_w, δp_w]`` (:mod:`vision.uncertainty`).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter1d

from vision.camera import Camera
from vision.errors import InvalidInputError, VisionError
from vision.lines import ImageLine, RunwayLines, fit_line
from vision.pose import solve_pose
from vision.runway import Runway
from vision.uncertainty import apply_pose_error

#: Reasons a frame yields no lines (stable codes for tallies)
OUT_OF_VIEW, TOO_SMALL, LOW_CONTRAST, INCONSISTENT = (
    "runway out of view", "runway too small", "low contrast", "inconsistent geometry")
LINE_NAMES = ("left", "right", "threshold")


@dataclass(frozen=True)
class DetectorConfig:
    """Tuning of the line measurement. Pixels are undistorted pixels."""

    search_sigmas: float = 4.0  # half-width of the search window in predicted σ
    min_search_px: float = 4.0
    max_search_px: float = 40.0
    sample_spacing_px: float = 2.0  # between profiles along a line
    max_profiles: int = 160  # per line
    step_px: float = 0.5  # along a profile
    derivative_sigma_px: float = 1.0
    min_gradient: float = 2.0  # DN per pixel
    relative_peak: float = 0.5  # a peak counts if it reaches this share of the profile's largest
    corner_margin_px: float = 3.0  # profiles this close to a corner are not used
    ransac_threshold_px: float = 1.0
    ransac_iterations: int = 64
    min_inliers: int = 6
    min_inlier_fraction: float = 0.5
    min_threshold_width_px: float = 16.0  # narrower: bars and digits merge, "too small"
    correlation_px: float = 3.0  # along-line correlation length of the point errors
    #: σ of a line's offset bias (edge location) for the edges and for the threshold, whose
    #: boundary is broken by the bars' gaps (measured: tools/bench_detect bias)
    offset_floor_px: tuple[float, float] = (0.2, 0.4)
    end_floor_px: float = 0.1  # σ of the bias at a segment's ends (the angle's)
    #: offset bias of unresolved markings, px × (px per 100 m along the runway)²: edges, threshold
    unresolved_bias: tuple[float, float] = (0.6, 3.0)
    #: the search window's cap: this share of the runway's width (edges) or of 50 m along it
    #: (threshold) in pixels
    feature_fraction: float = 0.15
    edge_stripe_m: float = 0.9  # runway side stripe width (Annex 14: 0.9 m, 0.45 m if narrow)

    def validate(self) -> None:
        for name in ("search_sigmas", "min_search_px", "max_search_px", "sample_spacing_px",
                     "step_px", "derivative_sigma_px", "ransac_threshold_px", "correlation_px"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"detector {name} must be positive")
        if self.max_search_px < self.min_search_px:
            raise InvalidInputError("detector max_search_px must be >= min_search_px")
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


def _not_found(reason: str, fits: dict | None = None, pose=None) -> Detection:
    return Detection(None, 0.0, reason, fits or {}, pose)


def distort_ideal(camera: Camera, ideal_px: NDArray) -> NDArray[np.float64]:
    """Undistorted pixels to raw (distorted) pixels (the inverse of :meth:`Camera.undistort`)."""
    px = np.asarray(ideal_px, float).reshape(-1, 2)
    if not camera.is_distorted:
        return px.copy()
    rays = np.column_stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy,
                            np.ones(len(px))])
    return camera.project_camera(rays, distort=True)


def predicted_corners(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray,
                      covariance: NDArray | None) -> tuple[NDArray, NDArray]:
    """Undistorted corners (4, 2) at the pose, and their 8x8 covariance from the pose's (first
    order, central differences in ``[δθ_w, δp_w]``); zeros without a covariance."""
    corners = camera.project(runway.corners_w, R_cw, position_w, distort=False)
    if covariance is None:
        return corners, np.zeros((8, 8))
    J = np.empty((8, 6))
    for k in range(6):
        step = np.zeros(6)
        step[k] = 1e-6 if k < 3 else 1e-3
        plus = camera.project(runway.corners_w, *apply_pose_error(R_cw, position_w, step), distort=False)
        minus = camera.project(runway.corners_w, *apply_pose_error(R_cw, position_w, -step), distort=False)
        J[:, k] = (plus - minus).ravel() / (2 * step[k])
    return corners, J @ np.asarray(covariance, float) @ J.T


class LineTracker:
    """Fits the runway's lines near predicted ones in a grey image (raw pixels)."""

    def __init__(self, camera: Camera, runway: Runway, config: DetectorConfig | None = None) -> None:
        self.camera, self.runway = camera, runway
        self.config = config if config is not None else DetectorConfig()
        self.config.validate()

    # -- the image ------------------------------------------------------------------------
    def prepare(self, image: ArrayLike) -> NDArray[np.float32]:
        img = np.asarray(image)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.ndim != 2 or img.shape != (self.camera.height, self.camera.width):
            raise InvalidInputError(f"image of shape {img.shape} does not match the camera's "
                                    f"{self.camera.height}x{self.camera.width}")
        return img.astype(np.float32, copy=False)

    # -- tracking -------------------------------------------------------------------------
    def track(self, image: ArrayLike, R_cw: ArrayLike, position_w: ArrayLike,
              covariance: ArrayLike | None = None, prepared: NDArray | None = None) -> Detection:
        """Lines near the ones predicted by the pose ``(R_cw, position_w)`` with its 6x6
        covariance over ``[δθ_w, δp_w]`` (None: search the minimum window)."""
        img = prepared if prepared is not None else self.prepare(image)
        R_cw, p = np.asarray(R_cw, float), np.asarray(position_w, float)
        cam, cfg = self.camera, self.config
        pose = (R_cw, p)
        self._pose = pose
        depth = ((self.runway.corners_w - p) @ R_cw.T)[:, 2]
        if np.any(depth[:2] <= 1.0):
            return _not_found(OUT_OF_VIEW, pose=pose)
        corners, corner_cov = predicted_corners(cam, self.runway, R_cw, p,
                                                None if covariance is None else np.asarray(covariance))
        raw = distort_ideal(cam, corners[:2])
        margin = 2.0
        if not np.all((raw[:, 0] >= margin) & (raw[:, 0] <= cam.width - 1 - margin)
                      & (raw[:, 1] >= margin) & (raw[:, 1] <= cam.height - 1 - margin)):
            return _not_found(OUT_OF_VIEW, pose=pose)
        if np.linalg.norm(corners[1] - corners[0]) < cfg.min_threshold_width_px:
            return _not_found(TOO_SMALL, pose=pose)
        fits: dict[str, LineFit] = {}
        for name in LINE_NAMES:
            fit = self._fit_line(img, name, corners, corner_cov, depth)
            if isinstance(fit, str):
                return _not_found(fit, fits, pose)
            fits[name] = fit
        lines = RunwayLines(fits["left"].line, fits["right"].line, fits["threshold"].line)
        reason = _geometry_problem(lines, corners)
        if reason is not None:
            return _not_found(INCONSISTENT, fits, pose)
        quality = min(f.support for f in fits.values())
        return Detection(lines, float(quality), None, fits, pose)

    def _segment(self, name: str, corners: NDArray, depth: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Start, end and outward unit normal of line ``name`` in undistorted pixels.

        Edges run from the threshold corner toward the far corner (cut at the image border when
        the far corner is behind the camera); the outward normal points away from the runway."""
        cam = self.camera
        if name == "threshold":
            a, b = corners[0], corners[1]
            inside = (corners[2] + corners[3]) / 2 if np.all(depth[2:] > 0) else None
        else:
            i, j = (0, 3) if name == "left" else (1, 2)
            a = corners[i]
            b = corners[j] if depth[j] > 1.0 else None
            if b is None:  # far corner behind: go along the edge's direction on the ground
                far = self.runway.corners_w[j]
                near = self.runway.corners_w[i]
                b = a  # placeholder, replaced below
                for frac in (0.5, 0.25, 0.1, 0.05, 0.02):
                    X = near + frac * (far - near)
                    px = cam.project(X, *self._pose, distort=False)[0]
                    if np.all(np.isfinite(px)):
                        b = px
                        break
            inside = corners[1] if name == "left" else corners[0]
        d = b - a
        length = float(np.hypot(*d))
        if length == 0:
            return a, b, np.array([0.0, 1.0])
        normal = np.array([-d[1], d[0]]) / length
        if inside is None:  # threshold with the far end behind: away from the runway's middle
            inside = a + d / 2 + (corners[2] - corners[0] if np.all(np.isfinite(corners[2])) else 0)
        if normal @ (inside - a) > 0:
            normal = -normal
        return a, b, normal

    def _fit_line(self, img: NDArray, name: str, corners: NDArray, corner_cov: NDArray,
                  depth: NDArray) -> LineFit | str:
        cam, cfg = self.camera, self.config
        a, b, normal = self._segment(name, corners, depth)
        # the part of the segment inside the image (undistorted; clipped on raw pixels below)
        length = float(np.hypot(*(b - a)))
        usable = length - 2 * cfg.corner_margin_px
        if usable < 4.0:
            return TOO_SMALL
        # short lines (far away) are sampled more densely, down to a profile per pixel
        n = int(min(cfg.max_profiles, max(min(16, 2 * usable), usable / cfg.sample_spacing_px)))
        s = cfg.corner_margin_px / length + (usable / length) * (np.arange(n) + 0.5) / n
        centres = a + s[:, None] * (b - a)
        sigma = self._normal_sigma(name, s, normal, corner_cov)
        # never so wide that the window reaches the runway's other features (centreline,
        # touchdown bars, the shoulder's far side): a prior that uncertain needs acquisition
        half = np.clip(cfg.search_sigmas * sigma + 1.5, cfg.min_search_px, cfg.max_search_px)
        if name != "threshold":  # the threshold's candidates are told apart by their bands
            half = np.minimum(half, np.maximum(
                cfg.feature_fraction * self._feature_scale(name, s, corners), 2.0))
        reach = float(half.max()) + (14.0 if name == "threshold" else 4.0)  # + the bands
        steps = np.arange(-reach, reach + 1e-9, cfg.step_px)
        grid = centres[:, None, :] + steps[None, :, None] * normal  # (n, m, 2) ideal
        raw = distort_ideal(cam, grid.reshape(-1, 2)).reshape(grid.shape).astype(np.float32)
        valid = ((raw[..., 0] >= 0) & (raw[..., 0] <= cam.width - 1) & (raw[..., 1] >= 0)
                 & (raw[..., 1] <= cam.height - 1))
        profiles = cv2.remap(img, raw[..., 0], raw[..., 1], cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        grad = gaussian_filter1d(profiles, cfg.derivative_sigma_px / cfg.step_px, axis=1, order=1,
                                 mode="nearest") / cfg.step_px
        window = (np.abs(steps)[None, :] <= half[:, None]) & valid
        # the derivative's border is meaningless where the profile left the image
        window &= np.all(valid, axis=1)[:, None] | (np.abs(steps)[None, :] <= half[:, None])
        prof = _Profiles(profiles, grad, window, steps, cfg)
        need = max(min(cfg.min_inliers, n // 2), cfg.min_inlier_fraction * n)
        scale = self._feature_scale(name, s, corners)
        if name == "threshold":  # bars 30 m long (Annex 14)
            found = self._threshold_points(prof, centres, normal, s, np.hypot(sigma, 0.5), need,
                                           scale * 30.0 / 50.0)
        else:  # scale: pixels per runway width
            found = self._edge_points(prof, centres, normal, need,
                                      scale * cfg.edge_stripe_m / (2.0 * self.runway.half_width))
        if isinstance(found, str):
            return found
        points, inliers, values, stripes = found
        # bias floor: the markings' blur grows as they shrink (px per 100 m along the runway)
        along = self._feature_scale("threshold", s[:1], corners)[0] * 2.0
        unresolved = cfg.unresolved_bias[1 if name == "threshold" else 0] / max(along, 0.1) ** 2
        floor = math.hypot(cfg.offset_floor_px[1 if name == "threshold" else 0], unresolved)
        end_floor = math.hypot(cfg.end_floor_px, unresolved)
        line = self._fit_with_covariance(points[inliers], floor, end_floor)
        # refit once on everything near the fitted line (RANSAC's inliers are of a 2-point line)
        close = np.abs(line.distance(points)) <= 2.5 * max(self._point_sigma(points[inliers], line),
                                                           0.1)
        if close.sum() >= min(cfg.min_inliers, n // 2):
            inliers = close
            line = self._fit_with_covariance(points[inliers], floor, end_floor)
        contrast = float(np.median(np.abs(values[inliers])))
        return LineFit(line, points, inliers, n, contrast, float(np.mean(stripes[inliers])))

    def _edge_points(self, prof: _Profiles, centres: NDArray, normal: NDArray, need: float,
                     stripe_px: NDArray | None = None):
        """Edge points, one per profile, and the RANSAC inliers.

        Markings are bright paint: first the boundary where the image darkens outward (the outer
        side of an edge stripe), then either polarity with the majority kept (no markings)."""
        cfg = self.config
        for polarity in (-1, 0):
            rows, ks = prof.peaks(polarity)
            if polarity == 0 and len(rows):
                keep = np.sign(prof.grad[rows, ks]) == np.sign(np.median(prof.grad[rows, ks]))
                rows, ks = rows[keep], ks[keep]
            if len(rows) < need:
                continue
            offsets, stripes = prof.boundary(rows, ks, polarity,
                                             None if stripe_px is None else stripe_px[rows])
            points = centres[rows] + offsets[:, None] * normal
            inliers = _ransac_line(points, cfg, np.random.default_rng(len(points)))
            if inliers.sum() >= need:
                return points, inliers, prof.grad[rows, ks], stripes
        return LOW_CONTRAST if len(rows) < need else INCONSISTENT

    def _threshold_points(self, prof: _Profiles, centres: NDArray, normal: NDArray, s: NDArray,
                          sigma: NDArray, need: float, bars_px: NDArray):
        """Threshold points: of the lines through the four strongest darkening peaks of each
        profile (the start of the threshold bars, a stopway's chevrons, the designation's near
        side), the one with the brightest band of ``30 m`` inside it against the band outside
        (the threshold bars), weighed by its support and by its distance from the prediction in
        predicted σ (``sigma`` per profile, px). Without markings, either polarity as for the edges."""
        cfg = self.config
        # weak candidates too: unresolved bars in haze are fainter than the aiming point
        rows, ks = prof.peaks(-1, per_row=4, relative=0.1)
        if len(rows) >= need:
            offsets, stripes = prof.boundary(rows, ks, -1, bars_px[rows], width_free=True)
            points = centres[rows] + offsets[:, None] * normal
            band = float(np.clip(bars_px[0], 1.0, 12.0))
            best, best_score = None, -np.inf
            free = np.ones(len(points), bool)
            rng = np.random.default_rng(len(points))
            need_candidate = max(3.0, 0.25 * len(centres))  # the bars cover half the width
            for _ in range(4):  # sequential RANSAC: up to four parallel candidates
                if free.sum() < need_candidate:
                    break
                idx = np.flatnonzero(free)
                inl = np.zeros(len(points), bool)
                inl[idx] = _ransac_line(points[idx], cfg, rng)
                if inl.sum() < need_candidate:
                    break
                free &= ~inl
                uniq = np.unique(rows[inl])
                if len(uniq) < need_candidate:
                    continue
                # the bars' band against the band outside, the support, and the prior
                z = float(np.median(offsets[inl] / np.maximum(sigma[rows[inl]], 0.3)))
                score = (prof.band_contrast(rows[inl], offsets[inl], band) * len(uniq)
                         * math.exp(-0.5 * z * z))
                if score > best_score:
                    best, best_score = inl, score
            if best is not None:
                keep = best.copy()
                # a profile may have put two peaks on the line: keep the first of each
                _, first = np.unique(rows[keep], return_index=True)
                idx = np.flatnonzero(keep)[first]
                mask = np.zeros(len(points), bool)
                mask[idx] = True
                return (points[mask], np.ones(mask.sum(), bool), prof.grad[rows[mask], ks[mask]],
                        stripes[mask])
        return self._edge_points(prof, centres, normal, need, bars_px)

    def _feature_scale(self, name: str, s: NDArray, corners: NDArray) -> NDArray:
        """Pixels per runway width at fractions ``s`` along an edge; for the threshold, pixels
        per 100 m along the runway (projected at the threshold's centre)."""
        if name == "threshold":
            c = self.runway.corners_w
            mid = (c[0] + c[1]) / 2
            ahead = mid + 100.0 * (c[3] + c[2] - c[0] - c[1]) / 2 / np.linalg.norm(
                (c[3] + c[2] - c[0] - c[1]) / 2)
            px = self.camera.project(np.stack([mid, ahead]), *self._pose, distort=False)
            scale = float(np.hypot(*(px[1] - px[0]))) if np.all(np.isfinite(px)) else 0.0
            return np.full(len(s), max(scale, 0.0) * 0.5)
        i, j = (1, 2) if name == "left" else (0, 3)  # the other edge
        a, b = (corners[0], corners[3]) if name == "left" else (corners[1], corners[2])
        if not (np.all(np.isfinite(corners[j])) and np.all(np.isfinite(b))):
            return np.full(len(s), float(np.hypot(*(corners[1] - corners[0]))))
        here = a + s[:, None] * (b - a)
        there = corners[i] + s[:, None] * (corners[j] - corners[i])
        return np.hypot(*(there - here).T)

    def _normal_sigma(self, name: str, s: NDArray, normal: NDArray, corner_cov: NDArray) -> NDArray:
        """σ of the predicted line's displacement along ``normal`` at fractions ``s`` of it,
        from the covariance of its two end corners."""
        i, j = {"left": (0, 3), "right": (1, 2), "threshold": (0, 1)}[name]
        idx = [2 * i, 2 * i + 1, 2 * j, 2 * j + 1]
        C = corner_cov[np.ix_(idx, idx)]
        if not np.all(np.isfinite(C)):
            C = corner_cov[np.ix_(idx[:2], idx[:2])]
            var = normal @ C @ normal
            return np.full(len(s), math.sqrt(max(var, 0.0)))
        w = np.stack([(1 - s)[:, None] * normal, s[:, None] * normal], axis=1).reshape(len(s), 4)
        return np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", w, C, w), 0.0))

    def _point_sigma(self, points: NDArray, line: ImageLine) -> float:
        r = line.distance(points)
        return 1.4826 * float(np.median(np.abs(r - np.median(r))))

    def _fit_with_covariance(self, points: NDArray, offset_floor: float,
                             end_floor: float) -> ImageLine:
        """TLS line with the covariance of correlated, biased point errors: the robust residual
        spread, inflated by sqrt(correlation length / spacing); then, about the decoupling point,
        ``offset_floor`` px added to the offset and ``end_floor`` px at the segment's ends to the
        angle (edge-location biases the scatter does not show)."""
        cfg = self.config
        first = fit_line(points)
        sigma = max(self._point_sigma(points, first), 0.05)
        spacing = (float(np.median(np.linalg.norm(np.diff(points, axis=0), axis=1)))
                   if len(points) > 1 else 1.0)
        inflation = math.sqrt(max(1.0, cfg.correlation_px / max(spacing, 1e-6)))
        line = fit_line(points, sigma * inflation)
        point, _, _ = line.local_uncertainty()
        tangent = np.array([-line.coeffs[1], line.coeffs[0]])
        half_length = max(float(np.max(np.abs((points - point) @ tangent))), 1.0)
        t = float(point @ tangent)
        J = np.array([[1.0, 0.0], [t, 1.0]])  # (angle, offset at point) -> (theta, rho)
        extra = np.diag([(end_floor / half_length) ** 2, offset_floor**2])
        return ImageLine(line.coeffs, line.cov + J @ extra @ J.T)


class _Profiles:
    """Grey-level profiles across a line (rows), their derivative and its peaks."""

    def __init__(self, profile: NDArray, grad: NDArray, window: NDArray, steps: NDArray,
                 cfg: DetectorConfig) -> None:
        self.profile, self.grad, self.window, self.steps, self.cfg = profile, grad, window, steps, cfg
        self.dt = float(steps[1] - steps[0])
        absg = np.abs(grad)
        self.any_peak = np.zeros_like(grad, dtype=bool)
        self.any_peak[:, 1:-1] = (absg[:, 1:-1] >= absg[:, :-2]) & (absg[:, 1:-1] > absg[:, 2:])
        # the derivative's and the pixel's blur
        self.sigma = math.hypot(cfg.derivative_sigma_px, 0.5)
        self.reach = math.ceil(3.0 * self.sigma / self.dt)

    def peaks(self, polarity: int, per_row: int = 1, relative: float | None = None
              ) -> tuple[NDArray, NDArray]:
        """Rows and sample indices of the ``per_row`` strongest peaks of each profile inside the
        window that reach ``relative_peak`` of the largest there (``polarity`` -1: where the
        image darkens outward, +1 brightens, 0 either), strongest first."""
        g = self.grad
        signed = np.abs(g) if polarity == 0 else np.maximum(polarity * g, 0.0)
        mag = np.where(self.window, signed, 0.0)
        is_peak = np.zeros_like(mag, dtype=bool)
        is_peak[:, 1:-1] = (mag[:, 1:-1] >= mag[:, :-2]) & (mag[:, 1:-1] > mag[:, 2:])
        share = self.cfg.relative_peak if relative is None else relative
        floor = np.maximum(share * mag.max(axis=1), self.cfg.min_gradient)
        strong = is_peak & (mag >= floor[:, None])
        strong[:, [0, -1]] = False
        score = np.where(strong, mag, -1.0)
        order = np.argsort(-score, axis=1)[:, :per_row]
        rows = np.repeat(np.arange(len(g)), order.shape[1])
        ks = order.ravel()
        keep = strong[rows, ks]
        return rows[keep], ks[keep]

    def boundary(self, rows: NDArray, ks: NDArray, polarity: int,
                 stripe_px: NDArray | None = None, width_free: bool = False
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The boundary's offsets at peaks ``ks`` of profiles ``rows``: the peak itself
        (sub-pixel), or for a bright stripe inside a darkening peak that the blur does not
        resolve, the stripe's outer side.

        An unresolved stripe (narrower than ``2σ``, the blur) is a ridge whose flanks' peaks
        lie about ``σ`` either side of its centre, wherever its sides are; so the boundary is the
        stripe's centre (the crest of the unsmoothed profile between the flanks: smoothing, like
        the derivative's zero crossing, moves it toward the brighter side of a step under the
        stripe) plus half the stripe's width ``stripe_px`` (from the markings' standard size and
        the predicted scale). A resolved stripe's outer flank is the boundary itself. A dark
        band outside (a stopway, a shoulder) is never taken for the stripe."""
        g, dt = self.grad, self.dt
        mag = np.abs(g)
        offsets = self.steps[ks] + _vertex(mag[rows, ks - 1], mag[rows, ks], mag[rows, ks + 1]) * dt
        flags = np.zeros(len(rows), bool)
        if polarity != -1 or len(rows) == 0:
            return offsets, flags
        back = np.arange(1, self.reach + 1)
        idx = ks[:, None] - back[None, :]  # nearest first
        inside = idx >= 1
        idx_c = np.where(inside, idx, 1)
        floor = np.maximum(0.15 * mag[rows, ks], 1.0)
        partner = (inside & self.any_peak[rows[:, None], idx_c] & (g[rows[:, None], idx_c] > 0)
                   & (g[rows[:, None], idx_c] >= floor[:, None]))
        has = partner.any(axis=1)
        j = np.where(has, ks - 1 - np.argmax(partner, axis=1), ks)
        # the stripe's crest between the partner j and the peak k
        span = ks[:, None] - np.arange(0, self.reach + 1)[None, :]
        in_span = span >= j[:, None]
        crest_vals = np.where(in_span, self.profile[rows[:, None], np.maximum(span, 0)], -np.inf)
        c = ks - np.argmax(crest_vals, axis=1)
        ridge = has & (c > j) & (c < ks)
        flags = ridge
        if not ridge.any():
            return offsets, flags
        r, cc = rows[ridge], c[ridge]
        p = self.profile
        centre = self.steps[cc] + _vertex(p[r, cc - 1], p[r, cc], p[r, cc + 1]) * dt
        width = (np.zeros(len(rows)) if stripe_px is None else np.asarray(stripe_px))[ridge]
        unresolved = width < 2.0 * self.sigma
        idx = np.flatnonzero(ridge)[unresolved]
        offsets[idx] = self._stripe_fit(r[unresolved], cc[unresolved], width[unresolved],
                                        centre[unresolved] + width[unresolved] / 2.0, width_free)
        return offsets, flags

    #: the stripe model's grids: blur σ (px) and the boundary's offset from the crest (px)
    _FIT_SIGMAS = (0.5, 0.75, 1.0, 1.3)
    _FIT_OFFSETS = np.arange(-1.0, 2.0 + 1e-9, 0.05)

    def _stripe_fit(self, rows: NDArray, crests: NDArray, widths: NDArray, first: NDArray,
                    width_free: bool = False) -> NDArray[np.float64]:
        """The outer side of an unresolved stripe, fitted: each profile about its crest is
        modelled as a step at the boundary ``t0`` (pavement inside, whatever is outside) plus a
        stripe of the known width over ``[t0 - W, t0]``, blurred by a Gaussian of σ; the three
        levels are linear (least squares), ``t0`` and σ searched on a grid. The crest alone is
        pulled toward the brighter side of the step; the model is not. ``first`` (crest + W/2)
        is kept where the window leaves the profile. ``width_free`` searches the width too
        (0.5 to 2 times ``widths``: the threshold bars run into the designation)."""
        half = 6  # samples either side of the crest (3 px)
        m = self.profile.shape[1]
        ok = (crests - half >= 0) & (crests + half < m)
        out = first.copy()
        if not ok.any():
            return out
        rows, crests, widths = rows[ok], crests[ok], widths[ok]
        win = self.profile[rows[:, None], crests[:, None] + np.arange(-half, half + 1)[None, :]]
        np.arange(-half, half + 1) * self.dt  # relative to the crest sample
        crest_t = self.steps[crests]
        best_res = np.full(len(rows), np.inf)
        best_t0 = np.zeros(len(rows))
        factors = (0.5, 0.75, 1.0, 1.5, 2.0) if width_free else (1.0,)
        for sigma, factor in itertools.product(self._FIT_SIGMAS, factors):
            bins = np.round(widths * factor, 1)
            for w_bin in np.unique(bins):
                sel = bins == w_bin
                pinv, proj = _stripe_basis(float(sigma), max(float(w_bin), 0.05), half, self.dt)
                y = win[sel]  # (r, n_t)
                # residual of the least-squares fit: |y|² - yᵀ P y, per candidate t0
                res = (np.sum(y * y, axis=1)[None, :]
                       - np.sum(np.matmul(y[None], proj) * y[None], axis=-1)).T
                stripe_level = y @ pinv[:, 2, :].T
                res[stripe_level <= 0] = np.inf  # a stripe is brighter than the pavement inside
                j = np.argmin(res, axis=1)
                r_best = res[np.arange(len(j)), j]
                better = r_best < best_res[sel]
                idx = np.flatnonzero(sel)[better]
                best_res[idx] = r_best[better]
                best_t0[idx] = self._FIT_OFFSETS[j[better]]
        fitted = np.isfinite(best_res)
        good = np.flatnonzero(ok)[fitted]
        out[good] = crest_t[fitted] + best_t0[fitted]
        return out

    def band_contrast(self, r: NDArray, offsets: NDArray, band: float) -> float:
        """Median over rows of the mean grey level in ``band`` px inside the offsets minus
        the mean in ``band`` px outside them."""
        t = self.steps[None, :] - offsets[:, None]
        inside = (t >= -band) & (t <= -0.5)
        outside = (t >= 0.5) & (t <= band)
        p = self.profile[r]
        with np.errstate(invalid="ignore"):
            diff = ((p * inside).sum(axis=1) / np.maximum(inside.sum(axis=1), 1)
                    - (p * outside).sum(axis=1) / np.maximum(outside.sum(axis=1), 1))
        return float(np.median(diff)) if len(diff) else 0.0


@functools.lru_cache(maxsize=256)
def _stripe_basis(sigma: float, width: float, half: int, dt: float) -> tuple[NDArray, NDArray]:
    """Pseudo-inverses (k, 3, n) and projections (k, n, n) of the stripe model's basis
    ``[1, Φ((t - t0)/σ), Φ((t - t0 + W)/σ) - Φ((t - t0)/σ)]`` for every candidate ``t0``."""
    from scipy.special import ndtr

    t = np.arange(-half, half + 1) * dt
    t0 = _Profiles._FIT_OFFSETS[:, None]
    step = ndtr((t[None, :] - t0) / sigma)
    stripe = ndtr((t[None, :] - t0 + width) / sigma) - step
    B = np.stack([np.ones_like(step), step, stripe], axis=-1)  # (k, n, 3)
    pinv = np.linalg.pinv(B)
    return pinv, B @ pinv


def _vertex(y0: NDArray, y1: NDArray, y2: NDArray) -> NDArray[np.float64]:
    """Sub-sample positions of the extrema of three samples (parabolas' vertices), in [-½, ½]."""
    denom = y0 - 2 * y1 + y2
    ok = np.abs(denom) > 1e-12
    return np.clip(np.where(ok, 0.5 * (y0 - y2) / np.where(ok, denom, 1.0), 0.0), -0.5, 0.5)


def _ransac_line(points: NDArray, cfg: DetectorConfig, rng: np.random.Generator) -> NDArray[np.bool_]:
    """Inliers of the two-point line with the most points within the threshold."""
    n = len(points)
    if n < 2:
        return np.zeros(n, bool)
    i = rng.integers(0, n, cfg.ransac_iterations)
    j = rng.integers(0, n, cfg.ransac_iterations)
    keep = i != j
    i, j = i[keep], j[keep]
    d = points[j] - points[i]
    norm = np.hypot(d[:, 0], d[:, 1])
    keep = norm > 1e-9
    i, d, norm = i[keep], d[keep], norm[keep]
    if len(i) == 0:
        return np.zeros(n, bool)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / norm[:, None]
    dist = np.abs((points[None, :, :] - points[i][:, None, :]) @ normal[:, :, None])[..., 0]
    counts = (dist <= cfg.ransac_threshold_px).sum(axis=1)
    best = int(np.argmax(counts))
    return dist[best] <= cfg.ransac_threshold_px


def _geometry_problem(lines: RunwayLines, corners: NDArray) -> str | None:
    """Why three fitted lines cannot be a runway seen on approach (None: they can)."""
    vp = lines.left.intersect(lines.right)
    tl = lines.left.intersect(lines.threshold)
    tr = lines.right.intersect(lines.threshold)
    if abs(tl[2]) < 1e-12 or abs(tr[2]) < 1e-12:
        return "the threshold is parallel to an edge"
    tl, tr = tl[:2] / tl[2], tr[:2] / tr[2]
    if np.linalg.norm(tl - corners[0]) > 50 or np.linalg.norm(tr - corners[1]) > 50:
        return "the fitted corners are far from the predicted ones"
    if abs(vp[2]) > 1e-12:
        v = vp[:2] / vp[2]
        if v[1] > max(tl[1], tr[1]):  # vanishing point below the threshold
            return "the edges converge below the threshold"
    return None


# -- acquisition ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ApproachPrior:
    """What an approach looks like, for rejecting pose hypotheses (degrees, metres)."""

    max_roll_deg: float = 35.0
    max_heading_deg: float = 35.0  # from the runway direction, crab included
    glide_deg: tuple[float, float] = (0.3, 15.0)  # elevation of the camera seen from the threshold
    max_lateral_ratio: float = 0.35  # |lateral| / distance to the threshold
    range_m: tuple[float, float] = (30.0, 15000.0)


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
    contrast and share of painted stripes along its lines, and must beat the runner-up when
    the two are different runways in the image."""
    tracker = LineTracker(camera, runway, config)
    prior = prior if prior is not None else ApproachPrior()
    img = tracker.prepare(image)
    raw = np.asarray(image)
    segments = find_segments(raw if raw.ndim == 2 else img, camera, method)
    if len(segments) < 2:
        return _not_found(LOW_CONTRAST)
    segments = sorted(segments, key=lambda s: -s.length)[:max_segments]
    hypotheses = _hypotheses(segments, camera, runway, prior)
    if not hypotheses:
        return _not_found(INCONSISTENT)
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
        score *= 1.0 + max(_centreline_contrast(blurred, camera, runway, pose), 0.0) / 5.0
        score *= max(1.0 - _threshold_overhang(blurred, camera, runway, pose), 0.0)
        if score > best_score:
            best, best_score = det, score
    if best is None:
        return _not_found(INCONSISTENT)
    return best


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
    inside = float(np.median(step[:16]))
    if inside <= 1.0:
        return 0.0
    left, right = float(np.median(step[16:22])), float(np.median(step[22:]))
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
    return float(np.percentile(vals[:, 0] - vals[:, 1:].mean(axis=1), 70))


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
    for i in np.flatnonzero(steep):
        for j in np.flatnonzero(steep):
            if lows[i][0] >= lows[j][0]:
                continue  # i is the left edge: its lower end is left of j's
            vp = lines[i].intersect(lines[j])
            if abs(vp[2]) < 1e-12:
                continue
            v = vp[:2] / vp[2]
            if v[1] >= min(highs[i][1], highs[j][1]) + 2.0:
                continue  # they converge above both segments
            li, lj = segments[i].length, segments[j].length
            if min(li, lj) < 0.4 * max(li, lj):
                continue  # the two edges of one runway are about as long
            if abs(lows[i][1] - lows[j][1]) > 0.5 * abs(lows[j][0] - lows[i][0]) + 3.0:
                continue  # the threshold crosses both near their lower ends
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


def _at_row(line: ImageLine, v: float) -> NDArray | None:
    a, b, c = line.coeffs
    if abs(a) < 1e-9:
        return None
    return np.array([-(b * v + c) / a, v])
