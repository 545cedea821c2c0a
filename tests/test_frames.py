"""Eq. (2)-(3) conventions against explicit matrices and physical meaning."""

import numpy as np
import pytest

from vision.frames import (
    camera_to_world,
    look_direction,
    passive_rotation,
    relative_angles,
    world_to_camera_matrix,
)


def test_passive_matrices_are_eq2():
    t = 0.3
    c, s = np.cos(t), np.sin(t)
    np.testing.assert_allclose(passive_rotation("x", t), [[1, 0, 0], [0, c, s], [0, -s, c]])
    np.testing.assert_allclose(passive_rotation("y", t), [[c, 0, -s], [0, 1, 0], [s, 0, c]])
    np.testing.assert_allclose(passive_rotation("z", t), [[c, s, 0], [-s, c, 0], [0, 0, 1]])


def test_eq3_product_order():
    roll, heading, pitch = 0.1, -0.2, -0.05
    expected = (passive_rotation("x", -np.pi / 2 - pitch) @ passive_rotation("y", -heading)
                @ passive_rotation("z", -roll))
    np.testing.assert_allclose(camera_to_world(roll, heading, pitch).as_matrix(), expected, atol=1e-15)


def test_zero_angles_look_down_the_runway():
    R_cw = world_to_camera_matrix(0.0, 0.0, 0.0)
    np.testing.assert_allclose(look_direction(R_cw), [0, -1, 0], atol=1e-15)  # toward the far end
    np.testing.assert_allclose(R_cw.T @ [0, 1, 0], [0, 0, 1], atol=1e-15)  # image down is z_w down


@pytest.mark.parametrize(("angles", "component", "sign"), [
    ((0.0, 0.0, -0.1), 2, +1),  # negative pitch looks down (+z_w)
    ((0.0, 0.1, 0.0), 0, +1),  # positive heading turns the view right (+x_w)
])
def test_angle_signs(angles, component, sign):
    d = look_direction(world_to_camera_matrix(*angles))
    assert np.sign(d[component]) == sign


def test_positive_roll_is_right_wing_down():
    R_cw = world_to_camera_matrix(0.1, 0.0, 0.0)
    x_cam_in_w = R_cw[0]
    assert x_cam_in_w[2] > 0  # the camera's right axis points below the horizon


def test_relative_angles_roundtrip(rng):
    a = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-1.2, 1.2, 50), rng.uniform(-1.2, 1.2, 50)])
    back = relative_angles(world_to_camera_matrix(a[:, 0], a[:, 1], a[:, 2]))
    np.testing.assert_allclose(back, a, atol=1e-12)
