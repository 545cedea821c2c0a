"""Grey-level profiles across a predicted line: derivative peaks, painted stripes, bands, RANSAC.

The measurement under :class:`vision.detect.tracker.LineTracker` (see the package docstring)."""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.ndimage import correlate1d

from vision.detect.detection import DetectorConfig


@functools.lru_cache(maxsize=8)
def _derivative_kernel(sigma: float) -> NDArray[np.float64]:
    """The correlation weights of :func:`scipy.ndimage.gaussian_filter1d` with ``order=1`` (its
    radius, 4σ), built once: building them cost a fifth of a millisecond a frame."""
    radius = int(4.0 * sigma + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 * x**2 / sigma**2)
    phi /= phi.sum()
    return (-x / sigma**2 * phi)[::-1].copy()


class Profiles:
    """Grey-level profiles across a line (rows), their derivative and its peaks."""

    @classmethod
    def across(cls, profile: NDArray, window: NDArray, steps: NDArray, cfg: DetectorConfig
               ) -> Profiles:
        """Profiles sampled every ``cfg.step_px`` at ``steps``, their derivative that of a
        Gaussian of ``cfg.derivative_sigma_px`` (DN per pixel)."""
        grad = correlate1d(profile, _derivative_kernel(cfg.derivative_sigma_px / cfg.step_px),
                           axis=1, mode="nearest") / cfg.step_px
        return cls(profile, grad, window, steps, cfg)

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
        share = self.cfg.relative_peak if relative is None else relative
        rows = np.empty(len(self.grad) * per_row, np.int64)
        ks = np.empty_like(rows)
        n = _strongest_peaks(self.grad, self.window, polarity, per_row, share,
                             np.ascontiguousarray(self._gradient_floor(), dtype=np.float64),
                             rows, ks)
        return rows[:n], ks[:n]

    def _gradient_floor(self) -> NDArray[np.float64]:
        """Per profile, the least gradient a peak needs: ``floor_noise_factor`` times the
        profile's own gradient noise (:attr:`noise`), between half of ``min_gradient`` and
        ``min_gradient``. Haze attenuates the markings and the terrain's texture alike: with one
        absolute floor the side stripes' dark outer flank fell below it beyond 1 km in 6 km
        visibility and the bright inner flank was taken, 0.7 px inward; where the texture is busy
        (clear air, far away) the floor stays whole, so that the texture's own peaks do not
        count."""
        k = self.cfg.floor_noise_factor
        base = self.cfg.min_gradient
        if k <= 0:
            return np.full(len(self.grad), base)
        return np.clip(k * self.noise, 0.5 * base, base)

    @functools.cached_property
    def noise(self) -> NDArray[np.float64]:
        """Per profile, the gradient's noise in its window (DN per pixel, inf where the window
        is empty): 1.4826 × the median |gradient|, the σ of Gaussian noise; the sensor's and
        the texture's, which the window's one or two edges barely move."""
        return 1.4826 * _window_medians(self.grad, self.window)

    def boundary(self, rows: NDArray, ks: NDArray, polarity: int,
                 stripe_px: NDArray | None = None, width_free: bool = False
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
        """The boundary's offsets at peaks ``ks`` of profiles ``rows``: the peak itself
        (sub-pixel), or for a bright stripe that the blur does not resolve, the stripe's outer
        side. ``polarity`` -1: the peaks are where the image darkens outward (a stripe's outer
        flank); +1: where it brightens outward (its inner flank, taken where the outer one is
        too faint: a shoulder nearly as bright as the stripe, in haze); 0: the peaks as they are.

        An unresolved stripe (narrower than ``2σ``, the blur) is a ridge whose flanks' peaks
        lie about ``σ`` either side of its centre, wherever its sides are; so the boundary is the
        stripe's centre (the crest of the unsmoothed profile between the flanks: smoothing, like
        the derivative's zero crossing, moves it toward the brighter side of a step under the
        stripe) plus half the stripe's width ``stripe_px`` (from the markings' standard size and
        the predicted scale). A resolved stripe's outer flank is the boundary itself. A dark
        band outside (a stopway, a shoulder) is never taken for the stripe. A peak with no
        flank of the other sign within reach is the boundary itself, but for an inner flank
        with :attr:`DetectorConfig.lone_inner_flank_model` (:meth:`_lone_inner_flanks`).

        Returns the offsets, the stripe flags (the outer flank's paint, for acquisition's
        score) and which inner-flank peaks stand for the boundary themselves (lone, not
        modelled: they lie inward by up to the stripe's width)."""
        n = len(rows)
        offsets, centre = np.empty(n), np.empty(n)
        j, c = np.empty(n, np.int64), np.empty(n, np.int64)
        ridge = np.zeros(n, bool)
        # the other flank: a peak of the other sign within the blur's reach, inward of an
        # outer flank (polarity -1) or outward of an inner one (+1), nearest first; the
        # stripe's crest between them
        _flanks(self.grad, self.profile, self.any_peak, self.steps, self.dt,
                np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(ks, np.int64),
                polarity, self.reach, offsets, j, c, ridge, centre)
        flags = ridge
        modelled = polarity > 0 and stripe_px is not None and self.cfg.lone_inner_flank_model
        lone = ~ridge if polarity > 0 and not modelled else np.zeros(n, bool)
        if modelled and not ridge.all():
            self._lone_inner_flanks(rows, ks, np.asarray(stripe_px, float), ridge, offsets)
        if polarity == 0 or not ridge.any():
            return offsets, flags, lone
        r, cc = rows[ridge], c[ridge]
        centre = centre[ridge]
        mag, dt = np.abs(self.grad), self.dt
        width = (np.zeros(len(rows)) if stripe_px is None else np.asarray(stripe_px))[ridge]
        unresolved = width < 2.0 * self.sigma
        idx = np.flatnonzero(ridge)[unresolved]
        offsets[idx] = self._stripe_fit(r[unresolved], cc[unresolved], width[unresolved],
                                        centre[unresolved] + width[unresolved] / 2.0, width_free)
        if polarity > 0:  # a resolved stripe's boundary is its outer flank, the partner
            resolved = np.flatnonzero(ridge)[~unresolved]
            rj, jj = rows[resolved], j[resolved]
            offsets[resolved] = self.steps[jj] + _vertex(mag[rj, jj - 1], mag[rj, jj],
                                                         mag[rj, jj + 1]) * dt
            # the stripe share is evidence of the outer flank's paint; an inner flank whose
            # outer one is too faint to count is not (acquisition scores by it)
            flags = np.zeros(len(rows), bool)
        return offsets, flags, lone

    def _lone_inner_flanks(self, rows: NDArray, ks: NDArray, stripe_px: NDArray,
                           ridge: NDArray, offsets: NDArray) -> None:
        """The stripe's outer side at inner-flank peaks ``ks`` that no outer flank partners
        (``~ridge``; ``offsets`` updated in place; :attr:`DetectorConfig.lone_inner_flank_model`).
        Where the shoulder is nearly as bright as the stripe (haze) its outer flank falls under
        the peak floor, but the inner flank's peak is not the boundary: in 6 km visibility 1-3
        km out such edges lay 0.6-0.9 px inward. A stripe the blur does not resolve has its
        crest about the blur's σ beyond the inner flank's peak: the stripe model
        (:meth:`_stripe_fit`) is fitted about there (the profile's own maximum would wander over
        a shoulder as bright as the stripe). A resolved stripe's outer side is its width beyond
        its inner flank."""
        plain = np.flatnonzero(~ridge)
        width = stripe_px[plain]
        resolved = width >= 2.0 * self.sigma
        offsets[plain[resolved]] += width[resolved]
        idx = plain[~resolved]
        if len(idx):
            crests = np.minimum(ks[idx] + round(self.sigma / self.dt), self.profile.shape[1] - 1)
            offsets[idx] = self._stripe_fit(rows[idx], crests, width[~resolved],
                                            self.steps[crests] + width[~resolved] / 2.0)

    #: the stripe model's grids: blur σ (px) and the boundary's offset from the crest (px)
    _FIT_SIGMAS = (0.5, 0.75, 1.0, 1.3)
    _FIT_OFFSETS = np.arange(-1.0, 2.0 + 1e-9, 0.05)

    def _stripe_fit(self, rows: NDArray, crests: NDArray, widths: NDArray, first: NDArray,
                    width_free: bool = False) -> NDArray[np.float64]:
        """The outer side of an unresolved stripe, fitted: each profile about its crest is
        modelled as a step at the boundary ``t0`` (pavement inside, whatever is outside, with
        its own slope) plus a stripe of the known width over ``[t0 - W, t0]``, blurred by a
        Gaussian of σ; the levels and the slope are linear (least squares), ``t0`` and σ
        searched on a grid. The slope is for a shoulder narrower than the window, brighter
        than the ground beyond it: taken as level, the outside pulled the step outward, by
        0.13 px on average and 0.23 px at a far runway's far end. The crest alone is
        pulled toward the brighter side of the step; the model is not. ``first`` (crest + W/2)
        is kept where the window leaves the profile. ``width_free`` searches the width too
        (0.5 to 2 times ``widths``: the threshold bars run into the designation), another
        width taken only where it leaves less than ``threshold_width_margin`` of the nominal
        one's residual (:class:`DetectorConfig`)."""
        half = 6  # samples either side of the crest (3 px)
        m = self.profile.shape[1]
        ok = (crests - half >= 0) & (crests + half < m)
        out = first.copy()
        if not ok.any():
            return out
        rows, crests, widths = rows[ok], crests[ok], widths[ok]
        win = self.profile[rows[:, None], crests[:, None] + np.arange(-half, half + 1)[None, :]]
        crest_t = self.steps[crests]
        win = np.ascontiguousarray(win, dtype=np.float64)
        margin = self.cfg.threshold_width_margin
        if not width_free:  # an edge's stripe
            best_res, best_t0 = self._fit_widths(win, widths, (1.0,), half,
                                                 self.cfg.stripe_level_tolerance_dn)
        elif margin >= 1.0:
            best_res, best_t0 = self._fit_widths(win, widths, (0.5, 0.75, 1.0, 1.5, 2.0), half)
        else:
            best_res, best_t0 = self._fit_widths(win, widths, (1.0,), half)
            res, t0 = self._fit_widths(win, widths, (0.5, 0.75, 1.5, 2.0), half)
            other = res < margin * best_res
            best_res[other], best_t0[other] = res[other], t0[other]
        fitted = np.isfinite(best_res)
        good = np.flatnonzero(ok)[fitted]
        out[good] = crest_t[fitted] + best_t0[fitted]
        return out

    def _fit_widths(self, win: NDArray, widths: NDArray, factors: tuple[float, ...], half: int,
                    level_tolerance: float = 0.0) -> tuple[NDArray, NDArray]:
        """Each profile's least residual over the stripe model of each width factor times
        ``widths`` (the first of equal residuals wins, in the factors' order), each on the
        model of its width to 0.1 px, and that candidate's ``t0``."""
        n = len(win)
        best_res, best_t0 = np.full(n, np.inf), np.zeros(n)
        offsets = np.tile(self._FIT_OFFSETS, len(self._FIT_SIGMAS))  # every σ's candidates
        bins = np.maximum(np.rint(np.outer(factors, widths) * 10.0), 0).astype(np.int64).ravel()
        rows_of = np.tile(np.arange(n, dtype=np.int64), len(factors))
        stripe_rows, basis = _basis_table(half, self.dt, 50 * (int(bins.max()) // 50 + 1))
        _fit_candidates(win, rows_of, bins, basis, stripe_rows, offsets, best_res, best_t0,
                        _level_sigmas(half, self.dt, len(stripe_rows)), level_tolerance)
        return best_res, best_t0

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
        return median(diff) if len(diff) else 0.0


@njit(cache=True)
def _strongest_peaks(grad, window, polarity, per_row, share, floor_row, out_rows, out_ks):
    """:meth:`Profiles.peaks` into ``out_rows`` / ``out_ks`` (row by row, strongest first; the
    first of equal peaks first); returns how many. A peak is a local maximum of the window's
    polarized gradient magnitude (``>=`` its left, ``>`` its right neighbour), not at either end,
    reaching ``share`` of the row's largest and the row's floor."""
    n_rows, m = grad.shape
    mag = np.zeros(m)
    best_k = np.empty(per_row, np.int64)
    best_v = np.empty(per_row)
    n = 0
    for r in range(n_rows):
        top = 0.0
        for t in range(m):
            g = grad[r, t]
            v = abs(g) if polarity == 0 else max(polarity * g, 0.0)
            mag[t] = v if window[r, t] else 0.0
            if mag[t] > top:
                top = mag[t]
        floor = max(share * top, floor_row[r])
        found = 0
        for t in range(1, m - 1):
            v = mag[t]
            if not (v >= mag[t - 1] and v > mag[t + 1] and v >= floor):
                continue
            # insert into the few best, strongest first, after equals
            slot = found
            while slot > 0 and best_v[slot - 1] < v:
                slot -= 1
            if slot >= per_row:
                continue
            last = min(found, per_row - 1)
            for q in range(last, slot, -1):
                best_v[q], best_k[q] = best_v[q - 1], best_k[q - 1]
            best_v[slot], best_k[slot] = v, t
            found = min(found + 1, per_row)
        for q in range(found):
            out_rows[n], out_ks[n] = r, best_k[q]
            n += 1
    return n


@njit(cache=True)
def _window_medians(grad, window):
    """Per row, the median of ``|grad|`` inside ``window`` (inf where the window is empty)."""
    n_rows, m = grad.shape
    out = np.empty(n_rows)
    values = np.empty(m)
    for r in range(n_rows):
        count = 0
        for t in range(m):
            if window[r, t]:
                values[count] = abs(grad[r, t])
                count += 1
        if count == 0:
            out[r] = np.inf
            continue
        # numba's median selects (quickselect) rather than sorts: half the time of a sort
        out[r] = np.median(values[:count])
    return out


@njit(cache=True)
def _vertex1(y0, y1, y2):
    """:func:`_vertex` of one triple, for the kernels."""
    denom = y0 - 2.0 * y1 + y2
    if not abs(denom) > 1e-12:
        return 0.0
    return min(max(0.5 * (y0 - y2) / denom, -0.5), 0.5)


@njit(cache=True)
def _flanks(grad, profile, any_peak, steps, dt, rows, ks, polarity, reach,
            offsets, partner, crest, ridge, centre):
    """The core of :meth:`Profiles.boundary` per peak ``(rows[i], ks[i])``: its sub-sample
    offset; for ``polarity`` ±1 the nearest peak of the other sign within ``reach`` samples
    (``partner``, the peak itself where none), the profile's crest between them (``crest``,
    the first of equal values) at sub-sample ``centre``, and whether they make a stripe
    (``ridge``)."""
    m = grad.shape[1]
    for i in range(rows.shape[0]):
        r, k = rows[i], ks[i]
        offsets[i] = steps[k] + _vertex1(abs(grad[r, k - 1]), abs(grad[r, k]),
                                         abs(grad[r, k + 1])) * dt
        partner[i], crest[i], ridge[i] = k, k, False
        if polarity == 0:
            continue
        floor = max(0.15 * abs(grad[r, k]), 1.0)
        j = k
        for q in range(1, reach + 1):
            idx = k + polarity * q
            if idx < 1 or idx > m - 2:
                continue
            if any_peak[r, idx] and -polarity * grad[r, idx] >= floor:
                j = idx
                break
        has = j != k
        c, best = k, -np.inf
        for q in range(0, reach + 1):
            t = k + polarity * q
            if polarity * (j - t) < 0 or t < 0 or t >= m:
                continue
            if profile[r, t] > best:
                c, best = t, profile[r, t]
        partner[i], crest[i] = j, c
        if has and polarity * (c - k) > 0 and polarity * (j - c) > 0:
            ridge[i] = True
            centre[i] = steps[c] + _vertex1(profile[r, c - 1], profile[r, c],
                                            profile[r, c + 1]) * dt


@njit(cache=True)
def _fit_candidates(win, rows, bins, basis, stripe_rows, offsets, best_res, best_t0,
                    level_sigmas, level_tolerance):
    """For each job ``a``, profile ``win[rows[a]]`` (about its crest) on the stripe model of
    width ``bins[a]`` tenths of a pixel: the candidate ``(σ, t0)`` of least residual, where it
    beats ``best_res`` (``best_t0`` its ``t0``). The residual of the least-squares fit of
    candidate k is ``|y|² - |Q_kᵀ y|²`` (``basis[w, k]`` = ``Q_kᵀ``, 4 x n), and a candidate whose
    stripe level (``stripe_rows[w, k] · y``) is not above the pavement's, less
    ``level_tolerance`` times its σ per unit noise (``level_sigmas[w, k]``), is out. In numpy
    the same was one matrix product per width and a dozen calls around each."""
    n_t = win.shape[1]
    for a in range(rows.shape[0]):
        r, w = rows[a], bins[a]
        yy = 0.0
        for t in range(n_t):
            yy += win[r, t] * win[r, t]
        for k in range(basis.shape[1]):
            level = 0.0
            for t in range(n_t):
                level += stripe_rows[w, k, t] * win[r, t]
            # a stripe is brighter than the pavement inside
            if level <= -level_tolerance * level_sigmas[w, k]:
                continue
            c0 = c1 = c2 = c3 = 0.0
            for t in range(n_t):
                y = win[r, t]
                c0 += basis[w, k, 0, t] * y
                c1 += basis[w, k, 1, t] * y
                c2 += basis[w, k, 2, t] * y
                c3 += basis[w, k, 3, t] * y
            res = yy - (c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3)
            if res < best_res[r]:
                best_res[r] = res
                best_t0[r] = offsets[k]


@functools.lru_cache(maxsize=8)
def _basis_table(half: int, dt: float, n_widths: int) -> tuple[NDArray, NDArray]:
    """:func:`_stripe_basis` of the widths 0, 0.1, ..., (``n_widths`` - 1) / 10 px (0 as
    0.05), stacked: (w, k, n) and (w, k, 3, n). Built once (~50 ms for 5 px)."""
    parts = [_stripe_basis(max(w / 10.0, 0.05), half, dt) for w in range(n_widths)]
    return (np.ascontiguousarray(np.stack([p[0] for p in parts])),
            np.ascontiguousarray(np.stack([p[1] for p in parts])))


@functools.lru_cache(maxsize=8)
def _level_sigmas(half: int, dt: float, n_widths: int) -> NDArray[np.float64]:
    """The stripe level's σ per unit of the samples' noise, per width and candidate (w, k):
    the norm of its row of the pseudo-inverse (:func:`_basis_table`)."""
    stripe_rows, _ = _basis_table(half, dt, n_widths)
    return np.ascontiguousarray(np.sqrt(np.sum(stripe_rows**2, axis=-1)))


def _stripe_basis(width: float, half: int, dt: float) -> tuple[NDArray, NDArray]:
    """For every candidate ``(σ, t0)`` (σ-major, :attr:`Profiles._FIT_SIGMAS` by
    :attr:`Profiles._FIT_OFFSETS`), the stripe level's row of the pseudo-inverse (k, n) and the
    transpose of an orthonormal basis of the stripe model's columns (k, 4, n),
    ``[1, Φ((t - t0)/σ), Φ((t - t0 + W)/σ) - Φ((t - t0)/σ), (t - t0) Φ((t - t0)/σ)]``."""
    from scipy.special import ndtr

    t = np.arange(-half, half + 1) * dt
    t0 = np.tile(Profiles._FIT_OFFSETS, len(Profiles._FIT_SIGMAS))[:, None]
    sigma = np.repeat(Profiles._FIT_SIGMAS, len(Profiles._FIT_OFFSETS))[:, None]
    step = ndtr((t[None, :] - t0) / sigma)
    stripe = ndtr((t[None, :] - t0 + width) / sigma) - step
    ramp = (t[None, :] - t0) * step  # the ground outside need not be level (a shoulder's end)
    B = np.stack([np.ones_like(step), step, stripe, ramp], axis=-1)  # (k, n, 4)
    Q = np.linalg.qr(B)[0]  # (k, n, 4)
    return (np.ascontiguousarray(np.linalg.pinv(B)[:, 2, :]),
            np.ascontiguousarray(Q.transpose(0, 2, 1)))


def median(values: NDArray) -> float:
    """The median of a small array (NaN when empty): :func:`numpy.median` spends ~50 µs a call
    on generality, and a frame's fits call it two dozen times."""
    a = np.sort(np.asarray(values, dtype=float), axis=None)
    n = a.size
    return 0.5 * float(a[(n - 1) // 2] + a[n // 2]) if n else math.nan


def _vertex(y0: NDArray, y1: NDArray, y2: NDArray) -> NDArray[np.float64]:
    """Sub-sample positions of the extrema of three samples (parabolas' vertices), in [-½, ½]."""
    denom = y0 - 2 * y1 + y2
    ok = np.abs(denom) > 1e-12
    return np.clip(np.where(ok, 0.5 * (y0 - y2) / np.where(ok, denom, 1.0), 0.0), -0.5, 0.5)


def ransac_line(points: NDArray, cfg: DetectorConfig, rng: np.random.Generator) -> NDArray[np.bool_]:
    """Inliers of the two-point line with the most points within the threshold."""
    n = len(points)
    if n < 2:
        return np.zeros(n, bool)
    i = rng.integers(0, n, cfg.ransac_iterations)
    j = rng.integers(0, n, cfg.ransac_iterations)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    best = _best_pair(pts, i, j, cfg.ransac_threshold_px)
    if best < 0:
        return np.zeros(n, bool)
    d = pts[j[best]] - pts[i[best]]
    normal = np.array([-d[1], d[0]]) / math.hypot(d[0], d[1])
    return np.abs((pts - pts[i[best]]) @ normal) <= cfg.ransac_threshold_px


@njit(cache=True)
def _best_pair(points, i, j, threshold):
    """The draw ``k`` whose line through ``points[i[k]]`` and ``points[j[k]]`` (distinct, apart)
    has the most points within ``threshold``, the first of equals (-1: none)."""
    best, best_count = -1, -1
    for k in range(i.shape[0]):
        a, b = i[k], j[k]
        if a == b:
            continue
        dx, dy = points[b, 0] - points[a, 0], points[b, 1] - points[a, 1]
        norm = math.hypot(dx, dy)
        if not norm > 1e-9:
            continue
        nx, ny = -dy / norm, dx / norm
        count = 0
        for m in range(points.shape[0]):
            if abs((points[m, 0] - points[a, 0]) * nx + (points[m, 1] - points[a, 1]) * ny) <= threshold:
                count += 1
        if count > best_count:
            best, best_count = k, count
    return best
