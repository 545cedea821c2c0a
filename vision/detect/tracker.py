"""Tracking: the runway's lines fitted near those a predicted pose projects (see the package
docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.camera import Camera
from vision.detect.detection import (
    INCONSISTENT,
    LINE_NAMES,
    LOW_CONTRAST,
    OUT_OF_VIEW,
    TOO_SMALL,
    Detection,
    DetectorConfig,
    LineFit,
    not_found,
)
from vision.detect.profiles import Profiles, median, ransac_line
from vision.errors import InvalidInputError
from vision.lines import ImageLine, RunwayLines, fit_line
from vision.runway import Runway


def distort_ideal(camera: Camera, ideal_px: NDArray) -> NDArray[np.float64]:
    """Undistorted pixels to raw (distorted) pixels (the inverse of :meth:`Camera.undistort`)."""
    px = np.asarray(ideal_px, float).reshape(-1, 2)
    if not camera.is_distorted:
        return px.copy()
    rays = np.column_stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy,
                            np.ones(len(px))])
    return camera.project_camera(rays, distort=True)


def _sample(img: NDArray, raw: NDArray) -> NDArray[np.float32]:
    """Bilinear samples of ``img`` at raw pixels ``raw`` (..., 2), border replicated, read from the
    float32 copy of the crop they span (the whole frame's conversion cost a millisecond)."""
    h, w = img.shape
    x0 = min(max(int(np.floor(raw[..., 0].min())) - 2, 0), w - 1)
    y0 = min(max(int(np.floor(raw[..., 1].min())) - 2, 0), h - 1)
    x1 = max(min(int(np.ceil(raw[..., 0].max())) + 3, w), x0 + 1)
    y1 = max(min(int(np.ceil(raw[..., 1].max())) + 3, h), y0 + 1)
    crop = img[y0:y1, x0:x1].astype(np.float32, copy=False)
    return cv2.remap(crop, raw[..., 0] - np.float32(x0), raw[..., 1] - np.float32(y0),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def predicted_corners(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray,
                      covariance: NDArray | None) -> tuple[NDArray, NDArray]:
    """Undistorted corners (4, 2) at the pose, and their 8x8 covariance from the pose's (first
    order, central differences in ``[δθ_w, δp_w]``); zeros without a covariance."""
    R_cw = np.asarray(R_cw, float)
    d = runway.corners_w - np.asarray(position_w, float)  # (4, 3) camera to corner, in w
    X = d @ R_cw.T
    corners = camera.project_camera(X, distort=False)
    if covariance is None:
        return corners, np.zeros((8, 8))
    # C_c^w <- exp([δθ]x) C_c^w, p <- p + δp move X_c = R_cw (X - p) by R_cw [d]x δθ - R_cw δp
    x, y, z = X[:, 0], X[:, 1], X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        du = np.zeros((4, 2, 3))
        du[:, 0, 0], du[:, 0, 2] = camera.fx / z, -camera.fx * x / z**2
        du[:, 1, 1], du[:, 1, 2] = camera.fy / z, -camera.fy * y / z**2
    du[z <= 0] = np.nan  # behind the camera: no image, as the projection says
    skew_d = np.zeros((4, 3, 3))
    skew_d[:, 0, 1], skew_d[:, 0, 2], skew_d[:, 1, 2] = -d[:, 2], d[:, 1], -d[:, 0]
    skew_d -= np.swapaxes(skew_d, 1, 2)
    J = np.concatenate([du @ R_cw @ skew_d, -(du @ R_cw)], axis=2).reshape(8, 6)
    return corners, J @ np.asarray(covariance, float) @ J.T


@dataclass(frozen=True)
class _Prediction:
    """What a predicted pose says of one frame: the pose, the undistorted corners (4, 2) with
    their 8x8 covariance, the corners' depths and the pixels per 100 m along the runway."""

    R_cw: NDArray[np.float64]
    position_w: NDArray[np.float64]
    corners: NDArray[np.float64]
    corner_cov: NDArray[np.float64]
    depth: NDArray[np.float64]
    along_px: float
    edges_only: bool = False  # the threshold is out of view: the edges are fitted alone


class LineTracker:
    """Fits the runway's lines near predicted ones in a grey image (raw pixels)."""

    def __init__(self, camera: Camera, runway: Runway, config: DetectorConfig | None = None) -> None:
        self.camera, self.runway = camera, runway
        self.config = config if config is not None else DetectorConfig()
        self.config.validate()
        self._frame_model = _frame_model(self.config)

    # -- the image ------------------------------------------------------------------------
    def grey(self, image: ArrayLike) -> NDArray:
        """The image as one grey channel of the camera's size (its own dtype)."""
        img = np.asarray(image)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.ndim != 2 or img.shape != (self.camera.height, self.camera.width):
            raise InvalidInputError(f"image of shape {img.shape} does not match the camera's "
                                    f"{self.camera.height}x{self.camera.width}")
        return img

    def prepare(self, image: ArrayLike) -> NDArray[np.float32]:
        """Grey and float32, for callers that sample the whole frame."""
        return self.grey(image).astype(np.float32, copy=False)

    # -- tracking -------------------------------------------------------------------------
    def track(self, image: ArrayLike, R_cw: ArrayLike, position_w: ArrayLike,
              covariance: ArrayLike | None = None, prepared: NDArray | None = None) -> Detection:
        """Lines near the ones predicted by the pose ``(R_cw, position_w)`` with its 6x6
        covariance over ``[δθ_w, δp_w]`` (None: search the minimum window)."""
        # the line fits sample strips of it: each converts only its own to float
        img = prepared if prepared is not None else self.grey(image)
        R_cw, p = np.asarray(R_cw, float), np.asarray(position_w, float)
        cam, cfg = self.camera, self.config
        pose = (R_cw, p)
        depth = ((self.runway.corners_w - p) @ R_cw.T)[:, 2]
        if np.any(depth[:2] <= 1.0):
            return not_found(OUT_OF_VIEW, pose=pose)
        corners, corner_cov = predicted_corners(cam, self.runway, R_cw, p,
                                                None if covariance is None else np.asarray(covariance))
        # the threshold out of view (the last metres, over the runway): the edges alone, if
        # the far end is ahead
        edges_only = not np.all(self._inside(distort_ideal(cam, corners[:2])))
        if edges_only and np.any(depth[2:] <= 1.0):
            return not_found(OUT_OF_VIEW, pose=pose)
        if not edges_only and np.linalg.norm(corners[1] - corners[0]) < cfg.min_threshold_width_px:
            return not_found(TOO_SMALL, pose=pose)
        pred = _Prediction(R_cw, p, corners, corner_cov, depth, self.along_px(R_cw, p),
                           edges_only)
        fits: dict[str, LineFit] = {}
        for name in LINE_NAMES[:2] if edges_only else LINE_NAMES:
            fit = self._fit_line(img, name, pred)
            if isinstance(fit, str):
                return not_found(OUT_OF_VIEW if edges_only and fit == TOO_SMALL else fit,
                                 fits, pose)
            fits[name] = fit
        threshold = None if edges_only else fits["threshold"].line
        if threshold is not None and covariance is not None and self._tilted(threshold, pred):
            threshold = None  # the edges stand: the frame is a cross-track and height fix
        lines = RunwayLines(fits["left"].line, fits["right"].line, threshold)
        reason = (_edges_problem(lines, corners, cam.height) if lines.threshold is None
                  else _geometry_problem(lines, corners))
        if reason is not None:
            return not_found(INCONSISTENT, fits, pose)
        quality = min(f.support for f in fits.values())
        return Detection(lines, float(quality), None, fits, pose)

    def _tilted(self, threshold: ImageLine, pred: _Prediction) -> bool:
        """Whether the fitted threshold's angle is further than ``threshold_angle_sigmas`` from
        the predicted one (the line through the predicted threshold corners, whose angle moves
        by ``n·(δc_1 - δc_0) / |c_1 - c_0|``)."""
        k = self.config.threshold_angle_sigmas
        if k <= 0:
            return False
        c0, c1 = pred.corners[0], pred.corners[1]
        d = c1 - c0
        length = float(np.hypot(*d))
        if not length > 0:
            return False
        n = np.array([-d[1], d[0]]) / length
        J = np.concatenate([-n, n]) / length
        var_pred = float(J @ pred.corner_cov[:4, :4] @ J)
        _, s_angle, _ = threshold.for_filter().local_uncertainty()  # what the check was tuned on
        predicted = math.atan2(d[1], d[0])
        direction = math.atan2(threshold.coeffs[0], -threshold.coeffs[1])
        delta = (direction - predicted + math.pi / 2) % math.pi - math.pi / 2
        return abs(delta) > k * math.sqrt(s_angle**2 + var_pred)

    def _segment(self, name: str, pred: _Prediction) -> tuple[NDArray, NDArray, NDArray]:
        """Start, end and outward unit normal of line ``name`` in undistorted pixels.

        Edges run from the threshold corner toward the far corner (cut at the image border when
        the far corner is behind the camera); the outward normal points away from the runway."""
        cam, corners, depth = self.camera, pred.corners, pred.depth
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
                    px = cam.project(X, pred.R_cw, pred.position_w, distort=False)[0]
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

    def _inside(self, raw: NDArray, margin: float = 2.0) -> NDArray[np.bool_]:
        return self.camera.in_image(raw, margin)

    def _entry(self, a: NDArray, b: NDArray) -> float | None:
        """The fraction of the segment ``a b`` (undistorted) at which it enters the image from
        ``a``'s side (None: it never does), found on raw pixels by bisection."""
        s = np.linspace(0.0, 1.0, 257)
        inside = self._inside(distort_ideal(self.camera, a + s[:, None] * (b - a)))
        if not inside.any():
            return None
        k = int(np.argmax(inside))
        if k == 0:
            return 0.0
        lo, hi = s[k - 1], s[k]
        for _ in range(20):
            mid = (lo + hi) / 2
            if self._inside(distort_ideal(self.camera, (a + mid * (b - a))[None]))[0]:
                hi = mid
            else:
                lo = mid
        return float(hi)

    def _fit_line(self, img: NDArray, name: str, pred: _Prediction) -> LineFit | str:
        cam, cfg = self.camera, self.config
        a, b, normal = self._segment(name, pred)
        # the part of the segment inside the image (undistorted; clipped on raw pixels below):
        # from the threshold corner, or where the edge enters the image when that is out of view
        length = float(np.hypot(*(b - a)))
        start = self._entry(a, b) if pred.edges_only else 0.0
        if start is None:
            return TOO_SMALL
        usable = (1.0 - start) * length - 2 * cfg.corner_margin_px
        if usable < 4.0:
            return TOO_SMALL
        # short lines (far away) are sampled more densely, down to a profile per pixel
        spacing = cfg.threshold_spacing_px if name == "threshold" else cfg.sample_spacing_px
        n = int(min(cfg.max_profiles, max(min(16, 2 * usable), usable / spacing)))
        s = (start + cfg.corner_margin_px / length
             + (usable / length) * (np.arange(n) + 0.5) / n)
        centres = a + s[:, None] * (b - a)
        sigma = self._normal_sigma(name, s, normal, pred.corner_cov)
        # never so wide that the window reaches the runway's other features (centreline,
        # touchdown bars, the shoulder's far side): a prior that uncertain needs acquisition
        half = np.clip(cfg.search_sigmas * sigma + 1.5, cfg.min_search_px, cfg.max_search_px)
        scale = self._feature_scale(name, s, pred)
        if name != "threshold":  # the threshold's candidates are told apart by their bands
            half = np.minimum(half, np.maximum(cfg.feature_fraction * scale, 2.0))
        reach = float(half.max()) + (14.0 if name == "threshold" else 4.0)  # + the bands
        steps = np.arange(-reach, reach + 1e-9, cfg.step_px)
        grid = centres[:, None, :] + steps[None, :, None] * normal  # (n, m, 2) ideal
        raw = distort_ideal(cam, grid.reshape(-1, 2)).reshape(grid.shape).astype(np.float32)
        valid = cam.in_image(raw)
        window = (np.abs(steps)[None, :] <= half[:, None]) & valid
        # the derivative's border is meaningless where the profile left the image
        window &= np.all(valid, axis=1)[:, None] | (np.abs(steps)[None, :] <= half[:, None])
        prof = Profiles.across(_sample(img, raw), window, steps, cfg)
        need = max(min(cfg.min_inliers, n // 2), cfg.min_inlier_fraction * n)
        if name == "threshold":  # bars 30 m long (Annex 14)
            found = self._threshold_points(prof, centres, normal, s, np.hypot(sigma, 0.5), need,
                                           scale * 30.0 / 50.0)
        else:  # scale: pixels per runway width
            found = self._edge_points(prof, centres, normal, need,
                                      self._across_edge(name, s, pred) * cfg.edge_stripe_m
                                      / (2.0 * self.runway.half_width))
        if isinstance(found, str):
            return found
        points, inliers, values, stripes, flank, widths, inward = found
        # bias floor: the markings' blur grows as they shrink (px per 100 m along the runway)
        kind = 1 if name == "threshold" else 0
        unresolved = cfg.unresolved_bias[kind] / max(pred.along_px, 0.1) ** 2
        floor = math.hypot(cfg.offset_floor_px[kind], unresolved)
        end_floor = math.hypot(cfg.end_floor_px, unresolved)
        # refit once on everything near the inliers' line (RANSAC's inliers are of a 2-point
        # line); the first fit's covariance is never used
        first = fit_line(points[inliers], 1.0)
        close = np.abs(first.distance(points)) <= 2.5 * max(self._point_sigma(points[inliers],
                                                                               first), 0.1)
        if close.sum() >= min(cfg.min_inliers, n // 2) and not np.array_equal(close, inliers):
            inliers = close
            first = fit_line(points[inliers], 1.0)
        contrast = median(np.abs(values[inliers]))
        faded = (cfg.min_gradient / max(contrast, 1e-3)) ** 2
        terms = self._scatter_terms(points[inliers], first)
        drifts = (stripe_drifts(cfg, widths[inliers], inward[inliers], points[inliers]
                                @ np.array([-first.coeffs[1], first.coeffs[0]]))
                  if name != "threshold" else None)
        frame = self._frame_covariance(first, name, flank, faded, pred.along_px, terms, drifts)
        if cfg.filter_covariance == "frame":
            for_filter = frame * cfg.filter_frame_scale**2
        else:
            for_filter = self._fit_with_covariance(
                points[inliers], first, math.hypot(floor, cfg.contrast_offset_px[kind] * faded),
                math.hypot(end_floor, cfg.contrast_end_px[kind] * faded), terms).cov
        line = ImageLine(first.coeffs, frame, for_filter)
        return LineFit(line, points, inliers, n, contrast, float(np.mean(stripes[inliers])),
                       flank, widths, inward)

    def _edge_points(self, prof: Profiles, centres: NDArray, normal: NDArray, need: float,
                     stripe_px: NDArray | None = None):
        """Edge points, one per profile, the RANSAC inliers, the points' gradients and stripe
        flags, the flank they came from (:attr:`LineFit.flank`), each point's predicted
        stripe width (px, 0 where ``stripe_px`` is None) and how far inward it may lie
        (:attr:`LineFit.inward_px`).

        Markings are bright paint: first the boundary where the image darkens outward (the outer
        side of an edge stripe), then either polarity with the majority kept (no markings)."""
        cfg = self.config
        # brightening outward (the second pass's majority): a bright stripe's inner flank where
        # its outer one is too faint to count (a shoulder nearly as bright as the stripe, in
        # haze), which the stripe model turns into the outer side, then the flank itself; at
        # 640 px in 6 km visibility the edges were taken 0.9 px inward in three frames of four
        # 0.6-1.2 km out
        passes = ((-1, True), (0, True), (0, False)) if cfg.inner_flank_stripes else \
            ((-1, True), (0, False))
        for polarity, ridge in passes:
            rows, ks = prof.peaks(polarity)
            side = polarity
            if polarity == 0 and len(rows):
                majority = np.sign(median(prof.grad[rows, ks]))
                keep = np.sign(prof.grad[rows, ks]) == majority
                rows, ks = rows[keep], ks[keep]
                if ridge and majority < 0:
                    continue  # the raw peaks follow
                side = 1 if ridge else 0
            if len(rows) < need:
                continue
            offsets, stripes, lone = prof.boundary(rows, ks, side,
                                                   None if stripe_px is None else stripe_px[rows])
            points = centres[rows] + offsets[:, None] * normal
            inliers = ransac_line(points, cfg, np.random.default_rng(len(points)))
            if inliers.sum() >= need:
                flank = {-1: "outer", 1: "inner"}.get(side, "either")
                widths = np.zeros(len(rows)) if stripe_px is None else stripe_px[rows]
                # raw peaks where the image brightens outward: a stripe's inner flank
                inward = np.where(lone | (side == 0 and majority > 0), widths, 0.0)
                return points, inliers, prof.grad[rows, ks], stripes, flank, widths, inward
        return LOW_CONTRAST if len(rows) < need else INCONSISTENT

    def _threshold_points(self, prof: Profiles, centres: NDArray, normal: NDArray, s: NDArray,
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
            offsets, stripes, _ = prof.boundary(rows, ks, -1, bars_px[rows], width_free=True)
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
                inl[idx] = ransac_line(points[idx], cfg, rng)
                if inl.sum() < need_candidate:
                    break
                free &= ~inl
                uniq = np.unique(rows[inl])
                if len(uniq) < need_candidate:
                    continue
                # the bars' band against the band outside, the support, and the prior
                z = median(offsets[inl] / np.maximum(sigma[rows[inl]], 0.3))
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
                        stripes[mask], "outer", bars_px[rows[mask]], np.zeros(mask.sum()))
        return self._edge_points(prof, centres, normal, need, bars_px)

    def along_px(self, R_cw: NDArray, position_w: NDArray) -> float:
        """Pixels per 100 m along the runway at the threshold's centre (0 if not in front)."""
        c = self.runway.corners_w
        mid = (c[0] + c[1]) / 2
        along = (c[3] + c[2] - c[0] - c[1]) / 2
        px = self.camera.project(np.stack([mid, mid + 100.0 * along / np.linalg.norm(along)]),
                                 R_cw, position_w, distort=False)
        return float(np.hypot(*(px[1] - px[0]))) if np.all(np.isfinite(px)) else 0.0

    @staticmethod
    def _edge_ends(name: str, corners: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The edge ``name``'s threshold and far corners, then the other edge's."""
        if name == "left":
            return corners[0], corners[3], corners[1], corners[2]
        return corners[1], corners[2], corners[0], corners[3]

    def _across_edge(self, name: str, s: NDArray, pred: _Prediction) -> NDArray:
        """The runway's width in pixels at fractions ``s`` along edge ``name``, measured along
        the edge's normal (the profiles' direction): the other edge's point at the same
        fraction, its distance from this edge's line. A stripe is that much narrower across
        its profile than along the image's row when the edge leans, as near the runway."""
        a, b, a_other, b_other = self._edge_ends(name, pred.corners)
        if not (np.all(np.isfinite(b_other)) and np.all(np.isfinite(b))):
            return self._feature_scale(name, s, pred)
        d = (b - a) / max(float(np.hypot(*(b - a))), 1e-12)
        there = a_other + s[:, None] * (b_other - a_other)
        return np.abs((there - a) @ np.array([-d[1], d[0]]))

    def _feature_scale(self, name: str, s: NDArray, pred: _Prediction) -> NDArray:
        """Pixels per runway width at fractions ``s`` along an edge; for the threshold, pixels
        per 50 m along the runway at its centre."""
        if name == "threshold":
            return np.full(len(s), 0.5 * pred.along_px)
        corners = pred.corners
        a, b, a_other, b_other = self._edge_ends(name, corners)
        if not (np.all(np.isfinite(b_other)) and np.all(np.isfinite(b))):
            return np.full(len(s), float(np.hypot(*(corners[1] - corners[0]))))
        here = a + s[:, None] * (b - a)
        there = a_other + s[:, None] * (b_other - a_other)
        return np.hypot(*(there - here).T)

    def _normal_sigma(self, name: str, s: NDArray, normal: NDArray, corner_cov: NDArray) -> NDArray:
        """σ of the predicted line's displacement along ``normal`` at fractions ``s`` of it,
        from the covariance of its two end corners."""
        i, j = {"left": (0, 3), "right": (1, 2), "threshold": (0, 1)}[name]
        # the displacement at s is n·((1 - s) δc_i + s δc_j): its variance is a quadratic in s
        # with the corners' projected variances and covariance as coefficients
        n = normal
        var_i = float(n @ corner_cov[2 * i:2 * i + 2, 2 * i:2 * i + 2] @ n)
        var_j = float(n @ corner_cov[2 * j:2 * j + 2, 2 * j:2 * j + 2] @ n)
        cov_ij = float(n @ corner_cov[2 * i:2 * i + 2, 2 * j:2 * j + 2] @ n)
        if not (math.isfinite(var_j) and math.isfinite(cov_ij)):  # the far corner behind
            return np.full(len(s), math.sqrt(max(var_i, 0.0)))
        var = (1 - s) ** 2 * var_i + 2.0 * s * (1 - s) * cov_ij + s**2 * var_j
        return np.sqrt(np.maximum(var, 0.0))

    def scatter_line(self, fit: LineFit) -> ImageLine:
        """``fit``'s line with the covariance its inlier points' scatter alone gives (the
        robust spread inflated for their correlation, :meth:`_fit_with_covariance` without the
        floors): the part of the stated covariance the points themselves show."""
        points = fit.points[fit.inliers]
        return self._fit_with_covariance(points, fit_line(points, 1.0), 0.0, 0.0)

    def _point_sigma(self, points: NDArray, line: ImageLine) -> float:
        r = line.distance(points)
        return 1.4826 * median(np.abs(r - median(r)))

    def _fit_with_covariance(self, points: NDArray, unit: ImageLine, offset_floor: float,
                             end_floor: float, terms: tuple | None = None) -> ImageLine:
        """TLS line with the covariance of correlated, biased point errors: the robust residual
        spread, inflated by sqrt(correlation length / spacing); then, about the decoupling point,
        ``offset_floor`` px added to the offset and ``end_floor`` px at the segment's ends to the
        angle (edge-location biases the scatter does not show). ``terms``:
        :meth:`_scatter_terms` of ``points`` and ``unit`` where already known."""
        scale, half_length, J = terms if terms is not None else self._scatter_terms(points, unit)
        extra = np.diag([(end_floor / half_length) ** 2, offset_floor**2])
        return ImageLine(unit.coeffs, unit.cov * scale**2 + J @ extra @ J.T)

    def _frame_covariance(self, unit: ImageLine, name: str, flank: str, faded: float,
                          along_px: float, terms: tuple, drifts: NDArray | None
                          ) -> NDArray[np.float64]:
        """The (theta, rho) covariance of the line's error in this frame
        (:attr:`DetectorConfig.frame_scatter_scale` and the ``frame_*`` terms after it), for
        the inliers' TLS fit ``unit`` with their :meth:`_scatter_terms` ``terms``: ``faded`` is
        ``(min_gradient / contrast)²``, ``along_px`` the predicted pixels per 100 m along the
        runway at the threshold, ``drifts`` an edge's :func:`stripe_drifts`."""
        scale, half_length, J = terms
        _, s_angle, s_offset = unit.local_uncertainty()
        var_offset, var_angle = _variances(self._frame_model, name == "threshold",
                                           flank == "outer", scale * s_offset, scale * s_angle,
                                           half_length, faded, along_px, drifts)
        return J @ np.diag([float(var_angle), float(var_offset)]) @ J.T

    def _scatter_terms(self, points: NDArray, unit: ImageLine
                       ) -> tuple[float, float, NDArray[np.float64]]:
        """For the TLS fit ``unit`` of ``points`` (its covariance for unit point noise): the
        scale of its covariance (the points' robust σ, inflated by sqrt(correlation length /
        spacing)), the points' half-length about the point where angle and offset decouple, and
        the Jacobian of (theta, rho) in (angle, offset at that point)."""
        sigma = max(self._point_sigma(points, unit), 0.05)
        spacing = (median(np.hypot(*np.diff(points, axis=0).T))
                   if len(points) > 1 else 1.0)
        inflation = math.sqrt(max(1.0, self.config.correlation_px / max(spacing, 1e-6)))
        # the decoupling point does not move with the covariance's scale: the unit fit's
        point, _, _ = unit.local_uncertainty()
        tangent = np.array([-unit.coeffs[1], unit.coeffs[0]])
        half_length = max(float(np.max(np.abs((points - point) @ tangent))), 1.0)
        t = float(point @ tangent)
        J = np.array([[1.0, 0.0], [t, 1.0]])  # (angle, offset at point) -> (theta, rho)
        return sigma * inflation, half_length, J


def stripe_drifts(config: DetectorConfig, stripe_px: ArrayLike, inward_px: ArrayLike,
                  along_line_px: ArrayLike) -> NDArray[np.float64]:
    """How an edge's side stripe moves its points, carried through the line's least-squares
    fit: ``(thin offset, thin tilt, inner offset, inner tilt)``, each drift's mean (px, the
    offset at the points' centre) and its slope along the line (rad; ``along_line_px`` the
    points' positions along it), per unit of the drift; zeros for no points. ``stripe_px``:
    the stripe's predicted width at each point, ``inward_px``: how far inward each may lie
    (:attr:`LineFit.inward_px`; px).

    - A stripe thinner than the noise resolves drifts outward by ``max(0, thin_stripe_px -
      w)``. Under about 0.35 px its blurred profile is, to first order, a shift of the step
      beside it, and the stripe model, which holds the stripe brighter than the pavement, lets
      the boundary move outward but not inward: by about 0.9 times this on rendered
      approaches at both resolutions, most at the far end, where the stripe is thinnest.
    - A lone inner-flank peak, which stands for the boundary itself, lies inward by up to the
      stripe's width (``inward_px``): edges from an inner flank lie inward by 0.6-1.0 of it in
      haze.

    docs/BENCHMARKS.md, seventeenth session."""
    w = np.asarray(stripe_px, float)
    out = np.zeros(4)
    if not w.size:
        return out
    u = np.asarray(along_line_px, float)
    out[:2] = _through_fit(np.maximum(config.thin_stripe_px - w, 0.0), u)
    out[2:] = _through_fit(np.asarray(inward_px, float), u)
    return out


def _through_fit(drift: NDArray, along_line_px: NDArray) -> tuple[float, float]:
    """What points moved across their line by ``drift`` do to its least-squares fit: the
    offset at their centre (the drift's mean) and the tilt (its slope along the line)."""
    u = along_line_px - along_line_px.mean()
    spread = float(u @ u)
    return float(drift.mean()), float(drift @ u / spread) if spread > 0 else 0.0


def frame_error_variances(config: DetectorConfig, threshold: ArrayLike, outer: ArrayLike,
                          scatter_offset_px: ArrayLike, scatter_angle: ArrayLike,
                          half_length_px: ArrayLike, faded: ArrayLike, along_px: ArrayLike,
                          drifts: ArrayLike | None = None
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The variances of a line's offset (px², at the point where it decouples from the angle)
    and angle (rad²) in one frame, by :attr:`DetectorConfig.frame_scatter_scale` and the
    ``frame_*`` terms after it; element-wise over lines: ``threshold`` (the threshold, else an
    edge), ``outer`` (an edge fitted from its stripe's outer flank), the scatter's σ of offset
    and angle (inflated for the points' correlation), the points' half-length about the
    decoupling point, ``faded`` = ``(min_gradient / contrast)²``, the pixels per 100 m along
    the runway at the threshold and an edge's :func:`stripe_drifts` (the last axis; None: no
    drift; the threshold's are not used)."""
    return _variances(_frame_model(config), threshold, outer, scatter_offset_px, scatter_angle,
                      half_length_px, faded, along_px, drifts)


def _variances(m: dict[str, NDArray[np.float64]], threshold: ArrayLike, outer: ArrayLike,
               scatter_offset_px: ArrayLike, scatter_angle: ArrayLike, half_length_px: ArrayLike,
               faded: ArrayLike, along_px: ArrayLike, drifts: ArrayLike | None = None
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`frame_error_variances` with the configuration's model as :func:`_frame_model`'s
    arrays."""
    kind = np.asarray(threshold, bool).astype(int)
    fading = np.where(kind == 1, 2, np.where(np.asarray(outer, bool), 0, 1))
    faded = np.asarray(faded, float)
    unresolved = m["unresolved"][kind] / np.maximum(np.asarray(along_px, float), 0.1) ** 2
    d = np.zeros(4) if drifts is None else np.asarray(drifts, float)
    # an edge's drifts, each scaled by its factor: (thin offset, thin tilt, inner ..., ...)
    d = np.where((kind == 0)[..., None], d, 0.0) * m["drift"]
    var_offset = ((m["scale"][kind, 0] * np.asarray(scatter_offset_px, float)) ** 2
                  + m["offset"][kind] ** 2 + unresolved**2
                  + (m["contrast_offset"][fading] * faded) ** 2
                  + d[..., 0] ** 2 + d[..., 2] ** 2)
    var_angle = ((m["scale"][kind, 1] * np.asarray(scatter_angle, float)) ** 2
                 + m["angle"][kind] ** 2 + d[..., 1] ** 2 + d[..., 3] ** 2
                 + (m["end"][kind] ** 2 + unresolved**2 + (m["contrast_end"][fading] * faded) ** 2)
                 / np.asarray(half_length_px, float) ** 2)
    return var_offset, var_angle


def _frame_model(config: DetectorConfig) -> dict[str, NDArray[np.float64]]:
    """``config``'s frame model as arrays (a tracker keeps them: it fits three lines a frame)."""
    return {"scale": np.asarray(config.frame_scatter_scale, float).reshape(2, 2),
            "offset": np.asarray(config.frame_offset_px, float),
            "end": np.asarray(config.frame_end_px, float),
            "angle": np.asarray(config.frame_angle_rad, float),
            "unresolved": np.asarray(config.frame_unresolved_px, float),
            "contrast_offset": np.asarray(config.frame_contrast_offset_px, float),
            "contrast_end": np.asarray(config.frame_contrast_end_px, float),
            "drift": np.asarray(config.frame_thin_px + config.frame_inner_px, float)}


def _edges_problem(lines: RunwayLines, corners: NDArray, height: int) -> str | None:
    """Why two fitted edges cannot be a runway's seen from its last metres (None: they can)."""
    vp = lines.left.intersect(lines.right)
    if abs(vp[2]) < 1e-12:
        return "the edges are parallel in the image"
    v = vp[:2] / vp[2]
    predicted = np.cross(np.append(corners[0], 1.0), np.append(corners[3], 1.0))
    predicted = np.cross(predicted, np.cross(np.append(corners[1], 1.0), np.append(corners[2], 1.0)))
    if v[1] > height:
        return "the edges converge below the image"
    if abs(predicted[2]) > 1e-12 and np.linalg.norm(v - predicted[:2] / predicted[2]) > 50:
        return "the edges meet far from the predicted vanishing point"
    return None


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
