"""Rotations and roll-pitch-yaw angles.

Convention (NOTES, checked against eqs. 64, 65, 69): the orientation angles
``(alpha, beta, gamma)`` of a rotation matrix R satisfy
``R = Rz(alpha) @ Ry(beta) @ Rx(gamma)``; the columns of R are the tool axes
u, v, w (X, Y, Z).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "matrix_from_rpy",
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_from_matrix",
    "rpy_rate_matrix",
    "skew",
    "transform",
    "wrap_angle",
]


def rot_x(a: float) -> NDArray[np.float64]:
    """Rotation by ``a`` [rad] about X, shape (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> NDArray[np.float64]:
    """Rotation by ``a`` [rad] about Y, shape (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> NDArray[np.float64]:
    """Rotation by ``a`` [rad] about Z, shape (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(rotation: NDArray[np.float64] | None = None, translation=(0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """Homogeneous transform from a rotation (3, 3) and a translation (3,) [m]."""
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def matrix_from_rpy(rpy: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Rz(alpha) Ry(beta) Rx(gamma)`` for ``rpy = (alpha, beta, gamma)`` [rad]."""
    return rot_z(rpy[0]) @ rot_y(rpy[1]) @ rot_x(rpy[2])


def rpy_from_matrix(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angles ``(alpha, beta, gamma)`` [rad] with ``R = Rz(alpha) Ry(beta) Rx(gamma)``.

    ``beta`` lies in [-pi/2, pi/2]; ``alpha`` and ``gamma`` in [-pi, pi] (``arctan2``:
    -pi where the sine is a negative zero, e.g. ``Rz(-pi) Rx(-pi)``).
    The representation is singular at ``|beta| = pi/2``.
    """
    alpha = np.arctan2(r[1, 0], r[0, 0])
    beta = np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0]))
    gamma = np.arctan2(r[2, 1], r[2, 2])
    return np.array([alpha, beta, gamma])


def rpy_rate_matrix(rpy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix E with ``omega = E(rpy) @ d(rpy)/dt`` (world-frame angular velocity).

    Columns: the world Z axis, ``Rz(alpha)`` Y and ``Rz(alpha) Ry(beta)`` X.
    Shape (3, 3); singular at ``|beta| = pi/2``.
    """
    ca, sa = np.cos(rpy[0]), np.sin(rpy[0])
    cb, sb = np.cos(rpy[1]), np.sin(rpy[1])
    return np.array([[0.0, -sa, ca * cb], [0.0, ca, sa * cb], [1.0, 0.0, -sb]])


def skew(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross-product matrix: ``skew(w) @ x == np.cross(w, x)``, shape (3, 3)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def wrap_angle(a):
    """Wrap angles [rad] into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
