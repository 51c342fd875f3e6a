"""Contracts of the constraint groups (tpsm_envs.supervisor.constraints) and the
tasks of the priority levels (tpsm_envs.supervisor.tasks), from a mutation audit.

Pinned here: AbsoluteLimit's smooth pair (``phi = |g + K g_dot| - limit``, its
``L_g phi``, its continuity across ``g = 0``, Section 6.3) and its ``compute``;
the row-by-row ``moving`` mask of a moving PositionConstraint (Section 6.4) and
of a SpeedConstraint (at rest to first order, an inequality's ``phi(q, 0) = 0``
met, an equality's round-off ignored); the shape refusals of an explicit time
derivative and of a one-row result; the refusals of JointPositionLimits and
JointSpeedLimits; the active set of eq. (17) (``phi > 0`` strictly), one
amplitude per row in eqs. (19)/(27), the level's stacked ``moving`` mask; and
TrackingTask's documented default (eq. 39), zero weights, ``s_end``, the angular
mask and the path step of exactly pi; an equality exactly on its surface
(``sign(0) = 0`` in eq. 19); the default inequality; the copies of the caller's
row names and constraint list; TrackingTask's ``u_plus`` and ``approach_time``
checked in either mode (the kinematic mode took any value: a bug the audit found).

AbsoluteLimit's ``evaluate`` is also checked on the scenarios' bar-angle rows in
tests/test_scenarios.py; the tests here need no scenario.

Expected values come from the paper's equations, the docstrings, finite
differences (tests/helpers.py) or formulas written out here, never from the
code's own output.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ConstantPath, assert_derivative_close, fd_jacobian, identity_coordination, simple_context

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.supervisor import (
    AbsoluteLimit,
    FunctionConstraint,
    JointPositionLimits,
    JointSpeedLimits,
    PositionConstraint,
    SlidingModeTask,
    SpeedConstraint,
    TrackingTask,
)
from tpsm_envs.supervisor.tasks import LevelRows


# ------------------------------------------------------------------ AbsoluteLimit
class Line(AbsoluteLimit):
    """``|g| - limit <= 0`` with ``g(q) = q_0 - 0.5 q_1`` (a linear g, written here)."""

    GRAD = np.array([1.0, -0.5])

    def __init__(self, limit: float = 0.3, approach_time: float = 0.2) -> None:
        super().__init__("line", limit, approach_time)

    def value(self, ctx):
        return float(ctx.q[0] - 0.5 * ctx.q[1]), self.GRAD.copy()


def g_of(q):
    return q[0] - 0.5 * q[1]


# (q, qdot): g > 0 and heading up; g < 0 heading down; g < 0 but g + K g_dot > 0
# (the side is taken from the prediction, not from g); g > 0 but g + K g_dot < 0.
ABS_STATES = [
    ([0.2, 0.1], [0.5, 0.0]),
    ([-0.2, 0.1], [-0.4, 0.2]),
    ([-0.01, 0.0], [1.0, 0.0]),
    ([0.01, 0.0], [-1.0, 0.0]),
]


@pytest.mark.parametrize("q, qdot", ABS_STATES)
def test_absolute_limit_carries_the_larger_of_the_two_smooth_rows(q, qdot):
    """The docstring: rows ``g - limit`` and ``-g - limit``, each by eq. (24), and the
    single row carries the larger phi, ``|g + K g_dot| - limit``, with
    ``L_g phi = K sign(g + K g_dot) grad g``; sigma stays ``|g| - limit``."""
    lim, k = 0.3, 0.2
    con = Line(lim, k)
    q, qdot = np.array(q), np.array(qdot)
    g, gdot = g_of(q), Line.GRAD @ qdot
    upper, lower = (g - lim) + k * gdot, (-g - lim) - k * gdot  # eq. (24) on both one-sided rows
    rows = con.evaluate(simple_context(q, qdot, 0.0))
    assert rows.phi == pytest.approx([max(upper, lower)], abs=1e-15)
    side = 1.0 if upper >= lower else -1.0
    np.testing.assert_allclose(rows.lg, [side * k * Line.GRAD], atol=1e-15)
    assert rows.sigma == pytest.approx([abs(g) - lim], abs=1e-15)
    fd = fd_jacobian(lambda x: con.evaluate(simple_context(q, x, 0.0)).phi, qdot)
    assert_derivative_close(rows.lg, fd, what="L_g phi = d(phi)/d(qdot)")
    assert not np.any(rows.moving)


def test_absolute_limit_phi_is_continuous_where_g_crosses_zero():
    """Section 6.3 and the docstring: phi does not jump at ``g = 0``; eq. (24) applied to
    ``|g|`` itself would jump there by ``2 K |g_dot|`` (here 2)."""
    con, k, gdot = Line(0.3, 0.2), 0.2, 5.0
    qdot = np.array([gdot, 0.0])
    before = con.evaluate(simple_context([-1e-9, 0.0], qdot, 0.0)).phi[0]
    after = con.evaluate(simple_context([1e-9, 0.0], qdot, 0.0)).phi[0]
    assert abs(after - before) < 1e-8
    assert after == pytest.approx(k * gdot - 0.3, abs=1e-8)


@pytest.mark.parametrize("q", [[0.4, 0.2], [-0.4, 0.2]])
def test_absolute_limit_compute_is_abs_g_and_its_gradient(q):
    """``compute`` returns ``sigma = |g| - limit`` and its gradient where defined (g != 0),
    checked against central differences of ``|g|``; no explicit time derivative."""
    con = Line(0.3, 0.2)
    q = np.array(q)
    sigma, grad, dsdt = con.compute(simple_context(q, np.zeros(2), 0.0))
    assert sigma.shape == (1,) and grad.shape == (1, 2) and dsdt is None
    assert sigma[0] == pytest.approx(abs(g_of(q)) - 0.3)
    assert_derivative_close(grad, fd_jacobian(lambda x: np.array([abs(g_of(x)) - 0.3]), q), what="grad |g|")


@pytest.mark.parametrize("limit", [0.0, -0.1, np.nan, np.inf])
def test_absolute_limit_refuses_a_limit_that_is_not_finite_and_positive(limit):
    with pytest.raises(ConfigurationError) as err:
        Line(limit)
    assert err.value.parameter == "line.limit"


# ------------------------------------------------------------ moving constraints
def two_rows(dsdt):
    """``sigma = (q_0 - 1, q_1 - 1)``, with the explicit time derivative ``dsdt`` (Section 6.4)."""
    return FunctionConstraint(
        "pair", lambda q, t: [q[0] - 1.0, q[1] - 1.0], lambda q, t: np.eye(2), 2, 0.1, time_derivative=lambda q, t: dsdt
    )


def test_a_moving_group_marks_only_its_rows_that_move():
    """ConstraintRows.moving: a row moves where its own explicit time derivative is
    nonzero at this state; a group with none is False (not moving)."""
    ctx = simple_context([0.0, 0.0], [0.0, 0.0], 0.0)
    rows = two_rows([0.0, 0.3]).evaluate(ctx)
    assert np.asarray(rows.moving).tolist() == [False, True]
    np.testing.assert_allclose(rows.phi, [-1.0, -1.0 + 0.1 * 0.3])  # eq. (24) with Section 6.4
    assert not np.any(two_rows([0.0, 0.0]).evaluate(ctx).moving)
    assert np.asarray(two_rows([-0.2, 0.3]).evaluate(ctx).moving).tolist() == [True, True]


class TwoRows(PositionConstraint):
    """A two-row PositionConstraint whose ``compute`` returns the given sigma and
    explicit time derivative (the gradient is the identity)."""

    def __init__(self, sigma, dsdt):
        super().__init__("sub", size=2, approach_time=0.1)
        self.sigma, self.dsdt = np.asarray(sigma, dtype=float), dsdt

    def compute(self, ctx):
        return self.sigma, np.eye(2), self.dsdt


def test_a_sigma_or_time_derivative_of_the_wrong_shape_is_refused_not_broadcast():
    """PositionConstraint.evaluate checks compute()'s shapes "before any broadcasting
    could hide it": one value for two rows would otherwise reach every row."""
    ctx = simple_context(np.zeros(2), np.ones(2), 0.0)
    np.testing.assert_allclose(TwoRows([-1.0, -1.0], np.array([0.5, 0.0])).evaluate(ctx).phi, [-0.85, -0.9])
    with pytest.raises(ConfigurationError, match=r"^sub: compute\(\) returned a time derivative of shape \(1,\)"):
        TwoRows([-1.0, -1.0], np.array([0.5])).evaluate(ctx)
    with pytest.raises(
        ConfigurationError, match=r"^sub: compute\(\) returned a sigma of shape \(1,\), expected \(2,\)"
    ):
        TwoRows([-1.0], None).evaluate(ctx)
    with pytest.raises(ConfigurationError, match=r"^pair\.time_derivative: returned shape \(1,\), expected \(2,\)"):
        two_rows([0.5]).evaluate(ctx)


def test_a_one_row_result_may_come_flat_but_not_with_extra_axes():
    """FunctionConstraint: "one row may also come flat (a one-row group)"; a sigma of
    shape (1, 1) is not flat and is refused."""
    ctx = simple_context(np.zeros(2), np.zeros(2), 0.0)
    flat = FunctionConstraint("one", lambda q, t: -1.0, lambda q, t: [1.0, 0.0], 1, 0.1)
    assert flat.evaluate(ctx).phi.shape == (1,)
    nested = FunctionConstraint("one", lambda q, t: [[-1.0]], lambda q, t: [1.0, 0.0], 1, 0.1)
    with pytest.raises(ConfigurationError, match=r"^one\.sigma: returned shape \(1, 1\), expected \(1,\)"):
        nested.evaluate(ctx)


# --------------------------------------------------------------- speed constraints
class Affine(SpeedConstraint):
    """``phi = c . qdot + offset`` (affine in qdot: its value at rest is ``offset``)."""

    def __init__(self, c, offset, equality, relative_residue=0.0):
        super().__init__("affine", 1, equality=equality)
        self.c, self.offset, self.residue = np.asarray(c, dtype=float), offset, relative_residue

    def compute(self, ctx):
        value = float(self.c @ ctx.qdot)
        return np.array([value * (1.0 + self.residue) + self.offset]), self.c[None, :]


def test_a_speed_constraint_of_the_wrong_shape_is_refused_on_every_evaluation():
    """From a review: SpeedConstraint.evaluate had no shape check, so a compute() whose shapes
    changed mid-run failed with a bare NumPy broadcasting or matmul error deep in the tick
    (PositionConstraint checks on every evaluation). Now the same named error as there."""
    ctx = simple_context(np.zeros(2), [0.5, 0.0], 0.0)
    row = Affine([1.0, 0.0], 0.0, equality=False)
    assert row.evaluate(ctx).phi.shape == (1,)
    for phi, lg, words in (
        ([0.0], [[1.0, 0.0, 0.0]], r"d\(phi\)/d\(qdot\) of shape \(1, 3\), expected \(1, 2\)"),
        ([0.0, 0.0], [[1.0, 0.0]], r"phi of shape \(2,\), expected \(1,\)"),
    ):
        row.compute = lambda ctx, phi=phi, lg=lg: (np.array(phi), np.array(lg))
        with pytest.raises(ConfigurationError, match=rf"^affine: compute\(\) returned a {words}$"):
            row.evaluate(ctx)


def test_an_inequality_met_with_equality_at_rest_does_not_move():
    """``phi(q, 0) = 0`` meets ``phi <= 0``: the robot at rest keeps it (moving needs ``> 0``)."""
    rows = Affine([1.0, 0.0], 0.0, equality=False).evaluate(simple_context(np.zeros(2), [0.5, 0.0], 0.0))
    assert rows.phi[0] == 0.5 and not np.any(rows.moving)
    rows = Affine([1.0, 0.0], 0.25, equality=False).evaluate(simple_context(np.zeros(2), [-0.5, 0.0], 0.0))
    assert np.all(rows.moving)  # phi(q, 0) = 0.25 > 0: rest cannot meet it


def test_a_speed_limit_exceeded_now_is_met_at_rest_so_it_does_not_move():
    """The moving test is on ``phi(q, 0) = phi - L_g phi qdot``, not on ``phi`` itself:
    ``qdot_0 = 1.5`` breaks ``|qdot_0| <= 1`` but the robot at rest meets it."""
    rows = JointSpeedLimits(1.0, n_joints=2).evaluate(simple_context(np.zeros(2), [1.5, -0.2], 0.0))
    assert rows.phi[0] == pytest.approx(0.5)
    assert not np.any(rows.moving)


def test_a_speed_equality_ignores_round_off_but_not_a_small_offset():
    """An equality moves where ``phi(q, 0) != 0`` "up to the round-off of the subtraction"
    (the docstring): a residue 1e-12 of phi is round-off, an offset of 1e-5 is not."""
    ctx = simple_context(np.zeros(3), [1.0, -0.7, 0.4], 0.0)
    c = [0.1, 0.2, 0.3]
    assert not np.any(Affine(c, 0.0, equality=True, relative_residue=1e-12).evaluate(ctx).moving)
    assert np.all(Affine(c, 1e-5, equality=True).evaluate(ctx).moving)
    assert np.all(Affine(c, -1e-5, equality=True).evaluate(ctx).moving)


@pytest.mark.parametrize("approach_time", [[[0.1]], [[0.1, 0.2]], np.full((2, 1), 0.1)])
def test_an_approach_time_is_one_number_or_one_per_row_not_a_matrix(approach_time):
    """PositionConstraint: ``K_1,i`` "scalar or shape (m,)"; a 2-D one is refused, not flattened."""
    with pytest.raises(ConfigurationError) as err:
        FunctionConstraint("c", lambda q, t: [0, 0], lambda q, t: np.eye(2), 2, approach_time=approach_time)
    assert err.value.parameter == "c.approach_time"


# ------------------------------------------------------------ joint-limit groups
@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"joints": [-1]}, "joint_limits.joints"),
        ({"joints": [0, 0]}, "joint_limits.joints"),
        ({"joints": [0.5]}, "joint_limits.joints"),
        ({"joints": []}, "joint_limits.joints"),
        ({"lower": -np.inf}, "joint_limits.lower"),
        ({"upper": [1.0, np.nan]}, "joint_limits.upper"),
        ({"lower": [-1.0, -1.0, -1.0]}, "joint_limits.lower"),
    ],
)
def test_joint_position_limits_refusals(kwargs, parameter):
    args = {"joints": [0, 1], "lower": -1.0, "upper": 1.0} | kwargs
    with pytest.raises(ConfigurationError) as err:
        JointPositionLimits(**args)
    assert err.value.parameter == parameter


def test_joint_position_limits_name_a_joint_one_past_the_last():
    lim = JointPositionLimits([2], -1.0, 1.0)
    with pytest.raises(ConfigurationError, match="joint 2 does not exist in a system of 2 joints"):
        lim.evaluate(simple_context(np.zeros(2), np.zeros(2), 0.0))


def test_joint_speed_limits_need_at_least_one_joint():
    with pytest.raises(ConfigurationError) as err:
        JointSpeedLimits(1.0, n_joints=0)
    assert err.value.parameter == "joint_speed.n_joints"


# ------------------------------------------------------------ sliding-mode level
def test_a_row_exactly_on_its_boundary_is_not_active():
    """Eq. (17)-(19): the active rows are those with ``phi > 0``; ``phi = 0`` is not."""
    level = SlidingModeTask([JointPositionLimits([0], -1.0, 1.0, approach_time=0.1)], u_plus=10.0)
    a, b = level.equations(simple_context([1.0, 0.0], [0.0, 0.0], 0.0))  # phi_max = 1 - 1 + 0 = 0
    assert a.shape == (0, 2) and b.shape == (0,)
    a, b = level.equations(simple_context([1.0, 0.0], [1e-3, 0.0], 0.0))
    np.testing.assert_allclose(a, [[0.1, 0.0]])
    np.testing.assert_allclose(b, [-10.0])


def test_level_rows_take_one_amplitude_per_row():
    """LevelRows.equations: ``b = -u+ sign`` of the active rows, with ``u_plus`` one
    amplitude or one per row."""
    lg = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    rows = LevelRows(np.array([1.0, 2.0, -3.0]), np.zeros(3), lg, np.array([False, False, True]))
    active = np.array([True, True, True])
    sign = np.array([1.0, 1.0, -1.0])
    a, b = rows.equations(active, sign, np.array([10.0, 20.0, 30.0]))
    np.testing.assert_array_equal(a, lg)
    np.testing.assert_allclose(b, [-10.0, -20.0, 30.0])
    a, b = rows.equations(np.array([False, True, True]), sign, 5.0)
    np.testing.assert_array_equal(a, lg[1:])
    np.testing.assert_allclose(b, [-5.0, 5.0])


def test_the_level_keeps_each_groups_moving_rows():
    """LevelRows.moving: the rows of moving constraints across groups, row by row;
    None where no row moves."""
    static = JointPositionLimits([0], -1.0, 1.0)
    level = SlidingModeTask([static, two_rows([0.0, 0.3])], u_plus=10.0)
    ctx = simple_context([0.0, 0.0], [0.0, 0.0], 0.0)
    assert level.rows(ctx).moving.tolist() == [False, False, False, True]
    assert SlidingModeTask([static, two_rows([0.0, 0.0])], u_plus=10.0).rows(ctx).moving is None


@pytest.mark.parametrize("constraints", [JointPositionLimits([0], -1.0, 1.0), [JointPositionLimits([0], -1, 1), "c"]])
def test_a_level_refuses_what_is_not_a_list_of_constraints(constraints):
    with pytest.raises(ConfigurationError) as err:
        SlidingModeTask(constraints, u_plus=1.0)
    assert err.value.parameter == "constraints"


# ------------------------------------------------------------------ level 2
def tracking(**kwargs):
    args = {"weights": np.ones(2), "kp": 25.0, "kv": 10.0} | kwargs
    return TrackingTask(identity_coordination, ConstantPath((0.0, 0.0)), **args)


def test_tracking_defaults_to_the_kinematic_controller_of_eq_39():
    """The module docstring: eq. (39) is the default, as in the paper's simulations."""
    from tpsm_envs.supervisor import ReferenceSample

    task = tracking()
    assert task.mode == "kinematic"
    ctx = simple_context([0.1, -0.2], [0.3, 0.4], 0.0)
    ref = ReferenceSample(np.array([1.0, 2.0]), np.array([0.5, -0.5]), np.array([3.0, 4.0]))
    jdot = np.array([[0.0, 1.0], [2.0, 0.0]])
    a2, b2, e, edot = task.equations(ctx, ctx.q.copy(), np.eye(2), jdot, ref)
    e_exp, edot_exp = ref.v_ref - ctx.q, ref.vdot_ref - ctx.qdot
    np.testing.assert_allclose(e, e_exp)
    np.testing.assert_allclose(edot, edot_exp)
    np.testing.assert_allclose(b2, ref.vddot_ref + 25.0 * e_exp + 10.0 * edot_exp - jdot @ ctx.qdot)
    np.testing.assert_array_equal(a2, np.eye(2))


def test_a_zero_weight_is_allowed():
    """``weights``: the diagonal of W2, finite and >= 0 (a zero leaves a coordinate free)."""
    assert tracking(weights=[1.0, 0.0]).weights.tolist() == [1.0, 0.0]


@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"weights": [1.0, np.inf]}, "weights"),
        ({"weights": [np.nan, 1.0]}, "weights"),
        ({"angular": [0, 1, 1]}, "angular"),  # indices, not a mask (k = 2 here, 3 entries)
        ({"angular": [2, 0]}, "angular"),  # indices of the right count
    ],
)
def test_tracking_refusals(kwargs, parameter):
    with pytest.raises(ConfigurationError) as err:
        tracking(**kwargs)
    assert err.value.parameter == parameter


@pytest.mark.parametrize("s_end", [0.0, -1.0, np.inf, np.nan])
def test_tracking_refuses_a_path_whose_s_end_is_not_finite_and_positive(s_end):
    path = ConstantPath((0.0, 0.0), s_end=s_end)
    with pytest.raises(ConfigurationError) as err:
        TrackingTask(identity_coordination, path, np.ones(2), 25.0, 10.0)
    assert err.value.parameter == "path"


def test_tracking_refuses_a_path_that_is_not_callable():
    class NotCallable:
        s_end = 1.0

    with pytest.raises(ConfigurationError) as err:
        TrackingTask(identity_coordination, NotCallable(), np.ones(2), 25.0, 10.0)
    assert err.value.parameter == "path"


def test_a_path_step_of_exactly_pi_is_not_a_jump():
    """path_step: only an angle entry that jumps by *more than* pi is taken the short way."""
    task = tracking(angular=[False, True])
    step = task.path_step(np.array([0.0, np.pi]), np.array([0.0, 0.0]))
    assert step.tolist() == [0.0, np.pi]
    step = task.path_step(np.array([0.0, np.pi + 0.5]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(step, [0.0, 0.5 - np.pi], atol=1e-15)


# ------------------------------------------------------------ defaults and copies
def test_a_constraint_is_an_inequality_unless_told():
    """Constraint: ``equality`` False is ``phi <= 0``; a subclass that does not pass it
    gets an inequality (the SpeedConstraint docstring: ``phi(q, qdot, t) <= 0``)."""

    class Plain(SpeedConstraint):
        def __init__(self):
            super().__init__("plain", 1)

        def compute(self, ctx):
            return np.array([ctx.qdot[0]]), np.array([[1.0, 0.0]])

    assert Plain().equality is False
    assert SlidingModeTask([Plain()], u_plus=1.0).equality.tolist() == [False]


def test_constraints_and_levels_keep_their_own_lists():
    """Row names and a level's constraint list are copies: the caller's list changed
    afterwards does not change them (the level's masks and groups were built from it)."""
    names = ["left", "right"]
    con = FunctionConstraint("pair", lambda q, t: q, lambda q, t: np.eye(2), 2, 0.1, row_names=names)
    names[0] = "changed"
    assert con.row_names == ["left", "right"]
    groups = [JointPositionLimits([0], -1.0, 1.0)]
    level = SlidingModeTask(groups, u_plus=1.0)
    groups.append(JointPositionLimits([1], -1.0, 1.0, name="other"))
    assert len(level.constraints) == 1
    assert level.rows(simple_context(np.zeros(2), np.zeros(2), 0.0)).phi.shape == (2,)


def test_joint_position_limits_refuse_joints_that_are_not_a_flat_list():
    with pytest.raises(ConfigurationError) as err:
        JointPositionLimits([[0, 1]], -1.0, 1.0)
    assert err.value.parameter == "joint_limits.joints"


def test_an_equality_exactly_on_its_surface_asks_for_no_acceleration_along_it():
    """Eq. (19) for an equality row, ``L_g phi qddot_c = -sign(phi) u+``, with sign(0) = 0."""
    eq = FunctionConstraint("eq", lambda q, t: [q[0] + q[1]], lambda q, t: [[1.0, 1.0]], 1, 0.5, equality=True)
    a, b = SlidingModeTask([eq], u_plus=10.0).equations(simple_context([0.25, -0.25], [0.0, 0.0], 0.0))
    np.testing.assert_allclose(a, [[0.5, 0.5]])
    assert b.tolist() == [0.0]


@pytest.mark.parametrize("mode", ["kinematic", "switching"])
@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"u_plus": "fast"}, "u_plus"),
        ({"u_plus": None}, "u_plus"),
        ({"u_plus": -1.0}, "u_plus"),
        ({"approach_time": np.nan}, "approach_time"),
        ({"approach_time": 0.0}, "approach_time"),
    ],
)
def test_a_tracking_amplitude_or_approach_time_that_is_not_positive_is_named_in_either_mode(mode, kwargs, parameter):
    """Found by the audit: the kinematic mode took them with a bare ``float()`` (a string gave a
    ValueError, None a TypeError, -1 and NaN passed), though the fast engine packs both."""
    with pytest.raises(ConfigurationError) as err:
        tracking(mode=mode, **kwargs)
    assert err.value.parameter == parameter


@pytest.mark.parametrize("row_names", ["ab", ["a", 2], [b"a", b"b"], 2, (r for r in ["a", 1])])
def test_row_names_are_a_list_of_strings(row_names):
    """Found by the audit: the string ``"ab"`` was read as the two labels ``a`` and ``b``."""
    with pytest.raises(ConfigurationError) as err:
        FunctionConstraint("pair", lambda q, t: q, lambda q, t: np.eye(2), 2, 0.1, row_names=row_names)
    assert err.value.parameter == "pair.row_names"
    ok = FunctionConstraint("pair", lambda q, t: q, lambda q, t: np.eye(2), 2, 0.1, row_names=("a", "b"))
    assert ok.row_names == ["a", "b"]
    names = (r for r in ["c", "d"])  # a generator is read once
    assert FunctionConstraint("pair", lambda q, t: q, lambda q, t: np.eye(2), 2, 0.1, row_names=names).row_names == [
        "c",
        "d",
    ]


@pytest.mark.parametrize("n_joints", [True, 0, 1.0])
def test_joint_speed_limits_check_n_joints_with_one_limit_per_joint_too(n_joints):
    """Found by the audit: ``n_joints=True`` passed with one limit per joint (``1 == True``)."""
    with pytest.raises(ConfigurationError) as err:
        JointSpeedLimits([1.0], n_joints=n_joints)
    assert err.value.parameter == "joint_speed.n_joints"
    assert JointSpeedLimits([1.0, 2.0], n_joints=2).limits.tolist() == [1.0, 2.0]


def test_a_level_takes_its_constraints_from_any_iterable():
    """Found by the audit: a generator of constraints raised a bare TypeError (``len``)."""
    level = SlidingModeTask((JointPositionLimits([j], -1.0, 1.0, name=f"j{j}") for j in range(2)), u_plus=1.0)
    assert [c.name for c in level.constraints] == ["j0", "j1"]
    with pytest.raises(ConfigurationError) as err:
        SlidingModeTask(iter([]), u_plus=1.0)
    assert err.value.parameter == "constraints"
    with pytest.raises(ConfigurationError) as err:
        SlidingModeTask(3, u_plus=1.0)
    assert err.value.parameter == "constraints"


def test_joint_position_limits_approach_time_defaults_to_the_papers_k_and_may_be_per_row():
    """The docstring: K of eq. (24) defaults to 0.1 s (Section 7.3 iii), or one per row (2k rows:
    the upper limits, then the lower ones): phi = sigma + K sigma_dot row by row."""
    assert JointPositionLimits([0, 1], -1.0, 1.0).approach_time.tolist() == [0.1] * 4
    lim = JointPositionLimits([0, 1], -1.0, 1.0, approach_time=[0.1, 0.2, 0.3, 0.4])
    rows = lim.evaluate(simple_context([0.5, -0.5], [1.0, 2.0], 0.0))
    sigma = np.array([0.5 - 1.0, -0.5 - 1.0, -1.0 - 0.5, -1.0 + 0.5])
    sigma_dot = np.array([1.0, 2.0, -1.0, -2.0])
    np.testing.assert_allclose(rows.sigma, sigma)
    np.testing.assert_allclose(rows.phi, sigma + np.array([0.1, 0.2, 0.3, 0.4]) * sigma_dot)
    with pytest.raises(ConfigurationError) as err:
        JointPositionLimits([0, 1], -1.0, 1.0, approach_time=[0.1, 0.2])
    assert err.value.parameter == "joint_limits.approach_time"
