"""Contracts of the reference tick (tpsm_envs.supervisor.core) that a mutation audit
found unpinned: the configuration checks and documented defaults, the start-value
range of eq. (43)'s f_AR, eq. (42)'s switch when auto-regulation is off, the
discrete-time Jdot_pq and v_ref memories of the Appendix (eq. 39) with buffers
reused by the user's functions, a set-point offset kept out of the feed-forward,
the active set of eq. (19) (phi > 0, strictly), the amplitude of an equality
pushed to its negative side, the excursion limit as an exceedance, and the
safe stop of Section 5.3.1: every non-finite case (a NaN position of a joint no
level-1 row reads too) stops the path without a RuntimeWarning, reports an
infinite residual and a finite joint brake (zero on a non-finite speed, held at
the largest float beyond it); the latch tick reports f_AR = 0 and a latched
reason is kept; the brake's tolerance is in units of u1+ and its gain is
``brake_gain``.

Expected values come from the paper (equation numbers cited), the docstrings and
docs, hand-built systems of one or two free joints and independent computations in
the tests, never from the code's own output.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from helpers import (
    BAND,
    TS,
    U_PLUS,
    ConstantPath,
    K,
    run_closed_loop,
    simple_context,
    small_supervisor,
    wall,
    wall_system,
)

from tpsm_envs.errors import ConfigurationError, InfeasibleStartError
from tpsm_envs.supervisor import (
    AbortReason,
    Command,
    ConstraintRows,
    FunctionConstraint,
    JointDamping,
    JointPositionLimits,
    SlidingModeTask,
    Supervisor,
    SupervisorConfig,
    TickInfo,
    TrackingTask,
)
from tpsm_envs.supervisor.constraints import Constraint


def limit_system(limit: float = 0.5, target: float = 1.5, **config) -> Supervisor:
    """One free joint, level 1 ``sigma = q - limit <= 0`` (eq. 24, K = 0.1 s), level 2 driving q
    to ``target`` (K2p = 25, K2v = 10), level 3 joint damping."""
    return small_supervisor([wall(limit)], ConstantPath((target,)), n=1, u_plus=U_PLUS, sample_time=TS, **config)


# ------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"band_tolerance": -0.1}, "band_tolerance"),
        ({"level1_tolerance": 0.0}, "level1_tolerance"),  # (0, 1): zero would stop on round-off
        ({"max_excursion": 0.0}, "max_excursion"),  # > 0
        ({"max_excursion": float("nan")}, "max_excursion"),
        ({"stop_speed": 0.0}, "stop_speed"),
        ({"stop_speed": -0.05}, "stop_speed"),
    ],
)
def test_config_refuses_values_outside_their_documented_ranges(kwargs, parameter):
    with pytest.raises(ConfigurationError) as err:
        SupervisorConfig(sample_time=TS, **kwargs)
    assert err.value.parameter == parameter


def test_config_defaults_are_the_papers_and_the_documented_ones():
    """Section 7.3, vi)-vii): sdot_max = 1 1/s, tau_AR = 0.05 s, lambda = 0.01. docs/custom-system.md:
    predictive switching, ``max_amplitude`` 5, the excursion stop at ten bands
    (``max_excursion=None``); docs/reproduction.md: the stop at half of u1+
    (``level1_tolerance``) and eq. (42) counting the equalities (``count_equalities=False``
    restores the inequalities only); docs/reliability.md: ``k_brake`` = 50, ``stop_speed`` 0.05."""
    cfg = SupervisorConfig(sample_time=TS)
    assert (cfg.sdot_max, cfg.tau_ar, cfg.damping) == (1.0, 0.05, 0.01)
    assert cfg.switching == "predictive" and cfg.max_amplitude == 5.0 and cfg.max_excursion is None
    assert cfg.level1_tolerance == 0.5 and cfg.count_equalities is True and cfg.autoregulation is True
    assert cfg.brake_gain == 50.0 and cfg.stop_speed == 0.05
    sup = limit_system()
    assert sup.excursion_limit == pytest.approx(10.0 * TS * U_PLUS, rel=1e-12)


# ----------------------------------------------------------------- start
def test_initial_state_refuses_a_speed_factor_above_one():
    """f_AR of eq. (43) lives in [0, 1] (saturated at full speed)."""
    sup = limit_system()
    with pytest.raises(ConfigurationError) as err:
        sup.initial_state([0.0], f_ar=1.5)
    assert err.value.parameter == "f_ar"
    assert sup.initial_state([0.0], f_ar=1.0).f_ar == 1.0


def test_initial_state_allows_an_equality_exactly_at_its_start_tolerance():
    """``sigma_tolerance`` is the *allowed* |sigma| (a closed bound); sigma = q0 here, exact."""
    row = FunctionConstraint("at_0", lambda q, t: [q[0]], lambda q, t: [[1.0, 0.0]], 1, K, equality=True)
    sup = small_supervisor([row], ConstantPath((0.0, 0.0)), n=2, sample_time=TS)
    sup.initial_state([0.25, 0.0], sigma_tolerance=0.25)
    with pytest.raises(InfeasibleStartError):
        sup.initial_state([0.25, 0.0], sigma_tolerance=np.nextafter(0.25, 0.0))


# --------------------------------------------------------- auto-regulation
def test_with_autoregulation_off_eq_42_is_reported_but_f_ar_follows_the_command():
    """The phi-infeasible start (phi(0) = 0.3: q = 0, qdot = 8 under q <= 0.5, K = 0.1) keeps
    phi > 0 for many samples. Eq. (42) gives u_AR = -1 on each (recomputed here from the
    recorded phi); with ``autoregulation=False`` f_AR stays at the commanded 1, with it on it
    falls by Ts / tau_AR per sample (eq. 43)."""
    runs = {}
    for on in (False, True):
        sup = limit_system(switching="current", max_excursion=np.inf, autoregulation=on)
        runs[on] = run_closed_loop(sup, [0.0], [8.0], 40, check=False, f_ar=1.0)
    phi = runs[False]["phi"][:, 0]
    phi_prev = np.concatenate([[phi[0]], phi[:-1]])
    u_expected = np.where((phi > 0) & (phi_prev > 0), -1.0, 1.0)
    assert np.all(u_expected[:10] == -1.0)
    np.testing.assert_array_equal(runs[False]["u_ar"], u_expected)
    np.testing.assert_array_equal(runs[False]["f_ar"], np.ones(40))
    assert runs[True]["f_ar"][0] == pytest.approx(1.0 - TS / 0.05)


# ------------------------------------------------- discrete-time memories
def _curved(q):
    """``v = (q0 + q0^2 / 2, q1)``, ``J_pq = diag(1 + q0, 1)``: a Jacobian that moves with q."""
    return np.array([q[0] + 0.5 * q[0] ** 2, q[1]]), np.array([[1.0 + q[0], 0.0], [0.0, 1.0]])


def curved_coordination(ctx):
    v, jac = _curved(ctx.q)
    return v, jac


class BufferedCoordination:
    """The same coordination, returning one ``v`` and one ``J_pq`` buffer updated in place."""

    def __init__(self) -> None:
        self.v, self.jac = np.zeros(2), np.zeros((2, 2))

    def __call__(self, ctx):
        v, jac = _curved(ctx.q)
        self.v[:], self.jac[:] = v, jac
        return self.v, self.jac


TARGET = np.array([0.3, -0.2])
KP, KV = 25.0, 10.0


def curved_system(coordination, path=None) -> Supervisor:
    """Two free joints, a far wall at level 1 (inactive), level 2 tracking ``v`` of
    :func:`_curved`, exact solutions (damping 0): qddot = J^-1 b_2 (eq. 13 with a square J)."""
    far = JointPositionLimits([0, 1], lower=[-10.0, -10.0], upper=[10.0, 10.0], approach_time=K)
    tracking = TrackingTask(coordination, ConstantPath(tuple(TARGET)) if path is None else path, [1.0, 1.0], KP, KV)
    cfg = SupervisorConfig(sample_time=TS, damping=0.0)
    return Supervisor(simple_context, SlidingModeTask([far], U_PLUS), tracking, [JointDamping(1.0)], cfg)


#: The start (q, qdot), and scripted joint states of three ticks.
START = (np.array([0.08, 0.20]), np.array([0.3, -0.4]))
STATES = [
    (np.array([0.10, 0.20]), np.array([0.3, -0.4])),
    (np.array([0.12, 0.21]), np.array([0.5, -0.3])),
    (np.array([0.15, 0.19]), np.array([0.2, 0.1])),
]


def eq39_commands():
    """Eq. (39) with the Appendix's ``Jdot_pq = (J(q_k) - J(q_k-1)) / Ts`` (``J_pq,prev`` = J(q0) at
    the start), a constant set point (``vdot_ref = vddot_ref = 0``), W2 = I: qddot = J^-1 b_2."""
    out, jac_prev = [], _curved(START[0])[1]
    for q, qdot in STATES:
        v, jac = _curved(q)
        jac_dot = (jac - jac_prev) / TS
        vddot_c = KV * (0.0 - jac @ qdot) + KP * (TARGET - v)
        out.append(np.linalg.solve(jac, vddot_c - jac_dot @ qdot))
        jac_prev = jac
    return out


@pytest.mark.parametrize("coordination", [curved_coordination, BufferedCoordination()], ids=["fresh", "buffer"])
def test_jdot_is_the_difference_of_this_and_the_previous_tick_jacobian(coordination):
    """Appendix: ``Jdot_pq = (J_pq(q) - J_pq,prev) / Ts`` in eq. (39)'s ``b_2``, the previous
    Jacobian kept from the previous tick (from the start at the first), also when the
    coordination function hands back one buffer it updates in place."""
    sup = curved_system(coordination)
    state = sup.initial_state(*START)
    got = [sup.tick(state, q, qdot).qddot for q, qdot in STATES]
    for k, (g, want) in enumerate(zip(got, eq39_commands(), strict=True)):
        np.testing.assert_allclose(g, want, rtol=1e-9, atol=1e-9, err_msg=f"tick {k}")
    assert np.abs(got[1] - got[0]).max() > 1.0  # the Jdot term matters here


def test_a_set_point_offset_is_not_a_path_velocity():
    """Command.offset moves eq. (39)'s set point; the feed-forward terms still come from the
    path: with a constant path and a constant offset, ``vdot_ref = vddot_ref = 0`` on every
    tick, so each command is that of a constant path at ``target + offset``."""
    offset = np.array([0.1, 0.05])
    cmds = {}
    for name, target, command in (
        ("offset", (0.3, -0.2), Command(offset=offset)),
        ("moved", tuple(np.array([0.3, -0.2]) + offset), Command()),
    ):
        sup = small_supervisor(
            [JointPositionLimits([0], [-10.0], [10.0])], ConstantPath(target), n=2, sample_time=TS, damping=0.0
        )
        state = sup.initial_state(*STATES[0], f_ar=1.0)
        cmds[name] = [sup.tick(state, q, qdot, command).qddot for q, qdot in STATES]
        assert np.array_equal(state.v_ref_prev, [0.3, -0.2] if name == "offset" else target)
    np.testing.assert_allclose(cmds["offset"], cmds["moved"], rtol=1e-12, atol=1e-12)


def test_state_counts_ticks_and_keeps_the_command_sent():
    """SupervisorState.ticks counts the ticks run; qddot_prev is the command sent at the previous tick."""
    sup = limit_system()
    state = sup.initial_state([0.0])
    for k in range(3):
        info = sup.tick(state, np.array([0.01 * k]), np.array([0.1]))
        assert state.ticks == k + 1
        np.testing.assert_array_equal(state.qddot_prev, info.qddot)
    assert state.t == pytest.approx(3 * TS)


# ------------------------------------------------------- level 1 in a tick
def test_an_inequality_exactly_on_its_boundary_is_not_active():
    """Eq. (19): the active rows are those with ``phi_i > 0``; at phi = 0 (q = 0.5 at rest, exact)
    the literal rule leaves the row out and level 2 pushes on (``K2p (1.5 - 0.5) = 25``)."""
    sup = limit_system(switching="current", damping=(0.0, 0.0))
    state = sup.initial_state([0.5])
    info = sup.tick(state, np.array([0.5]), np.array([0.0]))
    assert info.phi.tolist() == [0.0, -10.5]  # rows max (q - 0.5) and min (-10 - q)
    assert not info.active.any() and not info.aborted
    assert info.qddot[0] == pytest.approx(KP * 1.0, rel=1e-9)


def _equality_at_half(**config) -> Supervisor:
    """One joint, the equality ``sigma = q - 0.5 = 0`` (K = 0.1), level 2 holding q at 0.5."""
    row = FunctionConstraint("at", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0]], 1, K, equality=True)
    config.setdefault("damping", (0.0, 0.01))
    return small_supervisor([row], ConstantPath((0.5,)), n=1, u_plus=U_PLUS, sample_time=TS, **config)


def test_current_switching_takes_an_equalitys_sign_from_phi_now():
    """``"current"``: the literal two-sided rule ``L_g phi qddot = -sign(phi(k)) u1+`` (eq. 27 for
    an equality, Section 4.2), whatever the drift: phi = +1e-4 with a drift of -3 bands in the
    memory still asks ``K qddot = -u1+`` (the drift pulls along the command, so u1+ stays)."""
    sup = _equality_at_half(switching="current")
    q, qdot = np.array([0.5 + 1e-4]), np.zeros(1)
    state = sup.initial_state(q, qdot, check=False)
    state.phi_prev = state.phi_prev + 3 * BAND
    info = sup.tick(state, q, qdot)
    assert info.active.tolist() == [True] and not info.aborted
    assert info.qddot[0] == pytest.approx(-U_PLUS / K, rel=1e-9)
    assert info.amplitude == 1.0


def test_an_equality_on_its_negative_side_gets_the_amplitude_its_drift_needs():
    """SupervisorConfig.max_amplitude on the negative side of an equality: phi = -1e-4 and a drift
    of -2 bands per sample; the predicted phi(k+1) is negative, so the row asks
    ``L_g phi qddot = +u`` and the drift pushes against it at 2 u1+: ``u = 2 u1+``, ``K qddot = +20``."""
    sup = _equality_at_half(switching="predictive")
    q, qdot = np.array([0.5 - 1e-4]), np.zeros(1)
    state = sup.initial_state(q, qdot, check=False)
    state.phi_prev = state.phi_prev + 2 * BAND
    info = sup.tick(state, q, qdot)
    assert info.active.tolist() == [True] and not info.aborted
    assert info.qddot[0] == pytest.approx(2 * U_PLUS / K, rel=1e-6)
    assert info.amplitude == pytest.approx(2.0, rel=1e-6)


# ----------------------------------------------------------------- safe stop
def test_the_excursion_stop_is_for_a_phi_beyond_the_limit_not_at_it():
    """``max_excursion``: the stop triggers when phi *exceeds* it. At rest ``phi = sigma = q - 0.5``,
    exactly 0.25 at q = 0.75: no stop; one ulp further: ``excursion``."""
    for q0, stops in ((0.75, False), (np.nextafter(0.75, 1.0), True)):
        sup = limit_system(max_excursion=0.25, damping=(0.0, 0.01))
        state = sup.initial_state([q0], check=False)
        info = sup.tick(state, np.array([q0]), np.array([0.0]))
        assert info.phi[0] >= 0.25 and info.level1_residual < 1e-6 * U_PLUS  # row max[0]
        assert info.aborted is stops and info.reason == ("excursion" if stops else "")


def test_the_latch_tick_reports_the_path_stopped():
    """Section 5.3.1, the robots must be stopped: the tick that latches the stop reports f_AR = 0
    (the path frozen from then on). phi = 0.06 at rest, beyond ten bands (0.05), from f_AR = 1."""
    sup = limit_system()
    state = sup.initial_state([0.56], check=False, f_ar=1.0)
    info = sup.tick(state, np.array([0.56]), np.array([0.0]))
    assert info.aborted and info.reason == AbortReason.EXCURSION
    assert info.f_ar == 0.0 and state.f_ar == 0.0


class PositionOnly(Constraint):
    """A user's row ``q0 - 0.5 <= 0`` whose phi reads q only (``L_g phi = (K, 0)``)."""

    def __init__(self) -> None:
        super().__init__("position_only", 1)

    def evaluate(self, ctx):
        phi = np.array([ctx.q[0] - 0.5])
        return ConstraintRows(phi=phi, lg=np.array([[K, 0.0]]), sigma=phi.copy())


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_speed_off_level_1_stops_the_path_at_once(bad):
    """Level 1 with a finite phi and joint 1's speed non-finite: the state is not finite, so the
    ``nonfinite`` stop latches on this tick, before eq. (44) moves s (f_AR = 1 at the start); the
    residual is reported infinite (level 1 not met) and the command is the joint brake ``-k qdot``,
    zero on the non-finite joint (``Supervisor._joint_brake``)."""
    sup = small_supervisor([PositionOnly()], ConstantPath((0.0, 0.0)), n=2, sample_time=TS, brake_gain=20.0)
    for q0 in (0.0, 0.625):  # phi = -0.5 and +0.125
        q = np.array([q0, 0.0])
        state = sup.initial_state(q, f_ar=1.0, check=False)
        info = sup.tick(state, q, np.array([1.0, bad]))  # no warning for 0 * inf (a test below)
        assert info.phi.tolist() == [q0 - 0.5]
        assert info.aborted and info.reason == AbortReason.NONFINITE
        assert info.sdot == 0.0 and info.s == 0.0 and state.s == 0.0 and info.f_ar == 0.0
        assert info.level1_residual == np.inf and info.amplitude == 1.0
        np.testing.assert_array_equal(info.qddot, [-20.0, 0.0])
        # The active set reported is the rule's (eq. 19: phi > 0), as the fast engine reports it
        # (fast/tick.py), though the joint brake holds no row.
        assert info.active.tolist() == [q0 > 0.5]


def test_an_infinite_joint_speed_is_a_safe_stop_without_a_runtime_warning():
    """Found by the audit: ``0 * inf`` in ``grad @ qdot`` and ``J @ qdot`` warned ('invalid value
    encountered in matmul') on the way to the stop, an error under pytest's filters (pyproject
    turns tpsm_envs RuntimeWarnings into errors); a NaN speed did not. The docs promise a safe stop."""

    sup = wall_system()
    state = sup.initial_state(np.zeros(2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        info = sup.tick(state, np.zeros(2), np.array([1.0, np.inf]))
    assert info.aborted and info.reason == AbortReason.NONFINITE
    assert np.all(np.isfinite(info.qddot)) and info.qddot[1] == 0.0


def test_a_nan_position_of_a_joint_no_level_1_row_reads_stops_the_path_at_once():
    """Found by the audit: with NaN on joint 1, which ``PositionOnly`` does not read, phi stayed
    finite and eq. (44) moved s on that tick; a NaN speed stopped it at once. Both now stop it."""
    sup = small_supervisor([PositionOnly()], ConstantPath((0.0, 0.0)), n=2, sample_time=TS)
    state = sup.initial_state(np.zeros(2), f_ar=1.0)
    info = sup.tick(state, np.array([0.0, np.nan]), np.array([0.2, 0.1]))
    assert np.isfinite(info.phi).all()
    assert info.aborted and info.reason == AbortReason.NONFINITE
    assert info.s == 0.0 and info.f_ar == 0.0 and info.level1_residual == np.inf
    np.testing.assert_array_equal(info.qddot, -sup.config.brake_gain * np.array([0.2, 0.1]))


class NanGradient(Constraint):
    """``q0 - 0.5 <= 0`` with a finite phi (a user's rows) and a non-finite ``L_g phi``."""

    def __init__(self) -> None:
        super().__init__("nan_gradient", 1)

    def evaluate(self, ctx):
        return ConstraintRows(
            phi=np.array([ctx.q[0] - 0.5]), lg=np.array([[np.nan, 0.0]]), sigma=np.array([ctx.q[0] - 0.5])
        )


def test_a_non_finite_level_1_gradient_is_a_safe_stop():
    """docs/custom-system.md: the safe stop latches 'on a non-finite number (in level 1, ...)'; an
    inactive row with a NaN ``L_g phi`` (phi = -0.5) is such a number, not a row to ignore."""
    sup = small_supervisor([NanGradient()], ConstantPath((0.0, 0.0)), n=2, sample_time=TS)
    state = sup.initial_state(np.zeros(2), check=False)
    qdot = np.array([0.2, -0.1])
    info = sup.tick(state, np.zeros(2), qdot)
    assert info.aborted and info.reason == AbortReason.NONFINITE
    np.testing.assert_array_equal(info.qddot, -sup.config.brake_gain * qdot)


def test_a_start_with_non_finite_numbers_is_refused_naming_the_part():
    """From a review: a constraint that gave NaN at the start was accepted (phi_prev = NaN) and
    the run stopped ``nonfinite`` at its first tick. With ``check`` (the default) the start is
    refused, naming the constraint and its rows; ``check=False`` still starts anywhere (above)."""
    sup = small_supervisor([NanGradient()], ConstantPath((0.0, 0.0)), n=2, sample_time=TS)
    with pytest.raises(ConfigurationError, match=r"^constraint 'nan_gradient': returned a non-finite lg at the start"):
        sup.initial_state(np.zeros(2))
    path = ConstantPath((np.nan, 0.0))
    with pytest.raises(ConfigurationError, match=r"^path: returned a non-finite value at the start state"):
        wall_system(path=path).initial_state(np.zeros(2))


def test_a_non_finite_memory_is_a_nonfinite_stop_with_the_path_stopped():
    """A restored state with NaN in ``v_ref_prev`` makes eq. (39)'s ``vdot_ref`` NaN, so the command
    would be NaN from a finite (q, qdot): the stop latches (``nonfinite``), the joints get the
    joint brake, the tick reports f_AR = 0 and an infinite residual (level 1 not met)."""
    sup = wall_system()
    state = sup.initial_state(np.zeros(2), f_ar=1.0)
    state.v_ref_prev = np.array([np.nan, 0.0])
    qdot = np.array([0.3, -0.2])
    info = sup.tick(state, np.zeros(2), qdot)
    assert info.aborted and info.reason == AbortReason.NONFINITE
    np.testing.assert_array_equal(info.qddot, -sup.config.brake_gain * qdot)
    assert info.f_ar == 0.0 and state.f_ar == 0.0
    assert info.level1_residual == np.inf


def test_a_latched_reason_is_kept_when_a_later_command_is_not_finite():
    """Section 5.3.1: the stop latches once, with the reason of that tick. Latched on an
    excursion (phi = 0.06 at rest, beyond ten bands), a later tick at 1e307 rad/s (finite
    rows, phi ~ 1e306, but a brake ``-k qdot`` that overflows) gets the joint brake held at
    the largest float and keeps ``excursion``, not ``nonfinite``."""
    sup = limit_system()
    state = sup.initial_state([0.56], check=False, f_ar=1.0)
    assert sup.tick(state, np.array([0.56]), np.array([0.0])).reason == AbortReason.EXCURSION
    with np.errstate(all="ignore"):
        info = sup.tick(state, np.array([0.56]), np.array([1e307]))
    assert np.isfinite(info.phi).all()
    assert info.aborted and info.reason == AbortReason.EXCURSION == state.reason
    assert info.qddot.tolist() == [-np.finfo(float).max]
    assert info.level1_residual == np.inf and info.f_ar == 0.0


def _twin_inequalities(**config) -> Supervisor:
    """One joint, two rows of one gradient ``q - 0.5 <= 0`` and ``q - 0.5 - 1e-5 <= 0``."""
    rows = [
        FunctionConstraint("a", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0]], 1, K),
        FunctionConstraint("b", lambda q, t: [q[0] - 0.5 - 1e-5], lambda q, t: [[1.0]], 1, K),
    ]
    config.setdefault("damping", (0.0, 0.01))
    return small_supervisor(rows, ConstantPath((1.5,)), n=1, u_plus=U_PLUS, sample_time=TS, **config)


def test_the_brake_keeps_rows_met_within_the_tolerance_in_units_of_u1_plus():
    """Supervisor._brake keeps level 1 when it is met to ``level1_tolerance u1+`` (5 here). Braking
    at rest past both twin rows, the first with a drift of 1.6 bands: targets ``-1.6 u1+`` and
    ``-u1+`` on one gradient K; least squares ``K qddot = -1.3 u1+`` misses each by 0.3 u1+ = 3 < 5,
    so both rows are kept, with ``qddot = -130`` (not the bare brake's 0)."""
    sup = _twin_inequalities()
    q, qdot = np.array([0.5 + 2e-5]), np.zeros(1)
    state = sup.initial_state(q, qdot, check=False)
    state.phi_prev = state.phi_prev - np.array([1.6 * BAND, 0.0])
    state.aborted, state.reason = True, AbortReason.EXCURSION
    info = sup.tick(state, q, qdot)
    assert info.aborted and info.reason == AbortReason.EXCURSION
    assert info.active.tolist() == [True, True]
    assert info.qddot[0] == pytest.approx(-1.3 * U_PLUS / K, rel=1e-6)
    assert info.level1_residual == pytest.approx(0.3 * U_PLUS, rel=1e-6)
    assert info.amplitude == pytest.approx(1.6, rel=1e-6)


def test_the_pure_joint_brake_uses_brake_gain():
    """Two contradictory equalities on joint 0 (q0 = 0 and q0 = 0.5): neither level 1 nor its
    equalities can be kept, so the brake is ``qddot = -brake_gain qdot`` on every joint."""
    rows = [
        FunctionConstraint("at_0", lambda q, t: [q[0]], lambda q, t: [[1.0, 0.0]], 1, K, equality=True),
        FunctionConstraint("at_half", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0, 0.0]], 1, K, equality=True),
    ]
    sup = small_supervisor(rows, ConstantPath((0.0, 0.0)), n=2, u_plus=U_PLUS, sample_time=TS, brake_gain=20.0)
    q, qdot = np.array([0.25, 0.0]), np.array([1.0, 2.0])
    info = sup.tick(sup.initial_state(q, qdot, check=False), q, qdot)
    assert info.aborted and info.reason == AbortReason.LEVEL1_INFEASIBLE
    np.testing.assert_array_equal(info.qddot, [-20.0, -40.0])
    assert info.active.tolist() == [True, True]  # the rule's (equalities always), as on the fast engine
    # Least squares of the targets -u1+ and +u1+ on one gradient: qddot_0 = 0, each missed by u1+.
    assert info.amplitude == 1.0 and info.level1_residual == pytest.approx(U_PLUS, rel=1e-9)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_level_1_missed_on_either_side_stops(side):
    """Section 5.3.1 with ``|A_1 x - b_1|``: a heavily damped level 1 (lambda_1 = 0.2 > K, eq. 14)
    gives ``K qddot = -side u1+ K^2 / (K^2 + lambda^2)``, missing the equality's target by
    ``0.8 u1+``, beyond the 0.5 u1+ tolerance, whether phi is above (target -u1+) or below
    (target +u1+, a negative residual) the surface."""
    sup = _equality_at_half(switching="current", damping=(0.2, 0.01))
    q = np.array([0.5 + side * 1e-4])
    info = sup.tick(sup.initial_state(q, check=False), q, np.zeros(1))
    assert info.aborted and info.reason == AbortReason.LEVEL1_INFEASIBLE
    assert info.level1_residual == pytest.approx(0.8 * U_PLUS, rel=1e-9)


def test_the_reported_amplitude_is_that_of_the_active_rows_only():
    """TickInfo.amplitude: the largest amplitude *asked of an active row*. The upper row (phi =
    1e-4, no drift) is active at u1+; the lower one, far inside (phi = -10.5), drifts 2 bands per
    sample towards its limit (an amplitude of 2 u1+ were it active) and stays out."""
    sup = limit_system(damping=(0.0, 0.01))
    q, qdot = np.array([0.5 + 1e-4]), np.zeros(1)
    state = sup.initial_state(q, qdot, check=False)
    state.phi_prev = state.phi_prev - np.array([0.0, 2 * BAND])
    info = sup.tick(state, q, qdot)
    assert info.active.tolist() == [True, False] and not info.aborted
    assert info.qddot[0] == pytest.approx(-U_PLUS / K, rel=1e-9)
    assert info.amplitude == 1.0


def test_a_row_entering_after_several_still_gets_the_second_pass():
    """SupervisorConfig.switching, predictive: the one-at-a-time pass runs when the first pass
    *ever* added several rows at once, also if its last addition was a single row.

    Two joints at rest, level 2 pushing both to 1.5 (qddot ~ (25, 37.5)). Rows (K = 0.1):
    A ``q0 <= 0.5`` and B ``q0 + q1 <= 0.5``, both 1e-4 inside, C ``q0 >= 0.4959``, 4e-3 inside.
    A and B cross within the tick (predictions 1.15e-3, 3.0e-3) and enter together; their
    command ``K qddot_0 = -u1+`` then carries C across (prediction -4e-3 + Ts K 100 = 1e-3), and
    A with C (opposite gradients, both asking -u1+) misses level 1 by u1+. One at a time, B (the
    largest) goes first and alone meets everything: A's and C's predictions stay below zero."""
    rows = [
        FunctionConstraint("A", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0, 0.0]], 1, K),
        FunctionConstraint("B", lambda q, t: [q[0] + q[1] - 0.5], lambda q, t: [[1.0, 1.0]], 1, K),
        FunctionConstraint("C", lambda q, t: [0.4959 - q[0]], lambda q, t: [[-1.0, 0.0]], 1, K),
    ]
    sup = small_supervisor(rows, ConstantPath((1.5, 1.5)), n=2, u_plus=U_PLUS, sample_time=TS, damping=(0.0, 0.01))
    q, qdot = np.array([0.5 - 1e-4, 0.0]), np.zeros(2)
    state = sup.initial_state(q, qdot)
    np.testing.assert_allclose(state.phi_prev, [-1e-4, -1e-4, -4e-3], atol=1e-12)
    info = sup.tick(state, q, qdot)
    assert not info.aborted, info.reason
    assert info.active.tolist() == [False, True, False]
    assert info.level1_residual < 1e-9
    assert K * info.qddot.sum() == pytest.approx(-U_PLUS, rel=1e-9)
    grads = np.array([[1.0, 0.0], [1.0, 1.0], [-1.0, 0.0]])
    assert np.all(state.phi_prev + TS * K * grads @ info.qddot < 0.0)  # phi(k+1), first order


# ------------------------------------------------------------ small types
def test_state_copy_is_deep():
    """SupervisorState.copy: a deep copy; a copy edited in place (a what-if tick, a restored
    state) leaves the original's memories as they were."""
    sup = limit_system()
    state = sup.initial_state([0.1], [0.2])
    before = (state.phi_prev.copy(), state.v_ref_prev.copy(), state.jac_prev.copy(), state.lgx_prev.copy())
    other = state.copy()
    for arr in (other.phi_prev, other.v_ref_prev, other.jac_prev, other.lgx_prev, other.qddot_prev):
        arr[...] = np.nan
    for kept, was in zip((state.phi_prev, state.v_ref_prev, state.jac_prev, state.lgx_prev), before, strict=True):
        np.testing.assert_array_equal(kept, was)
    assert np.all(state.qddot_prev == 0.0)


def test_command_speed_is_stored_as_a_float_and_tickinfo_amplitude_defaults_to_one():
    """Command.speed: a Python float whatever number type it is given; TickInfo.amplitude: 1 (eq.
    27 as written) unless a tick reports more."""
    for value in (1, np.int64(0), np.float32(0.5)):
        speed = Command(speed=value).speed
        assert type(speed) is float and speed == float(value)
    z = np.zeros(1)
    info = TickInfo(z, z, z, z.astype(bool), z, z, 0.0, 0.0, 0.0, 1.0, False, "", 0.0)
    assert info.amplitude == 1.0


def test_the_brake_command_is_finite_for_any_finite_joint_speed():
    """Found by the audit: ``-brake_gain qdot`` overflowed to -inf for ``|qdot| > 1.8e308 / k``,
    and the final non-finite check re-applied the same product. core.py: a non-finite command
    'never reaches the joints'; the joint brake is held at the largest float."""
    sup = wall_system()
    q, qdot = np.zeros(2), np.array([1e307, 0.0])
    with np.errstate(all="ignore"):  # the rows themselves overflow: phi ~ 1e306
        info = sup.tick(sup.initial_state(q, check=False), q, qdot)
    assert info.aborted
    assert np.all(np.isfinite(info.qddot)), info.qddot
    assert info.qddot[0] == -np.finfo(float).max
