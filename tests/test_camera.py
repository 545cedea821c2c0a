"""Camera model: the paper's K~ and OpenCV's K agree; distortion round trip."""

import cv2
import numpy as np
import pytest

from vision.camera import Camera
from vision.errors import InvalidInputError


def test_paper_matrix_projects_row_column(rng):
    cam = Camera(1000.0, 1100.0, 640.0, 360.0, 1280, 720)  # non-square pixels
    Xc = np.column_stack([rng.uniform(-5, 5, 20), rng.uniform(-5, 5, 20), rng.uniform(10, 50, 20)])
    h = (cam.K_paper @ np.column_stack([Xc, np.ones(20)]).T).T  # eq. (6): (r, c, 1) ~ K~ X
    rc = h[:, :2] / h[:, 2:]
    ref, _ = cv2.projectPoints(Xc, np.zeros(3), np.zeros(3), cam.K, None)
    np.testing.assert_allclose(rc[:, ::-1], ref.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(cam.project_camera(Xc), ref.reshape(-1, 2), atol=1e-9)


def test_from_paper_parameters():
    cam = Camera.from_paper(f=0.016, d=8e-6, c_r=360.0, c_c=640.0, width=1280, height=720)
    assert cam.fx == pytest.approx(2000.0) and cam.cx == 640.0 and cam.cy == 360.0


def test_from_fov():
    cam = Camera.from_fov(1280, 720, 60.0)
    assert cam.fx == pytest.approx(640.0 / np.tan(np.radians(30.0)))


def test_undistort_inverts_projection(rng):
    cam = Camera(900.0, 905.0, 641.0, 358.0, 1280, 720, np.array([-0.28, 0.09, 1e-4, -2e-4, -0.01]))
    Xc = np.column_stack([rng.uniform(-0.6, 0.6, 200), rng.uniform(-0.35, 0.35, 200), np.ones(200)])
    distorted = cam.project_camera(Xc)
    ideal = cam.ideal.project_camera(Xc)
    assert np.max(np.abs(distorted - ideal)) > 5.0  # the distortion is not negligible
    np.testing.assert_allclose(cam.undistort(distorted), ideal, atol=1e-6)


def test_points_behind_are_nan():
    cam = Camera.from_fov(640, 480, 60.0)
    out = cam.project_camera([[0, 0, -1.0], [0, 0, 1.0]])
    assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1]))


@pytest.mark.parametrize("kwargs", [
    dict(fx=-1.0), dict(fy=np.nan), dict(width=0), dict(dist=np.ones(3)),
])
def test_bad_intrinsics(kwargs):
    base = dict(fx=1000.0, fy=1000.0, cx=640.0, cy=360.0, width=1280, height=720)
    base.update(kwargs)
    with pytest.raises(InvalidInputError):
        Camera(**base)


def test_in_image_is_the_pixel_centres_from_0_to_size_minus_1():
    cam = Camera.from_fov(640, 360, 60.0)
    px = np.array([[0.0, 0.0], [639.0, 359.0], [-0.01, 10.0], [10.0, 359.01], [np.nan, 5.0],
                   [1.5, 1.5], [637.5, 10.0]])
    np.testing.assert_array_equal(cam.in_image(px), [True, True, False, False, False, True, True])
    np.testing.assert_array_equal(cam.in_image(px, margin=2.0),
                                  [False, False, False, False, False, False, False])
    assert cam.in_image(px.reshape(7, 1, 2)).shape == (7, 1)
