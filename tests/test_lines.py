"""Image lines: paper form, homogeneous form, fit covariance against Monte Carlo."""

import numpy as np
import pytest

from vision.errors import InvalidInputError, VerticalLineError
from vision.lines import ImageLine, fit_line


def test_paper_form_roundtrip():
    line = ImageLine.from_paper(0.3, -120.0)
    k, q = line.paper_form()
    assert (k, q) == pytest.approx((0.3, -120.0))
    r, c = 40.0, 200.0  # r + k c + q = 0 with r = 120 - 0.3 * 200 = 60 would lie on it
    assert line.distance([[c, 120.0 - 0.3 * c]])[0] == pytest.approx(0.0, abs=1e-12)
    assert line.distance([[c, r]])[0] != pytest.approx(0.0)


def test_vertical_line_has_no_paper_form():
    line = ImageLine.through((100.0, 0.0), (100.0, 500.0))
    with pytest.raises(VerticalLineError, match="vertical"):
        line.paper_form()


def test_paper_covariance_transform_matches_sampling(rng):
    k, q = 0.4, -80.0
    cov_kq = np.array([[1e-4, 2e-3], [2e-3, 0.25]])
    line = ImageLine.from_paper(k, q, cov_kq)
    draws = rng.multivariate_normal([k, q], cov_kq, 20000)
    tr = np.array([[ImageLine.from_paper(*d).theta, ImageLine.from_paper(*d).rho] for d in draws])
    np.testing.assert_allclose(np.cov(tr.T), line.cov, rtol=0.05, atol=1e-9)


def test_fit_line_covariance_matches_monte_carlo(rng):
    # a 60 px segment far from the image origin: strong theta-rho correlation
    s = np.linspace(0, 60, 61)
    truth = np.column_stack([700 + 0.8 * s, 400 - 0.6 * s])
    sigma = 0.7
    fits = [fit_line(truth + rng.normal(0, sigma, truth.shape), sigma) for _ in range(3000)]
    tr = np.array([[f.theta, f.rho] for f in fits])
    tr[:, 0] = np.unwrap(tr[:, 0])
    predicted = fits[0].cov
    np.testing.assert_allclose(np.diag(np.cov(tr.T)), np.diag(predicted), rtol=0.1)


def test_fit_line_estimates_noise(rng):
    """Without sigma_px the noise comes from the residuals: close to the true 0.5 px."""
    pts = np.column_stack([np.arange(400.0), 2 * np.arange(400.0)]) + rng.normal(0, 0.5, (400, 2))
    _, _, s_offset = fit_line(pts).local_uncertainty()
    assert s_offset * np.sqrt(400) == pytest.approx(0.5, rel=0.1)


@pytest.mark.parametrize("pts", [np.zeros((1, 2)), np.full((5, 2), np.nan), np.ones((4, 2))])
def test_fit_line_bad_input(pts):
    with pytest.raises(InvalidInputError):
        fit_line(pts, 1.0)


def test_orientation_is_canonical_and_keeps_covariance(rng):
    """One line written with opposite normals must give one (theta, rho) and one covariance."""
    s = np.linspace(0, 40, 41)
    pts = np.column_stack([551 + 0.1 * s, 330 + 1.0 * s]) + rng.normal(0, 0.2, (41, 2))
    fit = fit_line(pts, 0.2)
    flipped = ImageLine(-fit.coeffs, fit.cov * np.array([[1, -1], [-1, 1]]))
    np.testing.assert_allclose(flipped.coeffs, fit.coeffs)
    np.testing.assert_allclose(flipped.cov, fit.cov)
    assert fit.rho >= 0
    # the perpendicular uncertainty at the segment's end is that of a 41-point fit, not pixels
    end = pts[0]
    g = np.array([np.array([-np.sin(fit.theta), np.cos(fit.theta)]) @ end, -1.0])
    assert np.sqrt(g @ fit.cov @ g) < 0.1


def test_local_uncertainty_is_at_the_centroid(rng):
    s = np.linspace(0, 12, 13)
    pts = np.column_stack([706 + 0.9 * s, 321 - 0.1 * s]) + rng.normal(0, 0.5, (13, 2))
    fit = fit_line(pts, 0.5)
    point, s_angle, s_offset = fit.local_uncertainty()
    np.testing.assert_allclose(point, pts.mean(axis=0), atol=1e-6)
    assert s_offset == pytest.approx(0.5 / np.sqrt(13))
    centred = pts - pts.mean(axis=0)
    assert s_angle == pytest.approx(0.5 / np.sqrt(np.sum((centred @ np.array([0.9, -0.1])) ** 2)
                                                 / 0.82), rel=1e-3)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(k=st.floats(-1e3, 1e3), q=st.floats(-1e4, 1e4), flip=st.booleans())
def test_any_description_of_a_line_is_one_canonical_line(k, q, flip):
    """Paper form and homogeneous form, either sign: the same canonical (theta, rho >= 0)."""
    line = ImageLine.from_paper(k, q)
    other = ImageLine(-line.coeffs if flip else line.coeffs)
    np.testing.assert_allclose(other.coeffs, line.coeffs)
    assert line.rho >= 0
    k2, q2 = line.paper_form()
    assert k2 == pytest.approx(k, rel=1e-9, abs=1e-9) and q2 == pytest.approx(q, rel=1e-9, abs=1e-6)


def test_many_lines_are_oriented_as_one_is(rng):
    """canonical_coefficients (acquisition's threshold lines, all at once) and ImageLine's
    constructor agree, the orientation ties included (a line through the origin, vertical and
    horizontal ones)."""
    from vision.lines import canonical_coefficients

    lines = np.vstack([rng.normal(size=(200, 3)) * [1.0, 1.0, 300.0],
                       [[0.0, -2.0, 0.0], [-3.0, 0.0, 0.0], [0.0, 5.0, 0.0], [-1.0, 1.0, 0.0],
                        [0.0, -1.0, 40.0], [2.0, 0.0, -7.0]]])
    expected = np.array([ImageLine(line).coeffs for line in lines])
    np.testing.assert_allclose(canonical_coefficients(lines), expected, rtol=1e-15, atol=1e-15)


def test_a_lines_filter_covariance_is_oriented_with_it_and_taken_by_a_filter(rng):
    """``filter_cov`` describes the same (theta, rho) as ``cov``: written with the opposite
    normal it flips with it; ``for_filter`` puts it in ``cov``'s place; a line without one is
    its own filter line."""
    s = np.linspace(0, 40, 41)
    pts = np.column_stack([551 + 0.1 * s, 330 + 1.0 * s]) + rng.normal(0, 0.2, (41, 2))
    fit = fit_line(pts, 0.2)
    wider = fit.cov + np.array([[4e-6, 1e-4], [1e-4, 0.05]])
    line = ImageLine(fit.coeffs, fit.cov, wider)
    flip = np.array([[1, -1], [-1, 1]])
    flipped = ImageLine(-fit.coeffs, fit.cov * flip, wider * flip)
    np.testing.assert_allclose(flipped.filter_cov, line.filter_cov)
    np.testing.assert_allclose(flipped.cov, line.cov)
    np.testing.assert_allclose(line.for_filter().cov, wider)
    assert line.for_filter().filter_cov is None
    assert fit.for_filter() is fit
    _, _, s_frame = line.local_uncertainty()
    _, _, s_filter = line.for_filter().local_uncertainty()
    assert s_filter > s_frame
    with pytest.raises(InvalidInputError, match="filter covariance needs"):
        ImageLine(fit.coeffs, None, wider)
    with pytest.raises(InvalidInputError, match="finite 2x2"):
        ImageLine(fit.coeffs, fit.cov, np.full((2, 2), np.nan))


def test_runway_lines_for_a_filter_carry_each_lines_filter_covariance(rng):
    from vision.lines import RunwayLines

    def line(u0):
        pts = np.column_stack([u0 + 0.2 * np.arange(30.0), 300 + np.arange(30.0)])
        return fit_line(pts + rng.normal(0, 0.2, pts.shape), 0.2)

    left, right = line(500.0), line(700.0)
    wider = left.cov + np.diag([1e-6, 0.04])
    lines = RunwayLines(ImageLine(left.coeffs, left.cov, wider), right, None)
    filtered = lines.for_filter()
    np.testing.assert_allclose(filtered.left.cov, wider)
    assert filtered.right is right and filtered.threshold is None
    plain = RunwayLines(left, right, None)
    assert plain.for_filter() is plain
