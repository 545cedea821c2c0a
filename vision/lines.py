"""Image lines: the paper's slope form, a homogeneous form, and fitting with uncertainty.

The paper writes an image line as ``r + k c + q = 0`` (eq. 4), row ``r`` and column ``c``. That form
cannot hold a vertical image line (``dc = 0``: ``k`` is infinite), which is what a runway edge looks
like from the centreline at zero roll. :class:`ImageLine` therefore stores the homogeneous form

    a u + b v + c = 0,   a = cos(theta), b = sin(theta), c = -rho,   rho >= 0,

with ``u`` the column and ``v`` the row (OpenCV order) and the normal pointing from the image
origin toward the line (Hough's convention), and converts to and from the paper's form,
``k = a / b`` and ``q = c / b``, where that exists. The 2x2 covariance is that of ``(theta, rho)``.

A line's covariance describes the error of the one image it was fitted in. A detector fitting the
same paint in consecutive frames repeats part of its error, and a filter that takes frames as
independent would average that part away: such a line also carries ``filter_cov``, the
covariance a filter is to use for it, which :meth:`ImageLine.for_filter` puts in its place
(``fusion.pipeline.run_filter`` does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.errors import InvalidInputError, VerticalLineError


@dataclass(frozen=True)
class ImageLine:
    """An image line ``a u + b v + c = 0`` with ``a^2 + b^2 = 1`` and optional (theta, rho) covariance.

    ``cov`` is the covariance of this image's line error; ``filter_cov`` (optional, with
    ``cov`` only) the covariance a filter taking consecutive frames as independent is to use:
    it covers the error the frames around it repeat too (module docstring)."""

    coeffs: NDArray[np.float64]
    cov: NDArray[np.float64] | None = None
    filter_cov: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        l = np.asarray(self.coeffs, float).reshape(-1)
        # math.isfinite per value: np.isfinite + np.all cost more than the rest on 3 values
        if l.size != 3 or not all(map(math.isfinite, l)):
            raise InvalidInputError(f"an image line needs three finite coefficients, got {l}")
        n = math.hypot(l[0], l[1])
        if n == 0.0:
            raise InvalidInputError(f"line coefficients {l} have a = b = 0 (the line at infinity)")
        # canonical orientation rho >= 0 (the normal points from the image origin to the line), so
        # that two descriptions of one line share (theta, rho) and their covariance
        # for a line through the origin (rho = 0), theta in (-pi/2, pi/2] breaks the tie; decided
        # on the normalised coefficients, where a denormal offset has already become zero
        l = l / n
        flip = l[2] > 0 or (l[2] == 0 and (l[0] < 0 or (l[0] == 0 and l[1] < 0)))
        object.__setattr__(self, "coeffs", -l if flip else l)
        for name in ("cov", "filter_cov"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _canonical_cov(getattr(self, name), flip))
        if self.filter_cov is not None and self.cov is None:
            raise InvalidInputError("a line's filter covariance needs its own covariance too")

    def for_filter(self) -> ImageLine:
        """This line with the covariance a filter taking frames as independent uses,
        ``filter_cov`` (the line itself where it has none)."""
        if self.filter_cov is None:
            return self
        return ImageLine(self.coeffs, self.filter_cov)

    @classmethod
    def from_paper(cls, k: float, q: float, cov_kq: ArrayLike | None = None) -> ImageLine:
        """Line ``r + k c + q = 0`` (paper eq. 4); ``cov_kq`` is the 2x2 covariance of ``(k, q)``."""
        if cov_kq is None:
            return cls(np.array([k, 1.0, q]))
        # (theta, rho) of (k, 1, q)/hypot(k, 1) are (atan2(1, k), -q / hypot(k, 1)); first-order
        # transform of the covariance (the constructor then fixes the orientation)
        s = 1.0 + k * k
        J = np.array([[-1.0 / s, 0.0], [q * k / s**1.5, -1.0 / math.sqrt(s)]])
        return cls(np.array([k, 1.0, q]), J @ np.asarray(cov_kq, float) @ J.T)

    @classmethod
    def from_polar(cls, theta: float, rho: float, cov: ArrayLike | None = None) -> ImageLine:
        return cls(np.array([math.cos(theta), math.sin(theta), -rho]), cov)

    @classmethod
    def through(cls, p1: ArrayLike, p2: ArrayLike) -> ImageLine:
        """The line through two pixels ``(u, v)``."""
        l = _cross((float(p1[0]), float(p1[1]), 1.0), (float(p2[0]), float(p2[1]), 1.0))
        if math.hypot(l[0], l[1]) < 1e-12:
            raise InvalidInputError(f"points {p1} and {p2} coincide: they do not define a line")
        return cls(l)

    @property
    def theta(self) -> float:
        return math.atan2(self.coeffs[1], self.coeffs[0])

    @property
    def rho(self) -> float:
        return -float(self.coeffs[2])

    def local_uncertainty(self) -> tuple[NDArray[np.float64], float, float]:
        """The point on the line where angle and offset errors decouple, and their σ.

        ``rho`` is measured from the image origin, so for a short segment far from it the pair
        (theta, rho) is strongly correlated and, to second order, not Gaussian at all. About the
        point at tangential coordinate ``t = cov_θρ / σ_θ²`` (the centroid of a fitted segment)
        the line is described by an angle and a perpendicular offset that are uncorrelated:
        returns ``(point (u, v), σ_angle rad, σ_offset px)``.
        """
        if self.cov is None:
            raise InvalidInputError("the line carries no covariance")
        var_t, cov_tr, var_r = self.cov[0, 0], self.cov[0, 1], self.cov[1, 1]
        if not var_t > 0:
            raise InvalidInputError("the line's angle variance must be positive")
        t = cov_tr / var_t
        normal = self.coeffs[:2]
        tangent = np.array([-normal[1], normal[0]])
        point = self.rho * normal + t * tangent
        var_offset = max(var_r - cov_tr * t, 0.0)
        return point, math.sqrt(var_t), math.sqrt(var_offset)

    def paper_form(self) -> tuple[float, float]:
        """``(k, q)`` of eq. (4); raises :class:`VerticalLineError` for a (near) vertical line."""
        a, b, c = self.coeffs
        if abs(b) < 1e-12:
            raise VerticalLineError(
                "a vertical image line has no form r + k c + q = 0 (k would be infinite); "
                "use the homogeneous coefficients instead"
            )
        return float(a / b), float(c / b)

    def distance(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Signed distance in pixels of points ``(u, v)`` from the line."""
        px = np.asarray(pixels, float).reshape(-1, 2)
        return px @ self.coeffs[:2] + self.coeffs[2]

    def intersect(self, other: ImageLine) -> NDArray[np.float64]:
        """Homogeneous intersection point (third component 0 for parallel lines)."""
        return _cross(self.coeffs, other.coeffs)


def _canonical_cov(value: ArrayLike, flip: bool) -> NDArray[np.float64]:
    cov = np.array(value, float)
    if cov.shape != (2, 2) or not all(map(math.isfinite, cov.flat)):
        raise InvalidInputError("a line covariance must be a finite 2x2 matrix of (theta, rho)")
    if flip:  # (theta, rho) -> (theta + pi, -rho)
        cov[0, 1] = cov[1, 0] = -cov[0, 1]
    return cov


def canonical_coefficients(lines: ArrayLike) -> NDArray[np.float64]:
    """Line coefficients (n, 3) as :class:`ImageLine` keeps them, for many lines at once: unit
    normal, oriented so that ``rho >= 0`` (the constructor's rule, which it applies with scalar
    math to one line)."""
    arr = np.asarray(lines, float).reshape(-1, 3)
    out = arr / np.hypot(arr[:, 0], arr[:, 1])[:, None]
    a, b, c = out.T
    flip = (c > 0) | ((c == 0) & ((a < 0) | ((a == 0) & (b < 0))))
    return np.where(flip[:, None], -out, out)


def _cross(a, b) -> NDArray[np.float64]:
    """``a x b`` of two 3-vectors: ``np.cross`` costs ~10x more on single vectors, and the
    detector's acquisition calls this thousands of times a frame."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]], float)


def fit_line(pixels: ArrayLike, sigma_px: float | None = None) -> ImageLine:
    """Total-least-squares line through points ``(u, v)`` (what OpenCV's ``fitLine`` L2 computes).

    With ``sigma_px`` (isotropic point noise, 1σ) the result carries the first-order covariance of
    ``(theta, rho)``: about the centroid the offset has variance ``σ²/n`` and the angle ``σ²/Σs_i²``
    (``s_i`` the positions along the line), uncorrelated; ``rho`` is then moved to the image origin.
    Without ``sigma_px`` the noise is estimated from the residuals (needs at least 3 points).
    """
    pts = np.asarray(pixels, float).reshape(-1, 2)
    if len(pts) < 2:
        raise InvalidInputError(f"a line fit needs at least 2 points, got {len(pts)}")
    total = pts.sum(axis=0)
    # a NaN or an Inf makes the sum non-finite; one sum costs less than an elementwise test
    if not (math.isfinite(total[0]) and math.isfinite(total[1])):
        raise InvalidInputError("line fit points contain NaN or Inf")
    # cv2.fitLine (DIST_L2) is the same estimator but works in float32, which is too coarse for
    # the covariance of a short segment 1,000 px from the origin. The direction is the scatter
    # matrix's principal axis, in closed form (the SVD's first right singular vector; the SVD
    # call cost more than the rest of the fit, which the detector runs ten times a frame)
    centroid = total / len(pts)
    d = pts - centroid
    (sxx, sxy), (_, syy) = (d.T @ d).tolist()
    phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    c, s = math.cos(phi), math.sin(phi)
    # the scatter along the direction (c, s), Σs_i², from the scatter matrix
    spread = c * c * sxx + 2.0 * c * s * sxy + s * s * syy
    if spread <= 0.0:
        raise InvalidInputError("line fit points coincide: they do not define a line")
    if sigma_px is None:
        if len(pts) < 3:
            raise InvalidInputError("estimating the line noise needs at least 3 points")
        across = max(s * s * sxx - 2.0 * c * s * sxy + c * c * syy, 0.0)  # Σr_i² along the normal
        sigma_px = math.sqrt(across / (len(pts) - 2))
    theta = math.atan2(c, -s)  # the normal (-s, c)
    u0, v0 = float(centroid[0]), float(centroid[1])
    rho = -s * u0 + c * v0
    var_theta = sigma_px**2 / spread
    var_offset = sigma_px**2 / len(pts)
    # rho = n(theta) . centroid: d rho / d theta = direction-component of the centroid; the
    # covariance is J diag(var_theta, var_offset) J^T with J = [[1, 0], [k, 1]]
    k = -(c * u0 + s * v0)
    cov = np.array([[var_theta, k * var_theta], [k * var_theta, k * k * var_theta + var_offset]])
    return ImageLine.from_polar(theta, rho, cov)


@dataclass(frozen=True)
class RunwayLines:
    """The runway's lines in one image, in undistorted pixel coordinates.

    ``left``, ``right`` and ``threshold`` form the paper's triangle (Fig. 2); ``far_end`` is the
    optional fourth line, used by the refinement only. ``threshold`` is None in the last metres
    of an approach and over the runway, where the threshold has left the bottom of the image and
    only the edges are seen: the solvers need the triangle (:meth:`require_triangle`), the filter
    takes such a frame as a cross-track and height fix (``fusion.measurements``).
    """

    left: ImageLine
    right: ImageLine
    threshold: ImageLine | None
    far_end: ImageLine | None = None

    @property
    def has_triangle(self) -> bool:
        """Whether the threshold is seen too: the paper's triangle, all the solvers need."""
        return self.threshold is not None

    def require_triangle(self) -> None:
        if self.threshold is None:
            raise InvalidInputError("these lines have only the edges (the threshold is out of "
                                    "view): the pose solvers need the threshold line too")

    @classmethod
    def from_event(cls, event) -> RunwayLines:
        """From a :class:`data.events.RunwayLinesEvent` (a ``runway_nav/msg/RunwayLines``)."""
        def line(d):
            return None if d is None else ImageLine(d.coeffs, d.cov)
        return cls(line(event.left), line(event.right), line(event.threshold), line(event.far_end))

    def as_array(self) -> NDArray[np.float64]:
        """(3, 3) homogeneous coefficients of left, right, threshold."""
        self.require_triangle()
        return np.stack([self.left.coeffs, self.right.coeffs, self.threshold.coeffs])

    def items(self) -> list[tuple[str, ImageLine]]:
        named = [("left", self.left), ("right", self.right)]
        if self.threshold is not None:
            named.append(("threshold", self.threshold))
        if self.far_end is not None:
            named.append(("far_end", self.far_end))
        return named

    def for_filter(self) -> RunwayLines:
        """These lines with the covariance a filter taking frames as independent uses
        (:meth:`ImageLine.for_filter`)."""
        if all(line.filter_cov is None for _, line in self.items()):
            return self

        def line(v: ImageLine | None) -> ImageLine | None:
            return None if v is None else v.for_filter()
        return RunwayLines(line(self.left), line(self.right), line(self.threshold),
                           line(self.far_end))

    @property
    def has_covariance(self) -> bool:
        return all(line.cov is not None for _, line in self.items())

    def line_covariance(self) -> NDArray[np.float64]:
        """6x6 block-diagonal covariance of (theta, rho) of left, right, threshold."""
        self.require_triangle()
        cov = np.zeros((6, 6))
        for i, line in enumerate((self.left, self.right, self.threshold)):
            if line.cov is None:
                raise InvalidInputError("the lines carry no covariance (fit them with sigma_px)")
            cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = line.cov
        return cov
