"""Runway model and the best-fit rectangle of surveyed corners."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.errors import InvalidInputError
from vision.runway import Runway, rectangle_corners


def test_rectangle_lines_follow_paper_section_4(runway):
    c = runway.corners_w
    assert np.all(runway.line_endpoints("left")[:, 0] == -runway.half_width)  # x_w = -l
    assert np.all(runway.line_endpoints("right")[:, 0] == runway.half_width)  # x_w = +l
    assert np.all(runway.line_endpoints("threshold")[:, 1] == runway.half_length)  # y_w = L
    assert runway.is_canonical and c.shape == (4, 3)


def test_from_corners_recovers_a_moved_rectangle():
    rot = Rotation.from_euler("zyx", [0.02, 0.001, -0.0015])
    origin = np.array([3.0, -7.0, 0.4])
    corners = rot.apply(rectangle_corners(1500.0, 22.5)) + origin
    rw = Runway.from_corners(corners)
    assert rw.half_length == pytest.approx(1500.0, abs=1e-6)
    assert rw.half_width == pytest.approx(22.5, abs=1e-6)
    np.testing.assert_allclose(rw.origin_w, origin, atol=1e-9)
    np.testing.assert_allclose(rw.R_wr, rot.as_matrix(), atol=1e-9)
    assert not rw.is_canonical


def test_from_corners_sloped_runway_is_least_squares():
    corners = rectangle_corners(1500.0, 22.5)
    corners[2:, 2] -= 4.0  # far end 4 m higher (z down)
    rw = Runway.from_corners(corners)
    residual = np.linalg.norm(rw.rectangle_corners_w - corners, axis=1)
    assert residual.max() < 0.02  # a 4 m slope over 3 km is nearly a tilted rectangle


def test_from_corners_rejects_wrong_order():
    with pytest.raises(InvalidInputError, match="order"):
        Runway.from_corners(rectangle_corners(1500.0, 22.5)[[1, 0, 2, 3]])


def test_bad_dimensions():
    with pytest.raises(InvalidInputError):
        Runway(-1.0, 2.0)
