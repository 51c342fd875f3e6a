"""The supervisor (tpsm_envs.supervisor.core, autoregulation).

* Sliding-mode invariance on small problems with known answers (Sections
  4.2, 4.2.1, 5.3, 5.6): a point mass pushed into a position limit, a phi-infeasible
  start that reaches phi = 0 in finite time, a two-sided equality. Both switching
  rules.
* Priority in a tick: level 2 never changes what level 1 gets.
* The safe stop of Section 5.3.1: reasons, the brake.
* Speed auto-regulation, eqs. (42)-(44), and the path parameter.
* The start-state check and the configuration checks.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import BAND, TS, U_PLUS, ConstantPath, K, RampPath, run_closed_loop, small_supervisor

from tpsm_envs import scenarios
from tpsm_envs.backends import make_engine
from tpsm_envs.errors import ConfigurationError, InfeasibleStartError
from tpsm_envs.supervisor import (
    AbortReason,
    Command,
    FunctionConstraint,
    JointPositionLimits,
    SupervisorConfig,
)
from tpsm_envs.supervisor.autoregulation import repeated_violation, update_speed_factor

SWITCHING = ["current", "predictive"]

# The small problems (tests/helpers.py): Ts = 0.5 ms, u+ = 10, K = 0.1 s, so the band Ts u+ = 5e-3.
#: Relative slack on the band: the predictive rule leaves a second-order error.
BAND_SLACK = 1.05


def limit_problem(switching, **config):
    """One joint, ``sigma = q - 0.5 <= 0`` (eq. 24 with K), level 2 drives q to 1.5."""
    limit = JointPositionLimits([0], lower=[-10.0], upper=[0.5], approach_time=K)
    config.setdefault("damping", (0.0, 0.01))
    return small_supervisor(
        [limit], ConstantPath((1.5,)), n=1, u_plus=U_PLUS, sample_time=TS, switching=switching, **config
    )


_RUNS: dict = {}


def cached_run(key, build):
    if key not in _RUNS:
        _RUNS[key] = build()
    return _RUNS[key]


def pushed_into_limit(switching):
    """From rest at q = 0: level 2 (K2p = 25) pushes into the limit for 0.6 s."""
    return cached_run(("limit", switching), lambda: run_closed_loop(limit_problem(switching), [0.0], [0.0], 1200))


# ------------------------------------------------------------------ sliding mode
@pytest.mark.parametrize("switching", SWITCHING)
def test_inequality_stays_within_the_chattering_band(switching):
    """Eq. (41): ``phi <= Ts u+``, and the original constraint ``sigma <= 0`` holds."""
    run = pushed_into_limit(switching)
    phi, sigma = run["phi"][:, 0], run["sigma"][:, 0]
    assert np.max(phi) <= BAND * BAND_SLACK
    assert np.max(sigma) <= 0.0
    # Level 2 really pushes: without level 1 q would pass 0.5 (set point 1.5).
    assert np.max(phi) > -BAND and run["q"][-1, 0] > 0.49
    assert np.any(run["active"][:, 0])
    assert all(r == "" for r in run["reason"])


@pytest.mark.parametrize("switching", SWITCHING)
def test_on_the_sliding_surface_sigma_decays_with_time_constant_k(switching):
    """Section 4.2.1: on ``phi = sigma + K sigma' = 0``, ``sigma(t) = sigma0 exp(-t / K)``.

    Exactly, ``sigma(t) - sigma0 exp(-t/K) = int exp(-(t - tau)/K) phi(tau) / K dtau``, so
    the deviation is bounded by ``max |phi|`` over the interval (the band)."""
    run = pushed_into_limit(switching)
    t, phi, sigma = run["t"], run["phi"][:, 0], run["sigma"][:, 0]
    k0 = int(np.argmax(phi > -BAND))  # contact: phi enters the band
    sigma0 = sigma[k0]
    assert sigma0 < -20 * BAND  # the decay is measured far from the band
    pred = sigma0 * np.exp(-(t[k0:] - t[k0]) / K)
    bound = np.max(np.abs(phi[k0:])) * BAND_SLACK
    assert bound <= 1.5 * BAND
    assert np.max(np.abs(sigma[k0:] - pred)) <= bound
    # One time constant after contact sigma has fallen by e (to within the band, 2 % of sigma0).
    k1 = k0 + round(K / TS)
    assert sigma[k1] / sigma0 == pytest.approx(np.exp(-1.0), rel=0.03)


@pytest.mark.parametrize("switching", SWITCHING)
def test_phi_reaches_zero_in_finite_time_from_a_phi_infeasible_start(switching):
    """Start inside the limit (sigma = -0.5) but moving at 8 rad/s towards it, so
    phi(0) = -0.5 + 0.1 * 8 = 0.3 > 0. While active, ``K qddot = -u+``, so
    ``phi(t) = 0.3 + (8 - u+) t - u+ t^2 / (2 K)``, zero at t = 0.06 s, and
    ``sigma(t) = -0.5 + 8 t - u+ t^2 / (2 K)`` is still -0.2 there; then phi stays
    in the band and sigma never becomes positive."""
    sup = limit_problem(switching, max_excursion=np.inf)  # phi(0) is 60 bands: no excursion stop
    run = run_closed_loop(sup, [0.0], [8.0], 400, check=False)
    t, phi, sigma = run["t"], run["phi"][:, 0], run["sigma"][:, 0]
    assert not run["aborted"].any()
    assert phi[0] == pytest.approx(0.3)
    k_reach = int(np.argmax(phi <= 0.0))
    assert t[k_reach] == pytest.approx(0.06, abs=1.5 * TS)
    expected = 0.3 + (8 - U_PLUS) * t[:k_reach] - U_PLUS * t[:k_reach] ** 2 / (2 * K)
    np.testing.assert_allclose(phi[:k_reach], expected, atol=1e-9)
    np.testing.assert_allclose(sigma[:k_reach], -0.5 + 8 * t[:k_reach] - 50 * t[:k_reach] ** 2, atol=1e-9)
    assert np.all(np.diff(phi[: k_reach + 1]) < 0)
    assert sigma[k_reach] == pytest.approx(-0.2, abs=2e-3)
    assert np.max(sigma) <= 0.0
    assert np.max(phi[k_reach:]) <= BAND * BAND_SLACK


def equality_problem(switching, direction):
    """Two joints, the equality ``sigma = q1 + q2 - 0.2 = 0`` (a rigid link), started
    off the surface (sigma = -0.1, at rest); level 2 pulls ``direction * (1, 0.3)``
    away from the start, i.e. across the surface and along it."""
    con = FunctionConstraint("link", lambda q, t: [q[0] + q[1] - 0.2], lambda q, t: [[1.0, 1.0]], 1, K, equality=True)
    target = (0.1 + direction * 1.0, 0.0 + direction * 0.3)
    sup = small_supervisor(
        [con],
        ConstantPath(target),
        n=2,
        u_plus=U_PLUS,
        sample_time=TS,
        kp=100.0,
        kv=20.0,
        switching=switching,
        damping=(0.0, 0.01),
        max_excursion=np.inf,  # the start is 20 bands off the surface: no excursion stop
    )
    return run_closed_loop(sup, [0.1, 0.0], [0.0, 0.0], 1200, check=False)


@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.parametrize("switching", SWITCHING)
def test_equality_is_reached_and_held_two_sided(switching, direction):
    """From phi(0) = -0.1 < 0 the equality pulls phi *up* (two-sided sliding):
    with ``K grad(sigma) qddot = +u+`` from rest, ``phi(t) = -0.1 + u+ t + u+ t^2 / (2K)``,
    zero at t = 9.54 ms. Then phi stays in the two-sided band whichever way level 2
    pulls, sigma decays with time constant K, and level 2 still moves q along the
    surface.

    The band: a sample moves phi by ``Ts (L_f phi -+ u+)``, with the drift
    ``L_f phi = sigma'`` (eq. 23), so ``|phi| <= Ts (u+ + |sigma'|)``, eq. (41) plus
    the drift; the predictive rule cancels the drift and keeps ``|phi| <= Ts u+``."""
    run = cached_run(("eq", switching, direction), lambda: equality_problem(switching, direction))
    t, phi, sigma = run["t"], run["phi"][:, 0], run["sigma"][:, 0]
    k_reach = int(np.argmax(phi >= 0.0))
    t_reach = (-U_PLUS + np.sqrt(U_PLUS**2 + 2 * U_PLUS / K * 0.1)) / (U_PLUS / K)
    assert t_reach == pytest.approx(9.54e-3, abs=1e-5)
    assert t[k_reach] == pytest.approx(t_reach, abs=1.5 * TS)
    held = phi[k_reach:]
    drift = np.max(np.abs((phi - sigma) / K))  # |sigma'| = |phi - sigma| / K
    assert np.max(np.abs(held)) <= TS * (U_PLUS + drift) * 1.01
    if switching == "predictive":
        assert np.max(np.abs(held)) <= BAND * BAND_SLACK
    assert np.min(held) < 0.0 < np.max(held)
    pred = sigma[k_reach] * np.exp(-(t[k_reach:] - t[k_reach]) / K)
    assert np.max(np.abs(sigma[k_reach:] - pred)) <= np.max(np.abs(held)) * BAND_SLACK
    assert abs(sigma[-1]) < 1e-3
    # Along the surface (q1 - q2) level 2 is free: its set point is 0.1 + 0.7 * direction.
    diff = run["q_final"][0] - run["q_final"][1]
    assert diff == pytest.approx(0.1 + 0.7 * direction, abs=0.03)


# ------------------------------------------------------- priority within a tick
def planar_state_with_active_rows(sup, q0):
    """A joint speed at the paper's q(0) that makes the bar-length equality
    phi = +0.003 and the x-limit row of point 6 phi = +0.02 (active), with the
    bar angle inside (phi = -0.02)."""
    rows = sup.level1.rows(sup.context(q0, np.zeros(6), 0.0))
    idx = [0, 6, 13]  # bar_length, x_max[6], bar_angle
    want = np.array([0.003, 0.02, -0.02])
    g = rows.lg[idx] / 0.1
    qd = np.linalg.lstsq(g, (want - rows.sigma[idx]) / 0.1, rcond=None)[0]
    rows = sup.level1.rows(sup.context(q0, qd, 0.0))
    np.testing.assert_allclose(rows.phi[idx], want, atol=1e-12)
    return qd, rows


@pytest.mark.parametrize("switching", SWITCHING)
@pytest.mark.parametrize("damping", [(0.0, 0.1), (1e-3, 0.1)])
def test_level_2_never_disturbs_level_1_in_a_tick(switching, damping):
    """The realised ``L_g phi_1 qddot`` of the active rows is ``b_1 = -u1+`` (eq. 27)
    whatever level 2 asks (set-point offsets up to 5 m), while qddot itself changes."""
    sc = scenarios.make("planar", switching=switching, damping=damping)
    sup = sc.supervisor
    qd, rows = planar_state_with_active_rows(sup, sc.q0)
    expected_active = rows.phi > 0.0
    assert expected_active.sum() == 2
    state = sup.initial_state(sc.q0, qd, check=False)
    realised, commands = [], []
    rng = np.random.default_rng(5)
    for offset in (None, np.array([0.3, -0.2, 0.05]), 5.0 * rng.standard_normal(3)):
        info = sup.tick(state.copy(), sc.q0, qd, Command(offset=offset))
        assert info.reason == ""
        np.testing.assert_array_equal(info.active, expected_active)
        realised.append(rows.lg[expected_active] @ info.qddot)
        commands.append(info.qddot)
    # Both active rows have phi > 0, so b_1 = -u1+ for each (eq. 27; two-sided sign + for the equality).
    tol = 1e-9 if damping[0] == 0.0 else 1e-3
    for r in realised:
        np.testing.assert_allclose(r, [-10.0, -10.0], rtol=tol)
        np.testing.assert_allclose(r, realised[0], rtol=1e-9)
    assert np.linalg.norm(commands[2] - commands[0]) > 1.0


@pytest.mark.parametrize("damping", [(0.0, 0.0, 0.0), (1e-3, 0.1, 0.1), (1e-3, 0.1, 0.01)])
def test_level_3_never_disturbs_levels_1_and_2_in_a_tick(damping):
    """Level 3 (eq. 40, ``qddot = -K3 qdot``) acts only in the null space of levels 1 and 2 (eq. 13):
    with K3 = 0, 50 (the paper's) or 500 the realised level-1 rows ``L_g phi_1 qddot`` and the
    coordination acceleration ``J qddot`` of level 2 are the same, while qddot changes. The planar
    state has two active level-1 rows and three tracking rows on six joints: one joint is left, and
    the joints move along it too (else level 3 has nothing to brake)."""
    ticks = []
    for k3 in (0.0, 50.0, 500.0):
        sc = scenarios.make("planar", damping=damping, K3=k3)
        sup = sc.supervisor
        qd, rows = planar_state_with_active_rows(sup, sc.q0)
        active = rows.phi > 0.0
        _, jac = sup.tracking.coordination(sup.context(sc.q0, qd, 0.0))
        free = np.linalg.svd(np.vstack([rows.lg[active], jac]))[2][-1]  # the joint left to level 3
        qd = qd + 0.5 * free  # leaves the active rows' phi and v as they were
        info = sup.tick(sup.initial_state(sc.q0, qd, check=False), sc.q0, qd, Command())
        assert info.reason == "" and np.array_equal(info.active, active)
        ticks.append((rows.lg[active] @ info.qddot, jac @ info.qddot, info.qddot))
    (l1, l2, qddot), others = ticks[0], ticks[1:]
    for o1, o2, o_qddot in others:
        np.testing.assert_allclose(o1, l1, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(o2, l2, rtol=1e-9, atol=1e-9)
        assert np.linalg.norm(o_qddot - qddot) > 1.0  # level 3 did act


# ----------------------------------------------------------------- safe stop
def contradictory_problem():
    """Two joints; two *equalities* on joint 0 that cannot both hold
    (q0 = 0 and q0 = 0.5), so level 1 is infeasible at any state."""
    rows = [
        FunctionConstraint("at_0", lambda q, t: [q[0]], lambda q, t: [[1.0, 0.0]], 1, K, equality=True),
        FunctionConstraint("at_half", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0, 0.0]], 1, K, equality=True),
    ]
    return small_supervisor(rows, ConstantPath((0.0, 0.0)), n=2, u_plus=U_PLUS, sample_time=TS)


def test_infeasible_level_1_aborts_with_a_reason_and_freezes_the_path():
    sup = contradictory_problem()
    with pytest.raises(InfeasibleStartError):
        sup.initial_state([0.25, 0.0], [1.0, 2.0])
    run = run_closed_loop(sup, [0.25, 0.0], [1.0, 2.0], 200, check=False)
    assert run["reason"][0] == AbortReason.LEVEL1_INFEASIBLE == "level1_infeasible"
    assert np.all(run["aborted"]) and set(run["reason"]) == {"level1_infeasible"}
    assert np.all(run["level1_residual"] > 0.5 * U_PLUS)
    # The stop latches at the end of the first tick: that tick's sdot moved s,
    # every later tick has f_AR = 0 and a frozen path.
    assert np.all(run["f_ar"] == 0.0) and np.all(run["sdot"][1:] == 0.0)
    assert np.all(run["s"] == run["s"][0])
    assert np.all(np.isfinite(run["qddot"]))


def test_after_a_safe_stop_the_brake_decelerates_the_joints_it_is_free_to_move():
    """Joint 1 is outside the (infeasible) level-1 rows: the brake ``qddot = -k qdot``
    (k = brake_gain = 50 1/s) stops it exponentially."""
    sup = contradictory_problem()
    run = run_closed_loop(sup, [0.25, 0.0], [1.0, 2.0], 200, check=False)
    k = sup.config.brake_gain
    np.testing.assert_allclose(run["qddot"][:, 1], -k * run["qdot"][:, 1], rtol=1e-3)
    # Sampled: qdot_1(k) = 2 (1 - Ts k)^k, about 2 exp(-k t).
    assert run["qdot_final"][1] == pytest.approx(2.0 * (1 - TS * k) ** 200, rel=0.01)
    assert run["qdot_final"][1] < 0.02 * 2.0


def test_after_an_infeasible_level_1_the_brake_stops_every_joint():
    sup = contradictory_problem()
    run = run_closed_loop(sup, [0.25, 0.0], [1.0, 2.0], 200, check=False)
    assert np.max(np.abs(run["qdot_final"])) < 0.1 * 1.0


def circle_and_contradictory_limits(switching="predictive"):
    """Three joints. Level 1: the equality ``sigma = |(q0, q1)| - 1 = 0`` (a point held on the
    unit circle) and, on joint 2, the inequalities ``q2 <= 0.1`` and ``q2 >= 0.2``, which
    cannot both hold. From ``q2 = 0.15`` both are violated, so level 1 as a whole is
    infeasible at the first tick, but its equality alone is not."""

    def radius(q, t):
        return [np.hypot(q[0], q[1]) - 1.0]

    def radius_gradient(q, t):
        r = np.hypot(q[0], q[1])
        return [[q[0] / r, q[1] / r, 0.0]]

    rows = [
        FunctionConstraint("circle", radius, radius_gradient, 1, K, equality=True),
        FunctionConstraint("below", lambda q, t: [q[2] - 0.1], lambda q, t: [[0.0, 0.0, 1.0]], 1, K),
        FunctionConstraint("above", lambda q, t: [0.2 - q[2]], lambda q, t: [[0.0, 0.0, -1.0]], 1, K),
    ]
    return small_supervisor(
        rows, ConstantPath((1.0, 0.0, 0.0)), n=3, u_plus=U_PLUS, sample_time=TS, switching=switching
    )


@pytest.mark.parametrize("switching", SWITCHING)
def test_the_brake_keeps_the_equalities_when_only_the_inequalities_are_infeasible(switching):
    """Section 5.3.1's brake keeps what level 1 can still meet: here the equality.

    The point moves along the circle at 10 rad/s. A plain joint brake ``qddot = -k qdot``
    would stop it on a straight tangent, 10 / k = 0.2 further, off the circle by
    ``sqrt(1 + 0.2^2) - 1 = 0.02``, four bands. The brake keeps the equality's sliding mode
    instead, so the point stops on the circle, and drops only the contradictory pair."""
    sup = circle_and_contradictory_limits(switching)
    run = run_closed_loop(sup, [1.0, 0.0, 0.15], [0.0, 10.0, 0.0], 400, check=False)
    assert run["reason"][0] == "level1_infeasible" and np.all(run["aborted"])
    # Every tick after the stop meets the equality row (residual of the rows kept).
    assert np.max(run["level1_residual"][1:]) <= sup.config.level1_tolerance * U_PLUS
    assert np.all(run["active"][1:, 0]) and not np.any(run["active"][1:, 1:])
    # The point stays on the circle while it stops (switching on phi(k) lets phi drift one
    # more tick, Ts K |qdot|^2 = one band at the start) ...
    assert np.max(np.abs(run["phi"][:, 0])) <= BAND * (BAND_SLACK if switching == "predictive" else 2.0)
    assert np.max(np.abs(run["sigma"][:, 0])) <= BAND
    assert np.hypot(*run["qdot_final"][:2]) < 0.05 * 10.0
    # ... and the free joint 2 is braked: it never moves.
    assert np.max(np.abs(run["q"][:, 2] - 0.15)) == 0.0


@pytest.mark.parametrize("switching", SWITCHING)
def test_the_brake_drops_a_moving_equality_and_stops_inside_the_limits(switching):
    """A moving equality (Section 6.4) drives joint 0 at 0.2 rad/s into its limit q0 <= 0.3
    (found by a review: the brake kept the equality, followed it through the limit to
    q0 = 0.8 and never stopped). Level 1 becomes infeasible where the two meet; the brake
    then keeps neither the moving row (it cannot be followed to rest) nor the infeasible
    pair, and stops joint 0 inside its limit."""
    drive = FunctionConstraint(
        "drive",
        lambda q, t: [q[0] - 0.2 * t],
        lambda q, t: [[1.0, 0.0]],
        1,
        K,
        equality=True,
        time_derivative=lambda q, t: [-0.2],
    )
    limit = JointPositionLimits([0], [-1.0], [0.3], approach_time=K)
    sup = small_supervisor(
        [drive, limit], ConstantPath((0.0, 0.5)), n=2, u_plus=U_PLUS, sample_time=TS, switching=switching
    )
    assert list(sup.level1.rows(sup.context(np.zeros(2), np.zeros(2), 0.0)).moving) == [True, False, False]
    ctx = sup.context(np.zeros(2), np.zeros(2), 0.0)
    grasp = FunctionConstraint("grasp", lambda q, t: [q[1]], lambda q, t: [[0.0, 1.0]], 1, K, True, lambda q, t: [0.0])
    assert not grasp.evaluate(ctx).moving  # a zero rate does not move: the brake keeps it
    assert sup.level1.stack([limit.evaluate(ctx)]).moving is None
    run = run_closed_loop(sup, [0.0, 0.0], [0.0, 0.0], 8_000)  # 4 s; the drive reaches 0.3 at 1.5 s
    stop = int(np.argmax(run["aborted"]))
    assert run["reason"][-1] == "level1_infeasible" and 1.0 < run["t"][stop] < 1.6
    assert not np.any(run["active"][stop + 1 :, 0])  # the moving row is never kept by the brake
    assert np.max(run["sigma"][:, 2]) <= BAND  # joint 0 stays inside its limit (row 2: upper)
    assert np.max(np.abs(run["qdot_final"])) < 1e-6  # and comes to rest
    assert np.all(np.isfinite(run["qddot"]))


def test_predictive_switching_adds_a_row_that_the_command_would_push_across():
    """The predictive rule (Section 6.1's one-step prediction, SupervisorConfig.switching) adds a row when the
    *commanded* step would make ``phi(k+1) > 0``, not only when its drift would.

    At rest 1e-4 below the limit ``q <= 0.5``, level 2 asks qddot = K2p (1.5 - q) = 25,
    which in one tick moves phi by ``Ts K qddot = 1.25e-3``: across. With the prediction
    the row is active at once (``K qddot = -u+``) and phi(k+1) stays below zero; with
    switching on phi(k) it enters a tick late, with phi(k+1) > 0."""
    ticks = {}
    for switching in SWITCHING:
        run = run_closed_loop(limit_problem(switching), [0.5 - 1e-4], [0.0], 2)
        assert run["phi"][0, 0] == pytest.approx(-1e-4)
        ticks[switching] = run
    pred, cur = ticks["predictive"], ticks["current"]
    assert pred["active"][0, 0] and pred["qddot"][0, 0] == pytest.approx(-U_PLUS / K)
    assert pred["phi"][1, 0] < 0.0
    assert not cur["active"][0, 0] and cur["qddot"][0, 0] == pytest.approx(25.0, rel=1e-3)
    assert cur["phi"][1, 0] > 0.0 and cur["active"][1, 0]


@pytest.mark.parametrize("where", ["q", "qdot"])
def test_nonfinite_state_gives_reason_nonfinite_and_a_finite_brake_command(where):
    sc = scenarios.make("planar")
    sup = sc.supervisor
    qd = np.array([0.5, -0.2, 0.1, 0.3, 0.0, -0.4])
    state = sup.initial_state(sc.q0, qd)
    q, qdot = sc.q0.copy(), qd.copy()
    (q if where == "q" else qdot)[1] = np.nan
    info = sup.tick(state, q, qdot)
    assert info.aborted and info.reason == AbortReason.NONFINITE == "nonfinite"
    assert np.all(np.isfinite(info.qddot))
    # The command brakes every finite joint speed: qddot = -k qdot.
    finite = np.isfinite(qdot)
    np.testing.assert_allclose(info.qddot[finite], -sup.config.brake_gain * qdot[finite])
    # The stop stays latched on later, finite ticks, and s stays frozen.
    s = state.s
    info = sup.tick(state, sc.q0, qd)
    assert info.aborted and info.reason == "nonfinite" and info.sdot == 0.0 and state.s == s


def test_stop_tick_names_the_rows_and_residual_of_the_solve_that_failed():
    """From a review: on the tick a ``level1_infeasible`` stop latches, ``active`` and
    ``level1_residual`` are the brake's (here it keeps the feasible equality, residual ~0),
    so nothing told which rows had missed level 1. ``stop_rows`` / ``stop_residual`` do.
    Joint 0 between two contradictory inequalities (q0 <= 0 and q0 >= 0.5), joint 1 held
    at 0 by an equality the brake can keep."""
    rows = [
        FunctionConstraint("hold_1", lambda q, t: [q[1]], lambda q, t: [[0.0, 1.0]], 1, K, equality=True),
        FunctionConstraint("below", lambda q, t: [q[0]], lambda q, t: [[1.0, 0.0]], 1, K),
        FunctionConstraint("above", lambda q, t: [0.5 - q[0]], lambda q, t: [[-1.0, 0.0]], 1, K),
    ]
    sup = small_supervisor(rows, ConstantPath((0.0, 0.0)), n=2, u_plus=U_PLUS, sample_time=TS)
    q, qdot = np.array([0.25, 0.0]), np.array([0.3, 0.0])
    state = sup.initial_state(q, qdot, check=False)
    info = sup.tick(state, q, qdot)
    assert info.aborted and info.reason == AbortReason.LEVEL1_INFEASIBLE
    assert info.active.tolist() == [True, False, False]  # the brake kept the equality only
    assert info.level1_residual < 1e-9 * U_PLUS
    assert info.stop_rows is not None and info.stop_rows.tolist() == [True, True, True]
    # Least squares of K qddot_0 = -u1+ and -K qddot_0 = -u1+: qddot_0 = 0, each missed by u1+.
    assert info.stop_residual == pytest.approx(U_PLUS, rel=1e-9)
    assert info.stop_residual > sup.config.level1_tolerance * U_PLUS
    later = sup.tick(state, q + TS * qdot, qdot + TS * info.qddot)  # the stop is latched: no new cause
    assert later.aborted and later.stop_rows is None and np.isnan(later.stop_residual)


def test_stop_rows_of_a_nonfinite_row_and_none_on_normal_ticks():
    """``nonfinite``: the rows whose phi is NaN; a tick without a stop has no stop fields."""
    bad = {"on": False}
    rows = [
        FunctionConstraint("ok", lambda q, t: [q[0] - 1.0], lambda q, t: [[1.0, 0.0]], 1, K),
        FunctionConstraint(
            "flaky", lambda q, t: [np.nan if bad["on"] else q[1] - 1.0], lambda q, t: [[0.0, 1.0]], 1, K
        ),
    ]
    sup = small_supervisor(rows, ConstantPath((0.0, 0.0)), n=2, u_plus=U_PLUS, sample_time=TS)
    q = np.zeros(2)
    state = sup.initial_state(q)
    info = sup.tick(state, q, np.zeros(2))
    assert not info.aborted and info.stop_rows is None and np.isnan(info.stop_residual)
    bad["on"] = True
    info = sup.tick(state, q, np.zeros(2))
    assert info.reason == AbortReason.NONFINITE
    assert info.stop_rows.tolist() == [False, True] and info.stop_residual == np.inf


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_excursion_beyond_max_excursion_aborts(side):
    """A level-1 phi beyond 10 bands (0.05 for the planar case) with a feasible level 1.
    An equality counts on either side (|phi|): the bar-length row at phi = -0.2 is as far
    out as at +0.2 (a mutation audit found only the + side tested)."""
    sc = scenarios.make("planar")
    sup = sc.supervisor
    assert sup.config.max_excursion == pytest.approx(10 * 5e-4 * 10.0)
    rows = sup.level1.rows(sup.context(sc.q0, np.zeros(6), 0.0))
    assert rows.equality[0]
    g = rows.lg[0] / 0.1  # bar length
    qd = side * g * (0.2 / 0.1) / (g @ g)  # phi_bar = +-0.2 (sigma = 0)
    state = sup.initial_state(sc.q0, qd, check=False)
    info = sup.tick(state, sc.q0, qd)
    assert info.phi[0] == pytest.approx(side * 0.2, abs=1e-9)
    assert info.aborted and info.reason == AbortReason.EXCURSION == "excursion"
    assert info.level1_residual < 1e-3 * 10.0  # level 1 itself was met
    assert np.flatnonzero(info.stop_rows).tolist() == [0]  # the bar-length row alone
    # Without the excursion check the same tick runs normally.
    relaxed = scenarios.make("planar", max_excursion=1.0).supervisor
    info = relaxed.tick(relaxed.initial_state(sc.q0, qd, check=False), sc.q0, qd)
    assert not info.aborted and info.reason == ""


# ---------------------------------------------------------- auto-regulation
def test_repeated_violation_is_eq_42():
    ineq = np.array([True, True, False])
    eq = ~ineq
    assert repeated_violation(np.array([0.1, -1, 0]), np.array([0.2, -1, 0]), ineq)
    assert not repeated_violation(np.array([0.1, -1, 0]), np.array([-0.2, -1, 0]), ineq)
    assert not repeated_violation(np.array([-0.1, 0.3, 0]), np.array([0.2, -1, 0]), ineq)  # different rows
    # Equality rows count only beyond the band, on both samples, either sign.
    assert not repeated_violation(np.array([-1, -1, 0.5]), np.array([-1, -1, 0.5]), ineq)
    assert not repeated_violation(np.array([-1, -1, 0.5]), np.array([-1, -1, 0.5]), ineq, eq, band=1.0)
    assert repeated_violation(np.array([-1, -1, -1.5]), np.array([-1, -1, 1.2]), ineq, eq, band=1.0)
    assert not repeated_violation(np.array([-1, -1, -1.5]), np.array([-1, -1, 0.9]), ineq, eq, band=1.0)


def test_update_speed_factor_is_the_saturated_integrator_of_eq_43():
    # ceiling = 1: eq. (43) exactly, f += (Ts / tau_AR) u_AR clipped to [0, 1]
    assert update_speed_factor(0.5, True, 1.0, 1e-3, 0.05) == pytest.approx(0.5 - 0.02)
    assert update_speed_factor(0.5, False, 1.0, 1e-3, 0.05) == pytest.approx(0.52)
    assert update_speed_factor(0.99, False, 1.0, 1e-3, 0.05) == 1.0
    assert update_speed_factor(0.01, True, 1.0, 1e-3, 0.05) == 0.0
    with pytest.raises(ConfigurationError) as err:
        update_speed_factor(0.5, False, 1.0, 1e-3, 0.0)
    assert err.value.parameter == "tau_ar"


def test_update_speed_factor_approaches_the_commanded_ceiling_at_the_integrator_rate():
    # below the ceiling it rises, above it falls, landing on it exactly; never faster than Ts/tau_AR
    assert update_speed_factor(0.2, False, 0.5, 1e-3, 0.05) == pytest.approx(0.22)
    assert update_speed_factor(0.49, False, 0.5, 1e-3, 0.05) == 0.5
    assert update_speed_factor(0.9, False, 0.5, 1e-3, 0.05) == pytest.approx(0.88)
    assert update_speed_factor(0.51, False, 0.5, 1e-3, 0.05) == 0.5
    assert update_speed_factor(0.5, False, 0.5, 1e-3, 0.05) == 0.5
    # a repeated violation still brakes, below the ceiling too
    assert update_speed_factor(0.5, True, 0.5, 1e-3, 0.05) == pytest.approx(0.48)


def test_f_ar_falls_on_repeated_violations_and_recovers():
    """The phi-infeasible start keeps phi > 0 for 0.06 s (120 samples): eq. (42)
    gives u_AR = -1 on each, f_AR falls by Ts / tau_AR = 0.01 per sample to 0
    (saturated), then rises back to 1 (saturated) once the sliding regime flips the
    sign of phi every sample. The recorded f_AR follows eqs. (42)-(43) recomputed
    from the recorded phi."""
    sup = limit_problem("current", max_excursion=np.inf)  # phi(0) = 0.3, 60 bands: no excursion stop
    run = run_closed_loop(sup, [0.0], [8.0], 400, check=False, f_ar=1.0)
    phi, f_ar, u_ar = run["phi"][:, 0], run["f_ar"], run["u_ar"]
    phi_prev = np.concatenate([[phi[0]], phi[:-1]])  # initial_state remembers phi(q0, qdot0)
    u_expected = np.where((phi > 0) & (phi_prev > 0), -1.0, 1.0)
    np.testing.assert_array_equal(u_ar, u_expected)
    f, f_expected = 1.0, []
    for u in u_expected:
        f = min(1.0, max(0.0, f + TS / sup.config.tau_ar * u))
        f_expected.append(f)
    np.testing.assert_allclose(f_ar, f_expected, atol=1e-12)
    assert np.min(f_ar) == 0.0 and f_ar[-1] == 1.0
    assert np.all((f_ar >= 0.0) & (f_ar <= 1.0))
    k_min = int(np.argmax(f_ar == 0.0))
    assert np.all(np.diff(f_ar[:k_min]) < 0)


def test_s_never_exceeds_s_end():
    sup = small_supervisor(
        [JointPositionLimits([0], [-10.0], [10.0])], RampPath((1.0,), s_end=0.05), n=1, sample_time=TS
    )
    run = run_closed_loop(sup, [0.0], [0.0], 300, f_ar=1.0)
    s = run["s"]
    assert np.all(s <= 0.05) and s[-1] == 0.05
    assert np.all(np.diff(s) >= 0)
    # At full speed s advances by Ts sdot_max per sample until it saturates.
    np.testing.assert_allclose(s[:50], TS * np.arange(1, 51), atol=1e-12)


@pytest.mark.parametrize("speed", [0.0, 0.25, 1.0])
def test_command_speed_sets_sdot_through_the_integrator(speed):
    """Eq. (44) with the command as the ceiling of f_AR: from f_AR(0) = 1, f_AR moves
    to ``speed`` by Ts / tau_AR per sample, then ``sdot = speed * sdot_max`` (no
    auto-regulation here)."""
    sup = small_supervisor(
        [JointPositionLimits([0], [-10.0], [10.0])],
        RampPath((1.0,), s_end=10.0),
        n=1,
        sample_time=TS,
        autoregulation=False,
        sdot_max=2.0,
    )
    ticks = 200
    run = run_closed_loop(sup, [0.0], [0.0], ticks, command=Command(speed=speed), f_ar=1.0)
    step = TS / sup.config.tau_ar
    f_expected = np.maximum(speed, 1.0 - step * np.arange(1, ticks + 1))
    np.testing.assert_allclose(run["f_ar"], f_expected, atol=1e-12)
    np.testing.assert_allclose(run["sdot"], 2.0 * f_expected, atol=1e-12)
    np.testing.assert_allclose(run["s"], TS * np.cumsum(2.0 * f_expected), atol=1e-12)
    assert np.all(np.abs(np.diff(run["sdot"])) <= 2.0 * step + 1e-12)  # no jump in sdot


@pytest.mark.parametrize("speed", [2.0, -1.0, float("nan"), "fast", "0.5", True, None])
def test_command_speed_outside_0_1_is_rejected(speed):
    """Command.speed is a fraction of sdot_max in [0, 1]: it may slow the path, never
    speed it up or reverse it, so anything else is refused with the parameter named."""
    with pytest.raises(ConfigurationError) as err:
        Command(speed=speed)
    assert err.value.parameter == "speed"


def test_command_offset_must_be_finite_and_of_the_right_size():
    for bad in (np.array([np.nan]), "ab", [True, 0.0], [[0.1]]):
        with pytest.raises(ConfigurationError) as err:
            Command(offset=bad)
        assert err.value.parameter == "offset", bad
    np.testing.assert_array_equal(Command(offset=[1, 2]).offset, [1.0, 2.0])
    sup = small_supervisor([JointPositionLimits([0], [-10.0], [10.0])], ConstantPath((1.0,)), n=1, sample_time=TS)
    state = sup.initial_state([0.2], [0.0])
    with pytest.raises(ConfigurationError) as err:
        sup.tick(state, np.array([0.2]), np.array([0.0]), Command(offset=np.array([0.5, 0.5])))
    assert err.value.parameter == "offset"


def test_command_offset_moves_the_level_2_set_point():
    sup = small_supervisor([JointPositionLimits([0], [-10.0], [10.0])], ConstantPath((1.0,)), n=1, sample_time=TS)
    state = sup.initial_state([0.2], [0.0])
    info = sup.tick(state, np.array([0.2]), np.array([0.0]), Command(offset=np.array([0.5])))
    assert info.e[0] == pytest.approx(1.0 + 0.5 - 0.2)


# --------------------------------------------------------- start state, config
def test_initial_state_refuses_a_start_outside_level_1():
    sup = limit_problem("current")
    with pytest.raises(InfeasibleStartError) as err:
        sup.initial_state([0.6], [0.0])  # sigma > 0
    assert err.value.parameter == "q0" and "joint_limits.max[0]" in str(err.value)
    with pytest.raises(InfeasibleStartError) as err:
        sup.initial_state([0.0], [8.0])  # sigma < 0 but phi > 0: inside at rest, the speed takes it out
    assert err.value.parameter == "qdot0" and "q0 at rest would be inside" in str(err.value)
    with pytest.raises(InfeasibleStartError) as err:
        sup.initial_state([0.6], [8.0], parameter="qA0/qB0")  # outside at rest too: the configuration
    assert err.value.parameter == "qA0/qB0" and "at rest" not in str(err.value)
    with pytest.raises(InfeasibleStartError, match=r"joint_limits.max\[0\] \(sigma=0.1, phi=-0.7\)"):
        sup.initial_state([0.6], [-8.0])  # sigma > 0 although phi < 0 (moving back inside): still outside
    assert isinstance(err.value, ConfigurationError) and isinstance(err.value, ValueError)
    state = sup.initial_state([0.0], [1.0])  # inside: phi = -0.4
    np.testing.assert_allclose(state.phi_prev, [-0.5 + 0.1, -10.0 - 0.1])
    for q, qdot, parameter in (
        ([np.nan], [0.0], "q0"),
        ([0.0], [np.inf], "qdot0"),
        ("0.1", [0.0], "q0"),
        ([0.0], [None], "qdot0"),
        ([[0.0]], [[0.0]], "q0"),
        ([0.0], [0.0, 0.0], "qdot0"),
    ):
        with pytest.raises(ConfigurationError) as err:
            sup.initial_state(q, qdot)
        assert err.value.parameter == parameter, (q, qdot)


def test_initial_state_allows_equalities_within_the_start_tolerance():
    con = FunctionConstraint("link", lambda q, t: [q[0] + q[1]], lambda q, t: [[1.0, 1.0]], 1, K, equality=True)
    sup = small_supervisor([con], ConstantPath((0.0, 0.0)), n=2, sample_time=TS)
    sup.initial_state([0.0005, 0.0], [0.0, 0.0])
    with pytest.raises(InfeasibleStartError):
        sup.initial_state([0.01, 0.0], [0.0, 0.0])


@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"sample_time": 0.0}, "sample_time"),
        ({"sample_time": -1e-3}, "sample_time"),
        ({"sample_time": np.nan}, "sample_time"),
        ({"damping": -0.01}, "damping"),
        ({"damping": (0.01, -0.1)}, "damping"),
        ({"level1_tolerance": 1.0}, "level1_tolerance"),
        ({"max_amplitude": 0.99}, "max_amplitude"),
        ({"max_amplitude": np.inf}, "max_amplitude"),
        ({"max_amplitude": np.nan}, "max_amplitude"),
        ({"max_amplitude": "5"}, "max_amplitude"),
        ({"switching": "future"}, "switching"),
        ({"tau_ar": 0.0}, "tau_ar"),
        ({"sdot_max": -1.0}, "sdot_max"),
        ({"brake_gain": 0.0}, "brake_gain"),
        ({"max_excursion": -1.0}, "max_excursion"),
        ({"projector_rtol": -1e-8}, "projector_rtol"),
    ],
)
def test_supervisor_config_validation(kwargs, parameter):
    args = {"sample_time": 1e-3} | kwargs
    with pytest.raises(ConfigurationError) as err:
        SupervisorConfig(**args)
    assert err.value.parameter == parameter


# ------------------------------------------- dependent rows entering together
def _dependent_rows_case(**overrides):
    """The planar task with PlanarBarCarry-v0's joint-speed limits, and the engine state of
    ``tests/data/planar_dependent_rows.json``: one tick before the predictive switching
    adds five rows at once that are linearly dependent (x_max[5], robot 2's elbow, moves with
    joints 3 and 4 only, and both of their speed rows join it) with conflicting targets."""
    import json
    from pathlib import Path

    from tpsm_envs.supervisor import SupervisorState

    data = json.loads((Path(__file__).parent / "data" / "planar_dependent_rows.json").read_text())
    sc = scenarios.make("planar", qdot_max=tuple(data["qdot_max"]), **overrides)
    sup = {k: np.array(v) if isinstance(v, list) else v for k, v in data["supervisor"].items()}
    state = {
        "q": np.array(data["q"]),
        "qdot": np.array(data["qdot"]),
        "phi": np.array(data["phi"]),
        "supervisor": SupervisorState(**sup),
    }
    return sc, state


#: The rows entering together in that state, and those the one-at-a-time pass keeps.
DEPENDENT = ["bar_length", "x_max[5]", "bar_angle", "joint_speed.max[3]", "joint_speed.min[4]"]
ONE_AT_A_TIME = ["bar_length", "x_max[5]", "bar_angle", "joint_speed.min[4]"]


def _row_names(sc, mask) -> list[str]:
    """The level-1 row names where ``mask`` is true."""
    names = sc.supervisor.level1.row_names
    return [names[i] for i in np.flatnonzero(mask)]


def test_rows_entering_together_that_cannot_all_be_met_are_added_one_at_a_time():
    """Accepting the all-at-once active set (a tolerance that lets it pass) shows it misses
    level 1 by ~0.98 u1+; by default the second pass adds the rows one at a time and meets
    level 1 (to the damping's 3e-4 u1+), with joint_speed.max[3] left out: the rows added
    before it already bring joint 3 back from its limit."""
    rows_of = {}
    for tol in (0.99, 0.5):
        sc, st = _dependent_rows_case(level1_tolerance=tol)
        state = st["supervisor"].copy()
        info = sc.supervisor.tick(state, st["q"], st["qdot"])
        rows_of[tol] = _row_names(sc, info.active)
        assert not info.aborted, (tol, info.reason)
        if tol == 0.99:
            assert 0.9 * 10.0 < info.level1_residual < 0.99 * 10.0
        else:
            assert info.level1_residual < 1e-3 * 10.0
    assert rows_of[0.99] == DEPENDENT
    assert rows_of[0.5] == ONE_AT_A_TIME


@pytest.mark.parametrize("backend", ["reference", "fast"])
def test_dependent_rows_entering_together_do_not_stop_the_planar_run(backend):
    """Before the second pass, this state latched a ``level1_infeasible`` safe stop (the
    neutral planar episode ended at ~5.14 s in some round-off draws). Both engines now go on,
    with every level-1 row within the band, and pick the same rows."""
    sc, st = _dependent_rows_case()
    eng = make_engine(sc, backend)
    eng.set_state(st)
    first = eng.run(1)
    assert _row_names(sc, first.active_last) == ONE_AT_A_TIME
    out = eng.run(400)
    assert not first.aborted and not out.aborted, eng.reason
    assert first.max_excess == 0.0 and out.max_excess == 0.0
    assert out.max_abs_qdot <= 8.7 * 1.001


def _two_joint_limits(level1_tolerance: float):
    """Two joints, level 1 ``q0 <= 0.5``, ``q0 + q1 <= 1`` and ``q1 <= 0.5`` (in that order),
    level 2 driving both joints to 1.5."""
    rows = [
        FunctionConstraint("q0_max", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0, 0.0]], 1, K),
        FunctionConstraint("sum_max", lambda q, t: [q[0] + q[1] - 1.0], lambda q, t: [[1.0, 1.0]], 1, K),
        FunctionConstraint("q1_max", lambda q, t: [q[1] - 0.5], lambda q, t: [[0.0, 1.0]], 1, K),
    ]
    return small_supervisor(
        rows,
        ConstantPath((1.5, 1.5)),
        n=2,
        u_plus=U_PLUS,
        sample_time=TS,
        damping=(0.0, 0.01),
        level1_tolerance=level1_tolerance,
    )


def test_the_second_pass_adds_the_largest_prediction_first():
    """Two joints at rest 1e-4 below ``q0 <= 0.5``, ``q0 + q1 <= 1`` and ``q1 <= 0.5`` (in that
    order), level 2 pushing both to 1.5 (qddot = 25 each). All three would cross within a tick
    (predictions 1.15e-3, 2.3e-3, 1.15e-3); together they ask ``K qddot = -u+`` of q0, q1 and
    their sum, which least squares misses by u+/3, beyond a tolerance of 0.25 u+. One at a
    time, the sum row (the largest, neither first nor last) goes first, and alone it brings
    both joints back (qddot = -50 each), so the others never enter; taking the first or the
    last candidate instead would end with the two joint rows."""
    out = {}
    for tol in (0.4, 0.25):
        sup = _two_joint_limits(tol)
        run = run_closed_loop(sup, [0.5 - 1e-4] * 2, [0.0, 0.0], 1)
        assert not run["aborted"][0]
        out[tol] = (run["active"][0].tolist(), run["qddot"][0], run["level1_residual"][0])
    # All at once (accepted under 0.4): the three rows, missed by u+/3.
    assert out[0.4][0] == [True, True, True]
    assert out[0.4][2] == pytest.approx(U_PLUS / 3, rel=1e-6)
    # One at a time (0.25): the sum row alone, met exactly.
    assert out[0.25][0] == [False, True, False]
    np.testing.assert_allclose(out[0.25][1], [-50.0, -50.0], rtol=1e-9)
    assert out[0.25][2] < 1e-9


def test_the_brake_uses_the_second_pass_before_dropping_the_inequalities():
    """After a safe stop, the brake (Supervisor._brake) solves level 1 with the same two
    passes before it gives up the inequalities.

    The three rows of the test above, the joints at rest 1e-4 below them and the supervisor
    already braking. The memory holds a drift over the last sample, as a push on both
    joints (a disturbance, eq. 5) leaves it: 2e-4 on each joint row, 4e-4 on the sum row.
    So all three would cross within a tick (predictions 1e-4, 2e-4, 1e-4), although the
    brake itself asks for nothing (qdot = 0). All at once they are
    missed by u+/3, beyond the tolerance of 0.25 u+. One at a time, the sum row goes first
    and alone brings both joints back (qddot = -50 each). Without the second pass the brake
    would drop every inequality (its fallback) and command qddot = 0, letting the push carry
    the joints over their limits."""
    sup = _two_joint_limits(0.25)
    q, qdot = np.array([0.5 - 1e-4] * 2), np.zeros(2)
    state = sup.initial_state(q, qdot)
    phi = state.phi_prev.copy()
    np.testing.assert_allclose(phi, [-1e-4, -2e-4, -1e-4], atol=1e-15)
    pushed = phi - np.array([2e-4, 4e-4, 2e-4])  # phi(k-1): the push, as the drift measures it
    state.phi_prev = pushed
    state.aborted, state.reason = True, "excursion"
    info = sup.tick(state, q, qdot)
    assert info.aborted and info.reason == "excursion"
    assert info.active.tolist() == [False, True, False]
    np.testing.assert_allclose(info.qddot, [-U_PLUS / (2 * K)] * 2, rtol=1e-9)
    assert info.level1_residual < 1e-9
    # Each row's predicted phi(k+1) with this command is below zero: the push is taken back.
    pred = phi + (phi - pushed) + TS * np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) @ (K * info.qddot)
    assert np.all(pred < 0.0), pred


def test_the_brake_raises_the_amplitude_where_the_drift_outruns_u1_plus():
    """The brake (Supervisor._brake) uses the same per-row amplitude as a normal tick
    (SupervisorConfig.max_amplitude). One joint at rest 1e-4 past ``q0 <= 0.5`` (phi > 0,
    active), braking, with a drift of 2 bands per sample in its memory: the row asks
    ``K qddot = -2 u1+`` (qddot = -200), which holds phi; eq. (27) as written asks -u1+."""
    got = {}
    for amp in (1.0, 5.0):
        sup = limit_problem("predictive", max_amplitude=amp)
        q, qdot = np.array([0.5 + 1e-4]), np.zeros(1)
        state = sup.initial_state(q, qdot, check=False)
        state.phi_prev = state.phi_prev - 2 * BAND
        state.aborted, state.reason = True, "excursion"
        info = sup.tick(state, q, qdot)
        got[amp] = (info.qddot[0], info.amplitude)
    assert got[1.0][0] == pytest.approx(-U_PLUS / K, rel=1e-9) and got[1.0][1] == 1.0
    assert got[5.0][0] == pytest.approx(-2 * U_PLUS / K, rel=1e-6)
    assert got[5.0][1] == pytest.approx(2.0, rel=1e-6)  # TickInfo.amplitude reports it


def test_a_nan_drift_keeps_an_active_row_at_u1_plus_on_both_engines():
    """SupervisorConfig.max_amplitude reads each row's drift; a NaN one (a restored memory with
    NaN in ``lgx_prev``) must leave the row's amplitude at u1+, not make the command NaN. The
    speed row of joint 4 is put 1e-4 rad/s past its limit, so it is active by phi alone, and
    its memory made NaN: both engines go on, with the same active set."""
    got = []
    for backend in ("reference", "fast"):
        sc, st = _dependent_rows_case()
        row = sc.supervisor.level1.row_names.index("joint_speed.min[4]")
        st["qdot"] = st["qdot"].copy()
        st["qdot"][4] = -8.7 - 1e-4
        st["supervisor"].lgx_prev[row] = np.nan
        eng = make_engine(sc, backend)
        eng.set_state(st)
        out = eng.run(1)
        assert not out.aborted, (backend, out.reason)
        got.append(_row_names(sc, out.active_last))
    assert got[0] == got[1] and "joint_speed.min[4]" in got[0]


@pytest.mark.parametrize("row", [1, 7, 14, 20, 25])
def test_a_nan_prediction_never_enters_and_both_engines_agree(row):
    """A restored memory with NaN in ``lgx_prev`` makes that row's prediction NaN: it never
    joins the active set, in either pass, on either engine (the row is far inside its limit)."""
    got = []
    for backend in ("reference", "fast"):
        sc, st = _dependent_rows_case()
        st["supervisor"].lgx_prev[row] = np.nan
        eng = make_engine(sc, backend)
        eng.set_state(st)
        out = eng.run(1)
        got.append(_row_names(sc, out.active_last))
        assert not out.aborted
    assert got[0] == got[1] == ONE_AT_A_TIME


def _twin_rows(max_amplitude: float = 5.0, equality: bool = False, gap: float = 1e-5, q0: float = 0.5 + 2e-5):
    """One joint at rest at ``q0`` with two rows of the same gradient, ``q0 - 0.5`` and
    ``q0 - 0.5 - gap`` (``<= 0``, or ``= 0`` with ``equality``), the first with a drift of
    3 bands per sample in its memory, the second none. Returns one tick's :class:`TickInfo`."""
    rows = [
        FunctionConstraint("a", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0]], 1, K, equality=equality),
        FunctionConstraint("b", lambda q, t: [q[0] - 0.5 - gap], lambda q, t: [[1.0]], 1, K, equality=equality),
    ]
    sup = small_supervisor(
        rows, ConstantPath((1.5,)), n=1, u_plus=U_PLUS, sample_time=TS, damping=(0.0, 0.01), max_amplitude=max_amplitude
    )
    q, qdot = np.array([q0]), np.zeros(1)
    state = sup.initial_state(q, qdot, check=False)
    state.phi_prev = state.phi_prev - np.array([3 * BAND, 0.0])
    return sup.tick(state, q, qdot)


def test_raised_targets_that_cannot_all_be_met_stop_the_supervisor():
    """SupervisorConfig.max_amplitude: level 1 is judged against the raised targets, not
    against u1+. Two active rows of the same gradient, one with a drift of 3 u1+: the ceiling
    asks ``K qddot = -3 u1+`` of one and ``-u1+`` of the other, which no command meets (least
    squares misses each by u1+, beyond the 0.25 u1+ tolerance), so the safe stop latches now,
    while the drifting row is still in its band. Eq. (27) as written (``max_amplitude=1``)
    meets both targets and lets that row drift on. (Solving such a tick again with u1+ was
    measured and rejected, docs/reliability.md: in the stress run's beyond_eq20 stops it
    turned 6 early stops into later ``excursion`` stops 10-50 times further out.)"""
    literal, ceiling = _twin_rows(1.0), _twin_rows(5.0)  # q0 <= 0.5, q0 <= 0.5 + 1e-5 at 0.5 + 2e-5
    assert not literal.aborted and literal.active.tolist() == [True, True]
    assert literal.level1_residual < 1e-9
    assert literal.qddot[0] == pytest.approx(-U_PLUS / K, rel=1e-9)
    assert ceiling.aborted and ceiling.reason == AbortReason.LEVEL1_INFEASIBLE
    # The brake keeps no row (no equality to keep): its amplitude, the one reported, is u1+.
    assert ceiling.amplitude == 1.0 and not ceiling.active.any()


def test_the_pure_joint_brake_reports_u1_plus():
    """TickInfo.amplitude on a tick whose command holds no level-1 row. Two equality rows of one
    gradient, ``q0 = 0.5`` and ``q0 = 0.5 + 2e-5``, at ``q0 = 0.5 + 1e-5``: their signs differ, so
    no command meets both, whatever the amplitude; the first also drifts away at 3 u1+ (raised).
    The stop latches, the brake cannot keep level 1 nor its equalities, and commands the pure
    ``qddot = -k qdot``: amplitude 1, not the 3 of the solves before it."""
    info = _twin_rows(equality=True, gap=2e-5, q0=0.5 + 1e-5)
    assert info.aborted and info.reason == AbortReason.LEVEL1_INFEASIBLE
    assert info.qddot.tolist() == [0.0]  # the pure brake at rest (the solves' least squares: -u1+ / K)
    assert info.level1_residual > U_PLUS and info.amplitude == 1.0
