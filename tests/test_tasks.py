"""Tasks of the lower priority levels (tpsm_envs.supervisor.tasks): eq. (39),
eq. (35), eq. (40) and the sliding-mode level (eqs. 18-19, 27).

Rows are compared with the paper's formulas written out here; the closed-loop
tests compare with the analytic solutions of the error dynamics (eq. 37 for the
kinematic controller, the sliding surface of eq. 30 for the switching law).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ConstantPath, run_closed_loop, simple_context, small_supervisor

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.supervisor import (
    FunctionConstraint,
    JointDamping,
    JointPositionLimits,
    ReferenceSample,
    SlidingModeTask,
    TrackingTask,
)


def two_link_coordination(ctx):
    """v = (end point of a planar 2R arm, its absolute angle), J_pq = dv/dq."""
    q1, q2 = ctx.q
    c1, s1, c12, s12 = np.cos(q1), np.sin(q1), np.cos(q1 + q2), np.sin(q1 + q2)
    v = np.array([c1 + c12, s1 + s12, q1 + q2])
    jac = np.array([[-s1 - s12, -s12], [c1 + c12, c12], [1.0, 1.0]])
    return v, jac


ANGULAR = (False, False, True)


def sample_inputs(rng):
    ctx = simple_context(rng.standard_normal(2), rng.standard_normal(2), 0.0)
    v, jac = two_link_coordination(ctx)
    jac_dot = rng.standard_normal((3, 2))
    ref = ReferenceSample(rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(3))
    return ctx, v, jac, jac_dot, ref


def test_kinematic_controller_rows_are_eq_39():
    rng = np.random.default_rng(39)
    w = np.array([1.0, 0.5, 0.1])
    task = TrackingTask(two_link_coordination, ConstantPath((0, 0, 0)), w, kp=400.0, kv=40.0, angular=ANGULAR)
    for _ in range(5):
        ctx, v, jac, jac_dot, ref = sample_inputs(rng)
        a2, b2, e, edot = task.equations(ctx, v, jac, jac_dot, ref)
        e_exp = ref.v_ref - v
        e_exp[2] = np.arctan2(np.sin(e_exp[2]), np.cos(e_exp[2]))
        edot_exp = ref.vdot_ref - jac @ ctx.qdot
        vddot_c = ref.vddot_ref + 400.0 * e_exp + 40.0 * edot_exp
        np.testing.assert_allclose(e, e_exp, atol=1e-14)
        np.testing.assert_allclose(edot, edot_exp, atol=1e-14)
        np.testing.assert_allclose(a2, np.diag(w) @ jac, atol=1e-14)
        np.testing.assert_allclose(b2, np.diag(w) @ (vddot_c - jac_dot @ ctx.qdot), atol=1e-11)


def test_switching_law_rows_are_eq_35():
    """``L_g phi_2 qddot = -sign(phi_2) u_2+`` with ``L_g phi_2 = -K_2,1 J_pq`` (eq. 33)
    and ``phi_2 = e + K_2,1 e_dot`` (eq. 30), weighted by W_2 and divided by -K_2,1."""
    rng = np.random.default_rng(35)
    w = np.array([1.0, 0.5, 0.1])
    task = TrackingTask(
        two_link_coordination,
        ConstantPath((0, 0, 0)),
        w,
        kp=1.0,
        kv=1.0,
        angular=ANGULAR,
        mode="switching",
        u_plus=7.0,
        approach_time=0.2,
    )
    for _ in range(5):
        ctx, v, jac, jac_dot, ref = sample_inputs(rng)
        a2, b2, e, edot = task.equations(ctx, v, jac, jac_dot, ref)
        phi2 = e + 0.2 * edot
        lg = -0.2 * jac  # eq. (33)
        np.testing.assert_allclose(a2, np.diag(w) @ lg / -0.2, atol=1e-14)
        np.testing.assert_allclose(b2, -w * np.sign(phi2) * 7.0 / -0.2, atol=1e-13)


def test_tracking_error_wraps_angles_only():
    task = TrackingTask(two_link_coordination, ConstantPath((0, 0, 0)), np.ones(3), 1.0, 1.0, angular=ANGULAR)
    e = task.error(np.array([2 * np.pi, 2 * np.pi, np.pi - 0.05]), np.array([0.0, 0.0, -np.pi + 0.05]))
    np.testing.assert_allclose(e, [2 * np.pi, 2 * np.pi, -0.1], atol=1e-12)


def test_joint_damping_is_eq_40():
    task = JointDamping(50.0)
    ctx = simple_context(np.zeros(3), np.array([1.0, -2.0, 0.5]), 0.0)
    a3, b3 = task.equations(ctx)
    np.testing.assert_array_equal(a3, np.eye(3))
    np.testing.assert_allclose(b3, [-50.0, 100.0, -25.0])
    with pytest.raises(ConfigurationError) as err:
        JointDamping(-1.0)
    assert err.value.parameter == "gain"  # the argument, as the caller spells it


@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"weights": [1.0, -1.0, 1.0]}, "weights"),
        ({"kp": -1.0}, "kp"),
        ({"kv": np.nan}, "kv"),
        ({"mode": "pid"}, "mode"),
        ({"mode": "switching", "u_plus": 0.0}, "u_plus"),
        ({"mode": "switching", "approach_time": -0.1}, "approach_time"),
        ({"angular": (True, False)}, "angular"),
    ],
)
def test_tracking_task_validation(kwargs, parameter):
    args = {"weights": np.ones(3), "kp": 1.0, "kv": 1.0} | kwargs
    with pytest.raises(ConfigurationError) as err:
        TrackingTask(two_link_coordination, ConstantPath((0, 0, 0)), **args)
    assert err.value.parameter == parameter


# ------------------------------------------------------------ sliding-mode level
def level_with_rows():
    ineq = FunctionConstraint("ineq", lambda q, t: [q[0] - 1.0, q[1] - 1.0], lambda q, t: np.eye(2), 2, 0.1)
    eq = FunctionConstraint("eq", lambda q, t: [q[0] + q[1]], lambda q, t: [[1.0, 1.0]], 1, 0.5, equality=True)
    return SlidingModeTask([ineq, eq], u_plus=10.0)


def test_sliding_mode_level_rows_are_eqs_18_19_27():
    level = level_with_rows()
    assert level.size == 3 and level.equality.tolist() == [False, False, True]
    assert level.groups == {"ineq": slice(0, 2), "eq": slice(2, 3)}
    assert level.row_names == ["ineq[0]", "ineq[1]", "eq"]
    # Row 0 active (phi > 0), row 1 inactive, the equality always active with -sign(phi) u+.
    ctx = simple_context(np.array([0.95, 0.0]), np.array([1.0, 0.0]), 0.0)
    rows = level.rows(ctx)
    np.testing.assert_allclose(rows.phi, [0.95 - 1 + 0.1, -1.0, 0.95 + 0.5])
    a, b = level.equations(ctx)
    np.testing.assert_allclose(a, [[0.1, 0.0], [0.5, 0.5]])
    np.testing.assert_allclose(b, [-10.0, -10.0])
    ctx = simple_context(np.array([-0.5, 0.0]), np.array([0.0, 0.0]), 0.0)
    a, b = level.equations(ctx)
    np.testing.assert_allclose(a, [[0.5, 0.5]])
    np.testing.assert_allclose(b, [10.0])  # phi_eq = -0.5 < 0: -sign(phi) u+ = +u+


def test_sliding_mode_level_validation():
    ineq = JointPositionLimits([0], [-1.0], [1.0])
    with pytest.raises(ConfigurationError) as err:
        SlidingModeTask([ineq], u_plus=0.0)
    assert err.value.parameter == "u_plus"
    with pytest.raises(ConfigurationError) as err:
        SlidingModeTask([], u_plus=1.0)
    assert err.value.parameter == "constraints"
    with pytest.raises(ConfigurationError) as err:
        SlidingModeTask([ineq, JointPositionLimits([0], [-2.0], [2.0])], u_plus=1.0)
    assert err.value.parameter == "constraints"


# ------------------------------------------------------------------ closed loop
def far_limits():
    """A level 1 that never becomes active in these runs."""
    return [JointPositionLimits([0], [-100.0], [100.0], approach_time=0.1)]


def test_kinematic_controller_gives_the_error_dynamics_of_eq_37():
    """``e'' + K2v e' + K2p e = 0``; K2p = 25, K2v = 10 is critically damped:
    ``e(t) = e0 (1 + 5 t) exp(-5 t)`` from rest."""
    ts = 1e-3
    sup = small_supervisor(far_limits(), ConstantPath((1.0,)), n=1, sample_time=ts, kp=25.0, kv=10.0, damping=0.0)
    run = run_closed_loop(sup, [0.0], [0.0], ticks=1000)
    t, e = run["t"], run["e"][:, 0]
    expected = (1 + 5 * t) * np.exp(-5 * t)
    assert np.max(np.abs(e - expected)) < 5e-3
    assert e[-1] < 0.05


def test_switching_law_reaches_the_surface_in_finite_time_then_slides():
    """Eq. (35) on ``v = q`` with e(0) = 1 from rest: while ``phi_2 > 0``,
    ``qddot = u2+ / K21``, so ``phi_2(t) = 1 - u2+ t - u2+ t^2 / (2 K21)`` reaches
    zero at ``t_r = 0.0732 s`` (u2+ = 10, K21 = 0.1); then ``e + K21 e' = 0``
    within the chattering band and e decays with time constant K21.

    The band: each sample moves ``phi_2`` by ``Ts (L_f phi_2 -+ u2+)`` with
    ``L_f phi_2 = e_dot`` here (eq. 34), so ``|phi_2| <= Ts (u2+ + |e_dot|)``; eq.
    (41) is the same Euler bound without the drift term."""
    ts, u2, k21 = 5e-4, 10.0, 0.1
    sup = small_supervisor(
        far_limits(),
        ConstantPath((1.0,)),
        n=1,
        sample_time=ts,
        damping=0.0,
        tracking_kwargs={"mode": "switching", "u_plus": u2, "approach_time": k21},
    )
    run = run_closed_loop(sup, [0.0], [0.0], ticks=1000)
    t, e, edot = run["t"], run["e"][:, 0], run["edot"][:, 0]
    phi2 = e + k21 * edot
    t_reach = (-u2 + np.sqrt(u2 * u2 + 2 * u2 / k21)) / (u2 / k21)
    assert t_reach == pytest.approx(0.0732, abs=1e-4)
    first = int(np.argmax(phi2 <= 0.0))
    assert abs(t[first] - t_reach) <= 2 * ts
    after = phi2[first:]
    band = ts * (u2 + np.max(np.abs(edot[first:])))
    assert np.max(np.abs(after)) <= band * 1.01
    assert np.min(after) < -0.5 * ts * u2 and np.max(after) > 0.0  # two-sided chattering
    pred = e[first] * np.exp(-(t[first:] - t[first]) / k21)
    assert np.max(np.abs(e[first:] - pred)) <= np.max(np.abs(after)) * 1.05


@pytest.mark.parametrize("damping", [0.0, 0.3])
def test_switching_law_rows_are_damped_as_the_kinematic_ones(damping):
    """Eq. (35) enters the solve divided by -K21, as ``W2 J qddot = W2 sign(phi_2) u2+ / K21``:
    the rows of eq. (39), so a level-2 damping lambda keeps ``s^2 / (s^2 + lambda^2)`` of
    the command on both modes (here s = 1: 92 % at 0.3). On eq. (35)'s own rows,
    K21 times smaller, it kept 10 % (s = 0.1), and the error was not removed (below)."""
    u2, k21 = 10.0, 0.1
    sup = small_supervisor(
        far_limits(),
        ConstantPath((1.0,)),
        n=1,
        damping=(0.0, damping),
        tracking_kwargs={"mode": "switching", "u_plus": u2, "approach_time": k21},
    )
    run = run_closed_loop(sup, [0.0], [0.0], ticks=2)
    assert run["qddot"][0, 0] == pytest.approx(u2 / k21 / (1.0 + damping**2), rel=1e-9)


@pytest.mark.parametrize("engine", ["reference", "fast"])
def test_switching_law_removes_the_planar_initial_error_at_the_scenarios_damping(engine):
    """The planar scenario in eq. (35)'s mode at its own level-2 damping (0.3) removes the
    initial error (0.22 m) about as fast as eq. (39) does: |e_xy| < 1 cm at 0.35 s (7 mm;
    with the rows undivided it was 0.25 m)."""
    import tpsm_envs
    from tpsm_envs import scenarios

    sc = scenarios.make("planar", level2_mode="switching")
    tr = tpsm_envs.simulate(sc, duration=0.36, engine=engine)
    k = int(np.searchsorted(tr.t, 0.35))
    assert np.linalg.norm(tr.e[k, :2]) < 0.01
    assert np.linalg.norm(tr.e[0, :2]) > 0.2


def test_path_step_of_a_wrapping_angle_is_the_short_way_round():
    """An angular entry that crosses +-pi (a jump of nearly 2 pi) steps the short way
    round; position entries are never wrapped (a mutation audit: a 2 pi threshold passed)."""
    from tpsm_envs import scenarios

    tracking = scenarios.make("planar").supervisor.tracking  # angular = (False, False, True)
    prev = np.array([0.5, -0.25, np.pi - 0.01])
    now = np.array([0.75, -0.5, -np.pi + 0.02])  # +0.03 rad across the wrap
    np.testing.assert_allclose(tracking.path_step(now, prev), [0.25, -0.25, 0.03], atol=1e-12)
    np.testing.assert_allclose(tracking.path_step(prev, now), [-0.25, 0.25, -0.03], atol=1e-12)
    np.testing.assert_allclose(tracking.path_step(np.array([5.0, 0, 0]), np.array([0.0, 0, 0])), [5.0, 0, 0])
