"""Frame conventions of the paper (Liu et al. 2018, §1) as rotation matrices.

See ``docs/conventions.md`` for the drawings. In short:

* runway frame ``w``: origin at the runway centre, x right (parallel to the threshold), y along the
  centreline *back toward the approach*, z down; the approach is flown toward -y;
* camera frame ``c``: x right, y down, z along the optical axis;
* ``C_w^c`` (``R_cw`` in code) maps world coordinates to camera coordinates, ``v_c = R_cw v_w``;
  ``C_c^w = R_cw.T``.

Relative attitude angles (paper §1.2): roll ``gamma`` about z_c, heading ``psi`` about y_c and pitch
``theta`` about x_c, each positive counter-clockwise seen from the axis tip (right-hand rule). Eq. (3)
composes them with *passive* (frame) rotations, eq. (2),

    C_c^w = R_X(-pi/2 - theta) R_Y(-psi) R_Z(-gamma),

and a passive ``R_X(a)`` is the active rotation by ``-a``, so ``C_c^w`` equals scipy's intrinsic
``'XYZ'`` Euler rotation with angles ``(pi/2 + theta, psi, gamma)``. At zero angles the camera looks
horizontally down the runway (-y_w), image down is z_w. Pitch is negative when the camera looks down;
heading is positive when the camera is turned right of the runway direction; roll is positive right
wing down.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

_EULER_SEQ = "XYZ"


def passive_rotation(axis: str, angle: float) -> NDArray[np.float64]:
    """Passive (coordinate) rotation matrix of paper eq. (2) about ``axis`` in {'x', 'y', 'z'}."""
    axis_index = "xyz".index(axis.lower())
    rotvec = np.zeros(3)
    rotvec[axis_index] = -angle
    return Rotation.from_rotvec(rotvec).as_matrix()


def camera_to_world(roll: ArrayLike, heading: ArrayLike, pitch: ArrayLike) -> Rotation:
    """``C_c^w`` from the relative attitude angles, paper eq. (3). Angles in radians.

    Accepts scalars or equal-length arrays; the result maps camera coordinates to runway
    coordinates (``v_w = C_c^w v_c``).
    """
    roll, heading, pitch = np.broadcast_arrays(
        np.asarray(roll, float), np.asarray(heading, float), np.asarray(pitch, float)
    )
    angles = np.stack([np.pi / 2 + pitch, heading, roll], axis=-1)
    return Rotation.from_euler(_EULER_SEQ, angles)


def world_to_camera_matrix(roll: ArrayLike, heading: ArrayLike, pitch: ArrayLike) -> NDArray:
    """``C_w^c`` (``R_cw``), the transpose of :func:`camera_to_world`, as a matrix (or stack)."""
    return camera_to_world(roll, heading, pitch).inv().as_matrix()


def relative_angles(R_cw: ArrayLike) -> NDArray[np.float64]:
    """Inverse of eq. (3): ``(roll, heading, pitch)`` in radians from ``R_cw = C_w^c``.

    The middle angle of any Tait-Bryan sequence is limited to [-90°, 90°]; in eq. (3) that is the
    heading, so a heading beyond ±90° (camera facing away from the runway) is returned as the
    equivalent triple with pitch and roll shifted by 180°.
    """
    R_cw = np.asarray(R_cw, float)
    angles = Rotation.from_matrix(np.swapaxes(R_cw, -1, -2)).as_euler(_EULER_SEQ)
    pitch = (angles[..., 0] - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi
    return np.stack([angles[..., 2], angles[..., 1], pitch], axis=-1)


def look_direction(R_cw: ArrayLike) -> NDArray[np.float64]:
    """Optical axis (camera +z) expressed in the runway frame."""
    return np.asarray(R_cw, float)[..., 2, :]


def look_at(forward_w: ArrayLike, down_w: ArrayLike = (0.0, 0.0, 1.0)) -> NDArray[np.float64]:
    """``R_cw`` of a camera whose optical axis is ``forward_w`` and whose image-down axis is as
    close to ``down_w`` as orthogonality allows (both in the runway frame)."""
    z = np.asarray(forward_w, float)
    z = z / np.linalg.norm(z)
    y = np.asarray(down_w, float) - z * (z @ np.asarray(down_w, float))
    if np.linalg.norm(y) < 1e-12:
        raise ValueError("forward and down directions are parallel")
    y = y / np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z])
