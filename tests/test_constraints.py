"""Constraint objects (tpsm_envs.supervisor.constraints): eq. (24) and its
Lie derivative (eqs. 26, 28), speed constraints (eq. 22), joint limits.

The scenario constraint groups (eqs. 50-53, 58-68) are checked against finite
differences in tests/test_scenarios.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_derivative_close, fd_derivative, fd_jacobian, simple_context

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.supervisor import FunctionConstraint, JointPositionLimits, JointSpeedLimits, SpeedConstraint


def circle_constraint(k=0.2, moving=False):
    """``sigma = |q - c(t)|^2 - r^2 <= 0`` with ``c(t) = c0 + t v`` (a moving disc)."""
    c0, vel, r = np.array([0.3, -0.2]), np.array([0.5, 0.25]) if moving else np.zeros(2), 1.0

    def sigma(q, t):
        d = q - (c0 + t * vel)
        return [d @ d - r * r]

    def grad(q, t):
        return [2 * (q - (c0 + t * vel))]

    def dsdt(q, t):
        return [-2 * (q - (c0 + t * vel)) @ vel]

    return FunctionConstraint("disc", sigma, grad, 1, k, time_derivative=dsdt if moving else None)


@pytest.mark.parametrize("moving", [False, True])
def test_position_constraint_phi_is_sigma_plus_k_dsigma_dt_along_a_trajectory(moving):
    """Eq. (24) with Section 6.4: ``phi = sigma + K d(sigma)/dt`` where the total
    derivative is taken by finite differences along ``q(t) = q0 + t qd0 + t^2/2 a``."""
    k = 0.2
    con = circle_constraint(k, moving)
    rng = np.random.default_rng(24)
    for _ in range(5):
        q0, qd0, acc = rng.standard_normal(2), rng.standard_normal(2), rng.standard_normal(2)

        def q_of(t, q0=q0, qd0=qd0, acc=acc):
            return q0 + t * qd0 + 0.5 * t * t * acc

        def sigma_of(t, q_of=q_of):
            return con.evaluate(simple_context(q_of(t), np.zeros(2), t)).sigma

        t = float(rng.uniform(0, 1))
        rows = con.evaluate(simple_context(q_of(t), qd0 + t * acc, t))
        expected = sigma_of(t) + k * fd_derivative(sigma_of, t)
        assert_derivative_close(rows.phi, expected, what="phi")
        # L_g phi = d(phi)/d(qdot) = K grad(sigma), eqs. (26), (28).
        fd_lg = fd_jacobian(lambda qd, q=q_of(t), t=t: con.evaluate(simple_context(q, qd, t)).phi, qd0 + t * acc)
        assert_derivative_close(rows.lg, fd_lg, what="L_g phi")
        assert_derivative_close(rows.lg, k * fd_jacobian(lambda x, t=t: sigma_of_q(con, x, t), q_of(t)), what="K grad")


def sigma_of_q(con, q, t):
    return con.evaluate(simple_context(q, np.zeros(q.size), t)).sigma


def test_per_row_approach_times():
    con = FunctionConstraint(
        "two", lambda q, t: [q[0], q[1]], lambda q, t: np.eye(2), 2, approach_time=[0.1, 0.5], equality=True
    )
    rows = con.evaluate(simple_context(np.array([-1.0, -2.0]), np.array([3.0, 4.0]), 0.0))
    np.testing.assert_allclose(rows.phi, [-1.0 + 0.1 * 3.0, -2.0 + 0.5 * 4.0])
    np.testing.assert_allclose(rows.lg, np.diag([0.1, 0.5]))
    assert con.equality and con.row_names == ["two[0]", "two[1]"]


@pytest.mark.parametrize("bad", [0.0, -0.1, np.nan, np.inf, [0.1, 0.0]])
def test_approach_time_must_be_positive(bad):
    with pytest.raises(ConfigurationError) as err:
        FunctionConstraint("c", lambda q, t: [0, 0], lambda q, t: np.zeros((2, 2)), 2, approach_time=bad)
    assert err.value.parameter == "c.approach_time"


def test_constraint_size_and_row_names_are_validated():
    with pytest.raises(ConfigurationError) as err:
        FunctionConstraint("c", lambda q, t: [], lambda q, t: [], 0, 0.1)
    assert err.value.parameter == "c.size"


def test_joint_position_limits():
    lim = JointPositionLimits([0, 2], lower=[-1.0, -0.5], upper=[1.0, 0.25], approach_time=0.1)
    rng = np.random.default_rng(7)
    q, qd = rng.standard_normal(3), rng.standard_normal(3)
    rows = lim.evaluate(simple_context(q, qd, 0.0))
    sigma = np.array([q[0] - 1.0, q[2] - 0.25, -1.0 - q[0], -0.5 - q[2]])
    np.testing.assert_allclose(rows.sigma, sigma)
    np.testing.assert_allclose(rows.phi, sigma + 0.1 * np.array([qd[0], qd[2], -qd[0], -qd[2]]))
    fd = fd_jacobian(lambda x: lim.evaluate(simple_context(x, qd, 0.0)).sigma, q)
    assert_derivative_close(rows.lg, 0.1 * fd, what="joint limits")
    assert not lim.equality and lim.size == 4
    assert lim.row_names == ["joint_limits.max[0]", "joint_limits.max[2]", "joint_limits.min[0]", "joint_limits.min[2]"]
    with pytest.raises(ConfigurationError) as err:
        JointPositionLimits([0], lower=[1.0], upper=[1.0])
    assert err.value.parameter == "joint_limits.lower"


def test_joint_speed_limits_are_relative_degree_one_in_qdot():
    lim = JointSpeedLimits([1.0, 2.0, 3.0])
    assert isinstance(lim, SpeedConstraint)
    rng = np.random.default_rng(8)
    q, qd = rng.standard_normal(3), 3 * rng.standard_normal(3)
    rows = lim.evaluate(simple_context(q, qd, 0.0))
    np.testing.assert_allclose(rows.phi, np.concatenate([qd - [1, 2, 3], -qd - [1, 2, 3]]))
    np.testing.assert_array_equal(rows.sigma, rows.phi)
    fd = fd_jacobian(lambda x: lim.evaluate(simple_context(q, x, 0.0)).phi, qd)
    assert_derivative_close(rows.lg, fd, what="speed-limit L_g phi")
    # Inside the limits every row is <= 0; beyond one limit exactly that row is > 0.
    inside = lim.evaluate(simple_context(q, np.array([0.9, -1.9, 2.9]), 0.0)).phi
    assert np.all(inside < 0)
    beyond = lim.evaluate(simple_context(q, np.array([0.0, -2.5, 0.0]), 0.0)).phi
    assert (beyond > 0).tolist() == [False, False, False, False, True, False]
    with pytest.raises(ConfigurationError) as err:
        JointSpeedLimits([1.0, 0.0])
    assert err.value.parameter == "joint_speed.limits"


def test_a_wrongly_shaped_result_is_refused_not_reshaped_or_broadcast():
    """Found by a review: a transposed gradient was reshaped into scrambled rows, and a
    subclass's one-row gradient broadcast to every row, with no error."""
    from tpsm_envs.supervisor import PositionConstraint

    ctx = simple_context(np.zeros(3), np.ones(3), 0.0)
    g = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    good = FunctionConstraint("fc", lambda q, t: [-1.0, -1.0], lambda q, t: g, 2, 0.1)
    np.testing.assert_array_equal(good.evaluate(ctx).lg, 0.1 * g)
    for bad in (g.T, g.ravel(), g[:1]):
        c = FunctionConstraint("fc", lambda q, t: [-1.0, -1.0], lambda q, t, b=bad: b, 2, 0.1)
        with pytest.raises(ConfigurationError) as err:
            c.evaluate(ctx)
        assert str(err.value) == f"fc.gradient: returned shape {bad.shape}, expected (2, 3)"
    with pytest.raises(ConfigurationError, match=r"^fc.sigma: returned shape \(3,\), expected \(2,\)"):
        FunctionConstraint("fc", lambda q, t: [0.0] * 3, lambda q, t: g, 2, 0.1).evaluate(ctx)
    one = FunctionConstraint("one", lambda q, t: -1.0, lambda q, t: [1.0, 0.0, 0.0], 1, 0.1)  # one row: flat is fine
    assert one.evaluate(ctx).lg.shape == (1, 3)

    class Sub(PositionConstraint):
        def __init__(self, grad):
            super().__init__("sub", size=2, approach_time=0.1)
            self.grad = grad

        def compute(self, ctx):
            return np.array([-1.0, -1.0]), self.grad, None

    np.testing.assert_array_equal(Sub(g).evaluate(ctx).phi, [-1.0 + 0.1 * 6.0, -1.0 + 0.1 * 15.0])
    for bad in (g[:1], g[0], g.T):
        with pytest.raises(
            ConfigurationError, match=r"^sub: compute\(\) returned a gradient of shape .*, expected \(2, 3\)$"
        ):
            Sub(bad).evaluate(ctx)
