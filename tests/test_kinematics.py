"""Planar and modified-DH chains (tpsm_envs.kinematics): forward kinematics
against independent formulas (eqs. 45-46; Craig's eq. 3.6; Table 1) and every
Jacobian against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_derivative_close, fd_jacobian

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.kinematics import PUMA762_DH, DHLink, ModifiedDHChain, PlanarChain, puma762
from tpsm_envs.kinematics.rotations import matrix_from_rpy


# ---------------------------------------------------------------- independent references
def _rx(a):
    c, s = np.cos(a), np.sin(a)
    t = np.eye(4)
    t[1:3, 1:3] = [[c, -s], [s, c]]
    return t


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    t = np.eye(4)
    t[0:2, 0:2] = [[c, -s], [s, c]]
    return t


def _trans(x=0.0, y=0.0, z=0.0):
    t = np.eye(4)
    t[:3, 3] = [x, y, z]
    return t


def craig_forward(links, q, base=np.eye(4), tool=np.eye(4)):
    """``base * prod Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i) * tool`` (NOTES)."""
    t = np.asarray(base, dtype=float)
    for link, qi in zip(links, q, strict=True):
        t = t @ _rx(link.alpha) @ _trans(x=link.a) @ _rz(qi + link.theta_offset) @ _trans(z=link.d)
    return t @ tool


def paper_planar_points(q, links, x0):
    """Eqs. (45)-(46): ``x_i = x0 + sum_j L_j cos(q_1 + ... + q_j)``, ``y_i = sum_j L_j sin(...)``."""
    pts = []
    for i in range(len(links)):
        x = x0 + sum(links[j] * np.cos(sum(q[: j + 1])) for j in range(i + 1))
        y = sum(links[j] * np.sin(sum(q[: j + 1])) for j in range(i + 1))
        pts.append((x, y))
    return np.array(pts)


def random_transform(rng):
    qm, rm = np.linalg.qr(rng.standard_normal((3, 3)))
    qm = qm @ np.diag(np.sign(np.diag(rm)))
    if np.linalg.det(qm) < 0:
        qm[:, 0] *= -1
    t = np.eye(4)
    t[:3, :3] = qm
    t[:3, 3] = rng.standard_normal(3)
    return t


def random_dh_chain(rng, n=5):
    links = tuple(
        DHLink(
            alpha=float(rng.uniform(-np.pi, np.pi)),
            a=float(rng.uniform(-0.5, 0.5)),
            d=float(rng.uniform(-0.5, 0.5)),
            theta_offset=float(rng.uniform(-1, 1)),
        )
        for _ in range(n)
    )
    return ModifiedDHChain(links, base=random_transform(rng), tool=random_transform(rng), name="random")


def chains_under_test():
    rng = np.random.default_rng(2024)
    base_b = _trans(y=2.0) @ _rz(np.pi)  # Robot B of Section 8.1 (NOTES)
    return [puma762(), puma762(base_b, name="robot_B"), random_dh_chain(rng)]


# ---------------------------------------------------------------------------- planar
@pytest.mark.parametrize("x0, links", [(-0.5, (1.0, 1.0, 1.0)), (0.5, (1.0, 1.0, 1.0)), (0.2, (0.7, 1.3, 0.4))])
def test_planar_points_are_eqs_45_46(x0, links):
    chain = PlanarChain(links, base=(x0, 0.0))
    rng = np.random.default_rng(45)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 3)
        np.testing.assert_allclose(chain.points(q), paper_planar_points(q, links, x0), atol=1e-14)


def test_planar_base_angle_and_base_offset_move_every_point():
    """``base_angle`` turns the chain (every absolute link angle shifted by it), and the
    base translates it in x and y (the tests above had y = 0 and base_angle = 0)."""
    links = (0.7, 1.3, 0.4)
    rng = np.random.default_rng(47)
    turned = PlanarChain(links, base=(0.2, -0.7), base_angle=0.4)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 3)
        shifted = q + np.array([0.4, 0.0, 0.0])  # q_1 carries the base angle into every sum
        expected = paper_planar_points(shifted, links, 0.2) + np.array([0.0, -0.7])
        np.testing.assert_allclose(turned.points(q), expected, atol=1e-14)
        fd = fd_jacobian(turned.points, q)
        assert_derivative_close(turned.point_jacobians(q), fd, what=f"turned planar Jacobians at {q}")


def test_planar_reach_is_the_largest_distance_any_link_end_reaches():
    """``reach`` is the stretched chain's length: over random configurations (and a turned,
    moved base) no link end is farther from the base, and q = 0 attains it."""
    links = (0.7, 1.3, 0.4)
    chain = PlanarChain(links, base=(0.2, -0.7), base_angle=0.4)
    assert chain.reach == pytest.approx(2.4, abs=1e-15)
    rng = np.random.default_rng(48)
    far = max(np.linalg.norm(chain.points(q) - (0.2, -0.7), axis=1).max() for q in rng.uniform(-np.pi, np.pi, (200, 3)))
    assert far <= chain.reach
    assert np.linalg.norm(chain.points(np.zeros(3))[-1] - (0.2, -0.7)) == pytest.approx(chain.reach, abs=1e-14)


def test_puma762_is_named_and_takes_its_base():
    """``puma762()`` is the Table 1 chain named "puma762" (messages and plots use the name),
    with the identity base unless one is given."""
    chain = puma762()
    assert chain.name == "puma762" and chain.links == tuple(PUMA762_DH)
    np.testing.assert_array_equal(chain.base, np.eye(4))
    base = np.eye(4)
    base[:3, 3] = (1.6, 0.0, 0.0)
    moved = puma762(base, name="robot_B")
    assert moved.name == "robot_B"
    np.testing.assert_array_equal(moved.base, base)


def test_planar_point_jacobians_match_finite_differences():
    rng = np.random.default_rng(46)
    for links in [(1.0, 1.0, 1.0), (0.3, 1.7, 0.9, 0.5)]:
        chain = PlanarChain(links, base=(rng.standard_normal(), rng.standard_normal()))
        for _ in range(5):
            q = rng.uniform(-np.pi, np.pi, len(links))
            jac = chain.point_jacobians(q)
            fd = fd_jacobian(chain.points, q)  # (n, 2, n)
            assert_derivative_close(jac, fd, what=f"planar point Jacobians at {q}")
            # A joint does not move the link ends before it.
            for i in range(len(links)):
                assert np.all(jac[i, :, i + 1 :] == 0.0)


def test_planar_chain_validation():
    with pytest.raises(ConfigurationError) as err:
        PlanarChain((1.0, -1.0, 1.0))
    assert err.value.parameter == "link_lengths"
    with pytest.raises(ConfigurationError) as err:
        PlanarChain((1.0, np.nan))
    assert err.value.parameter == "link_lengths"
    with pytest.raises(ValueError):
        PlanarChain((1.0, 1.0, 1.0)).points(np.zeros(2))
    with pytest.raises(ConfigurationError, match=r"^link_lengths: must be finite and > 0"):
        PlanarChain((1.0, 0.0))  # a zero link
    for base in [(np.nan, 0.0), (0.0, np.inf), (1.0,)]:
        with pytest.raises(ConfigurationError, match=r"^base: must be two finite numbers"):
            PlanarChain((1.0, 1.0), base=base)
    with pytest.raises(ConfigurationError, match=r"^base_angle"):
        PlanarChain((1.0, 1.0), base_angle=np.nan)


# --------------------------------------------------------------------- modified DH
def test_puma762_model_is_table_1():
    """Table 1 of the paper: (alpha_{i-1} [rad], a_{i-1} [m], d_i [m]), theta_i = q_i."""
    table1 = [
        (0.0, 0.0, 0.0),
        (-np.pi / 2, 0.0, 0.0),
        (0.0, 0.65, 0.19),
        (-np.pi / 2, 0.0, 0.6),
        (np.pi / 2, 0.0, 0.0),
        (-np.pi / 2, 0.0, 0.211),
    ]
    assert len(PUMA762_DH) == 6
    for link, (alpha, a, d) in zip(PUMA762_DH, table1, strict=True):
        assert (link.alpha, link.a, link.d, link.theta_offset) == pytest.approx((alpha, a, d, 0.0))


@pytest.mark.parametrize("which", range(3))
def test_dh_forward_kinematics_is_craig_modified_dh(which):
    chain = chains_under_test()[which]
    rng = np.random.default_rng(36 + which)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, chain.dof)
        st = chain.compute(q)
        expected = craig_forward(chain.links, q, chain.base, chain.tool)
        np.testing.assert_allclose(st.tool, expected, atol=1e-12)
        np.testing.assert_allclose(st.position, expected[:3, 3], atol=1e-12)
        np.testing.assert_allclose(st.rotation, expected[:3, :3], atol=1e-12)
        np.testing.assert_allclose(st.frames[-1], craig_forward(chain.links, q, chain.base), atol=1e-12)
        np.testing.assert_allclose(matrix_from_rpy(st.rpy), st.rotation, atol=1e-12)
        np.testing.assert_allclose(st.pose, np.concatenate([st.position, st.rpy]))


def random_configs(chain, rng, count, beta_max=1.3):
    """Random q, skipping those near the RPY singularity |beta| = pi/2."""
    out = []
    while len(out) < count:
        q = rng.uniform(-np.pi, np.pi, chain.dof)
        if abs(chain.compute(q).rpy[1]) < beta_max:
            out.append(q)
    return out


@pytest.mark.parametrize("which", range(3))
def test_dh_geometric_jacobian_matches_finite_differences(which):
    chain = chains_under_test()[which]
    rng = np.random.default_rng(100 + which)
    for q in random_configs(chain, rng, 5):
        st = chain.compute(q)
        # Linear part: d(position)/dq.
        fd_pos = fd_jacobian(lambda x: chain.compute(x).position, q)
        assert_derivative_close(st.jac_geometric[:3], fd_pos, what="J_v")
        # Angular part: skew(omega_j) = dR/dq_j R^T.
        fd_rot = fd_jacobian(lambda x: chain.compute(x).rotation, q)  # (3, 3, n)
        r = st.rotation
        for j in range(chain.dof):
            w_skew = fd_rot[:, :, j] @ r.T
            assert_derivative_close(w_skew, -w_skew.T, what="dR R^T is skew")
            omega = np.array([w_skew[2, 1], w_skew[0, 2], w_skew[1, 0]])
            assert_derivative_close(st.jac_geometric[3:, j], omega, what=f"J_w column {j}")
        np.testing.assert_array_equal(st.jac_angular, st.jac_geometric[3:])


@pytest.mark.parametrize("which", range(3))
def test_dh_pose_jacobian_matches_finite_differences_of_position_and_rpy(which):
    chain = chains_under_test()[which]
    rng = np.random.default_rng(200 + which)
    angular = np.array([False] * 3 + [True] * 3)
    for q in random_configs(chain, rng, 5):
        fd = fd_jacobian(lambda x: chain.compute(x).pose, q, angular=angular)
        assert_derivative_close(chain.compute(q).jac_pose, fd, what="jac_pose")


@pytest.mark.parametrize("which", range(3))
def test_dh_axis_jacobians_match_finite_differences(which):
    chain = chains_under_test()[which]
    rng = np.random.default_rng(300 + which)
    for q in random_configs(chain, rng, 5, beta_max=np.pi):
        st = chain.compute(q)
        for k in range(3):
            fd = fd_jacobian(lambda x, k=k: chain.compute(x).rotation[:, k], q)
            assert_derivative_close(st.axis_jacobian(k), fd, what=f"axis {k}")


def test_dh_chain_validation():
    with pytest.raises(ConfigurationError) as err:
        ModifiedDHChain(())
    assert err.value.parameter == "links"
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ConfigurationError) as err:
        ModifiedDHChain(PUMA762_DH, base=bad)
    assert err.value.parameter == "base"
    reflect = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ConfigurationError) as err:
        ModifiedDHChain(PUMA762_DH, tool=reflect)
    assert err.value.parameter == "tool"
    with pytest.raises(ValueError):
        puma762().compute(np.zeros(5))
    sheared = np.eye(4)
    sheared[0, 1] = 1e-4  # not a rotation, by far more than round-off
    with pytest.raises(ConfigurationError, match=r"^base: rotation part is not a proper rotation"):
        ModifiedDHChain(PUMA762_DH, base=sheared)


def test_tool_pose_is_position_then_rpy():
    chain = puma762()
    q = np.array([0.3, -0.5, 0.8, 0.2, -0.9, 1.1])
    st = chain.compute(q)
    pose = chain.tool_pose(q)
    np.testing.assert_array_equal(pose, st.pose)
    np.testing.assert_allclose(pose, np.concatenate([st.position, st.rpy]), atol=0.0)
    np.testing.assert_allclose(matrix_from_rpy(pose[3:]), st.rotation, atol=1e-12)
