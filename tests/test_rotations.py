"""Rotations and roll-pitch-yaw angles (tpsm_envs.kinematics.rotations).

Expected values: the paper's eqs. (64), (65), (69) (the columns u, v, w of
``Rz(alpha) Ry(beta) Rx(gamma)``), elementary rotations written here, and
finite differences.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_derivative_close, fd_derivative

from tpsm_envs.kinematics.rotations import (
    matrix_from_rpy,
    rot_x,
    rot_y,
    rot_z,
    rpy_from_matrix,
    rpy_rate_matrix,
    skew,
    wrap_angle,
)


def paper_uvw(alpha: float, beta: float, gamma: float):
    """Eqs. (64), (65), (69) of the paper, transcribed."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    u = np.array([ca * cb, sa * cb, -sb])
    v = np.array([-sa * cg + ca * sb * sg, ca * cg + sa * sb * sg, cb * sg])
    w = np.array([sa * sg + ca * sb * cg, -ca * sg + sa * sb * cg, cb * cg])
    return u, v, w


def random_rpy(rng, n, beta_max=1.4):
    return np.column_stack(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-beta_max, beta_max, n), rng.uniform(-np.pi, np.pi, n)]
    )


def test_elementary_rotations_turn_the_axes_the_right_way():
    a = 0.3
    # A positive rotation about Z takes X towards Y, about X takes Y towards Z, about Y takes Z towards X.
    np.testing.assert_allclose(rot_z(a) @ [1, 0, 0], [np.cos(a), np.sin(a), 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(a) @ [0, 1, 0], [0, np.cos(a), np.sin(a)], atol=1e-15)
    np.testing.assert_allclose(rot_y(a) @ [0, 0, 1], [np.sin(a), 0, np.cos(a)], atol=1e-15)


def test_matrix_columns_are_eqs_64_65_69():
    rng = np.random.default_rng(64)
    for alpha, beta, gamma in random_rpy(rng, 20, beta_max=np.pi / 2):
        r = matrix_from_rpy(np.array([alpha, beta, gamma]))
        u, v, w = paper_uvw(alpha, beta, gamma)
        np.testing.assert_allclose(r[:, 0], u, atol=1e-14)
        np.testing.assert_allclose(r[:, 1], v, atol=1e-14)
        np.testing.assert_allclose(r[:, 2], w, atol=1e-14)


def test_rpy_round_trip_away_from_the_singularity():
    rng = np.random.default_rng(1)
    for rpy in random_rpy(rng, 50):
        back = rpy_from_matrix(matrix_from_rpy(rpy))
        np.testing.assert_allclose(back, rpy, atol=1e-12)


def test_rpy_from_matrix_ranges():
    rng = np.random.default_rng(2)
    for _ in range(50):
        # A random proper rotation from a QR factorisation.
        qm, rm = np.linalg.qr(rng.standard_normal((3, 3)))
        qm = qm @ np.diag(np.sign(np.diag(rm)))
        if np.linalg.det(qm) < 0:
            qm[:, 0] *= -1
        rpy = rpy_from_matrix(qm)
        assert -np.pi <= rpy[0] <= np.pi and -np.pi <= rpy[2] <= np.pi
        assert -np.pi / 2 <= rpy[1] <= np.pi / 2
        np.testing.assert_allclose(matrix_from_rpy(rpy), qm, atol=1e-12)


def test_rpy_rate_matrix_maps_angle_rates_to_world_angular_velocity():
    """``skew(E(rpy) rpy_dot) = dR/dt R^T`` along ``rpy(t) = rpy0 + t rpy_dot``."""
    rng = np.random.default_rng(3)
    for rpy0 in random_rpy(rng, 10):
        rate = rng.standard_normal(3)

        def rot(t, rpy0=rpy0, rate=rate):
            return matrix_from_rpy(rpy0 + t * rate)

        rdot = fd_derivative(rot, 0.0)
        omega_skew = rdot @ rot(0.0).T
        omega = np.array([omega_skew[2, 1], omega_skew[0, 2], omega_skew[1, 0]])
        assert_derivative_close(rpy_rate_matrix(rpy0) @ rate, omega, what="E(rpy) rpy_dot")
        # The FD matrix is skew-symmetric, as an angular velocity must be.
        assert_derivative_close(omega_skew, -omega_skew.T, what="skew part")


def test_rpy_rate_matrix_is_singular_only_at_beta_half_pi():
    assert abs(np.linalg.det(rpy_rate_matrix(np.array([0.3, np.pi / 2, 0.2])))) < 1e-12
    assert abs(np.linalg.det(rpy_rate_matrix(np.array([0.3, 0.4, 0.2])))) == pytest.approx(np.cos(0.4))


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(4)
    for _ in range(10):
        w, x = rng.standard_normal(3), rng.standard_normal(3)
        np.testing.assert_allclose(skew(w) @ x, np.cross(w, x), atol=1e-14)
        np.testing.assert_allclose(skew(w), -skew(w).T)


def test_wrap_angle_range_and_equivalence():
    rng = np.random.default_rng(5)
    a = rng.uniform(-50, 50, 1000)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    k = (a - w) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    # The 2 pi of eq. (63) at the paper's start state is wrapped to 0.
    assert abs(float(wrap_angle(2 * np.pi))) < 1e-15
    assert float(wrap_angle(np.pi)) == pytest.approx(-np.pi)
    assert float(wrap_angle(0.5)) == pytest.approx(0.5)
