"""A hand-built system through the public API: what a user building their own
supervisor meets first, its defaults and its bad input.

The system: two free joints (double integrators) with ``v = q`` (tests/helpers.py),
a wall ``q_0 <= 0.5`` at level 1, a set point at level 2, joint damping at level 3.
"""

from __future__ import annotations

import dataclasses

import helpers
import numpy as np
import pytest
from helpers import (
    BAND,
    TS,
    U_PLUS,
    ConstantPath,
    K,
    RampPath,
    add_note,
    identity_coordination,
    run_closed_loop,
    simple_context,
    small_supervisor,
)

import tpsm_envs
from tpsm_envs.engine import ReferenceEngine
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.kinematics import DHLink, PlanarChain
from tpsm_envs.scenarios.base import Scenario
from tpsm_envs.supervisor import (
    Command,
    FunctionConstraint,
    JointDamping,
    JointPositionLimits,
    JointSpeedLimits,
    SlidingModeTask,
    SpeedConstraint,
    Supervisor,
    SupervisorConfig,
    TrackingTask,
)


def wall(limit: float = 0.5):
    return helpers.wall(limit, approach_time=K)


def system(constraints=None, path=None, **config) -> Supervisor:
    return helpers.wall_system(constraints, path, u_plus=U_PLUS, sample_time=TS, **config)


def scenario(sup: Supervisor, name: str = "mine") -> Scenario:
    return helpers.wall_scenario(sup, name)


# ------------------------------------------------------------- defaults
def test_hand_built_scenario_starts_the_path_at_rest():
    """With ``params=None`` the path starts at rest as in the paper's scenarios
    (f_AR(0) = 0, eq. 43 ramps it up). The first command is the feed-forward
    ``vddot_ref = v' sdot / Ts``: with the ramp ``sdot = Ts / tau_AR`` it is
    ``v' / tau_AR`` (20 rad/s^2 here); from f_AR(0) = 1 it is ``v' / Ts``, a
    hundred times more for one tick."""
    direction = np.array([1.0, 0.5])  # v_ref'(s) of RampPath
    sc = scenario(system())
    assert sc.f_ar0 == 0.0
    tr = tpsm_envs.simulate(sc, 0.2, engine="reference")
    assert tr.f_ar[0] == pytest.approx(TS / 0.05)
    np.testing.assert_allclose(tr.qddot[0], direction / 0.05, rtol=0.01)
    sup = system()
    assert sup.initial_state(np.zeros(2)).f_ar == 0.0
    state = sup.initial_state(np.zeros(2), f_ar=1.0)
    info = sup.tick(state, np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(info.qddot, direction / TS, rtol=0.01)


def test_hand_built_scenario_band_limit_is_the_supervisors():
    sup = system()
    sc = scenario(sup)
    assert sc.band_limit == sup.band_limit == pytest.approx(1.05 * BAND)
    assert ReferenceEngine(sc).band_limit == sup.band_limit


def test_excursion_stop_is_on_by_default_at_ten_bands():
    """SupervisorConfig(max_excursion=None) latches the safe stop beyond ten bands,
    as the scenarios do; math.inf turns it off."""
    assert system().excursion_limit == pytest.approx(10 * BAND)
    assert system(max_excursion=0.02).excursion_limit == 0.02
    assert system(max_excursion=np.inf).excursion_limit == np.inf
    # A start 60 bands past the wall (phi = sigma + K qdot = -0.5 + 0.8; check=False).
    for limit, stops in ((None, True), (np.inf, False)):
        sup = system(max_excursion=limit)
        state = sup.initial_state([0.0, 0.0], [8.0, 0.0], check=False)
        info = sup.tick(state, np.zeros(2), np.array([8.0, 0.0]))
        assert info.aborted is stops
        assert info.reason == ("excursion" if stops else "")


# --------------------------------------------------- rejected input changes nothing
def _memory(state):
    return (state.t, state.s, state.f_ar, state.ticks, state.phi_prev.copy(), state.v_ref_prev.copy())


@pytest.mark.parametrize(
    "q, qdot, command, parameter",
    [
        (np.zeros(2), np.zeros(2), Command(offset=[0.1, 0.2, 0.3]), "offset"),
        (np.zeros(3), np.zeros(2), Command(), "q"),
        (np.zeros(2), np.zeros((2, 1)), Command(), "qdot"),
        (np.zeros(2), np.zeros(2), 0.5, "command"),
    ],
)
def test_a_rejected_tick_leaves_the_state_unchanged(q, qdot, command, parameter):
    sup = system()
    state = sup.initial_state(np.zeros(2))
    for _ in range(5):
        sup.tick(state, np.zeros(2), np.zeros(2))
    before = _memory(state)
    with pytest.raises(ConfigurationError) as err:
        sup.tick(state, q, qdot, command)
    assert err.value.parameter == parameter
    after = _memory(state)
    assert after[:4] == before[:4]
    np.testing.assert_array_equal(after[4], before[4])
    np.testing.assert_array_equal(after[5], before[5])


@pytest.mark.parametrize(
    "command, parameter", [(Command(offset=np.zeros(3)), "offset"), (0.5, "command"), ({"speed": 0.5}, "command")]
)
def test_engine_run_with_a_bad_command_leaves_the_engine_unchanged(command, parameter):
    eng = ReferenceEngine(scenario(system()))
    eng.run(20)
    s, t, q = eng.s, eng.t, eng.q
    with pytest.raises(ConfigurationError) as err:
        eng.run(10, command)
    assert err.value.parameter == parameter
    assert (eng.s, eng.t) == (s, t)
    np.testing.assert_array_equal(eng.q, q)


def test_a_run_that_raises_midway_leaves_the_engine_as_it_was():
    """Found by a review: a constraint raising at tick 400 of a run left the supervisor's
    memory (t, s, its memories) at tick 400 and q, qdot at the run's start. Now the run that
    raises changes nothing, its recorder included, and the engine goes on as if it had not
    been called."""
    from tpsm_envs.engine import Recorder

    fail = {"after": np.inf}

    def sigma(q, t):
        if t > fail["after"]:
            raise RuntimeError("sensor lost")
        return [q[1] - 5.0]

    flaky = FunctionConstraint("flaky", sigma, lambda q, t: [[0.0, 1.0]], 1, K)
    eng, twin = (ReferenceEngine(scenario(system([wall(), flaky]))) for _ in range(2))
    for e in (eng, twin):
        e.run(100)
    fail["after"] = 0.2  # tick 400 of the next 1,000
    rec = Recorder(2_000, 2, 2, 3)
    eng.run(50, recorder=rec)
    before = eng.get_state()
    with pytest.raises(RuntimeError, match="sensor lost"):
        eng.run(1_000, recorder=rec)
    after = eng.get_state()
    assert rec.size == 50 and eng.t == pytest.approx(0.075)
    for key in ("q", "qdot", "phi"):
        np.testing.assert_array_equal(after[key], before[key])
    np.testing.assert_array_equal(after["supervisor"].v_ref_prev, before["supervisor"].v_ref_prev)
    assert (after["supervisor"].s, after["supervisor"].ticks) == (before["supervisor"].s, before["supervisor"].ticks)
    fail["after"] = np.inf
    twin.run(50)
    a, b = eng.run(300), twin.run(300)
    assert a.t == b.t and a.s == b.s
    np.testing.assert_array_equal(eng.q, twin.q)


def test_a_tick_whose_path_or_task_raises_leaves_the_state_as_it_was():
    """From a review: ``Supervisor.tick`` moved ``s`` and ``f_ar`` before it called the path and
    the lower tasks, so a tick loop whose path raised kept a half-made tick. And a lower task
    whose A changed shape mid-run failed inside the solve with a plain ValueError; now it is
    named, as at the start."""
    fail = {"path": False, "task": False}

    class Path_(RampPath):
        def __call__(self, s):
            if fail["path"]:
                raise RuntimeError("path server lost")
            return super().__call__(s)

    class Task:
        name = "changing"

        def equations(self, ctx):
            n = ctx.q.size + (1 if fail["task"] else 0)
            return np.eye(n)[: ctx.q.size], np.zeros(ctx.q.size)

    sup = dataclasses.replace(system(path=Path_((1.0, 0.5), s_end=1.0)), lower=[Task()])
    state = sup.initial_state(np.zeros(2), f_ar=0.5)
    q, qdot = np.zeros(2), np.zeros(2)
    for _ in range(5):
        info = sup.tick(state, q, qdot)
        q, qdot = q + TS * qdot, qdot + TS * info.qddot
    assert state.s > 0.0
    for which, error, words in (
        ("path", RuntimeError, "path server lost"),
        ("task", ConfigurationError, r"^level 3 task 'changing': returned A of shape \(2, 3\) and b of shape \(2,\)"),
    ):
        before = state.copy()
        fail[which] = True
        with pytest.raises(error, match=words):
            sup.tick(state, q, qdot)
        fail[which] = False
        assert (state.s, state.f_ar, state.aborted, state.reason, state.ticks, state.t) == (
            before.s,
            before.f_ar,
            before.aborted,
            before.reason,
            before.ticks,
            before.t,
        )
        np.testing.assert_array_equal(state.phi_prev, before.phi_prev)
    twin = before.copy()
    a, b = sup.tick(state, q, qdot), sup.tick(twin, q, qdot)  # goes on as if the failed ticks had not run
    np.testing.assert_array_equal(a.qddot, b.qddot)


def test_a_field_replaced_after_construction_is_validated_and_applied():
    """Found by a review: ``sup.config = replace(sup.config, damping=...)`` changed nothing
    (the damping per level, and what eq. 42 counts, were derived once), while the other
    settings were read live. Now every field set later is validated and derived again."""
    import dataclasses

    sup = system()
    assert list(sup.damping) == [0.01, 0.01, 0.01]
    sup.config = dataclasses.replace(sup.config, damping=(1e-3, 0.5), count_equalities=False)
    assert list(sup.damping) == [1e-3, 0.5, 0.5] and sup._counted_eq is None
    a = run_closed_loop(sup, [0.0, 0.0], [0.0, 0.0], 200)
    b = run_closed_loop(system(damping=(1e-3, 0.5), count_equalities=False), [0.0, 0.0], [0.0, 0.0], 200)
    np.testing.assert_array_equal(a["q"], b["q"])
    config = sup.config
    with pytest.raises(ConfigurationError, match=r"^damping: got 4 values for 3 priority levels"):
        sup.config = dataclasses.replace(config, damping=(1e-3, 0.1, 0.1, 0.1))
    assert sup.config is config and list(sup.damping) == [1e-3, 0.5, 0.5]  # refused: the old one kept
    with pytest.raises(ConfigurationError, match=r"^level1: must be a SlidingModeTask"):
        sup.level1 = [wall()]
    assert isinstance(sup.level1, SlidingModeTask)
    sup.lower = [JointDamping(1.0), JointDamping(2.0)]
    assert list(sup.damping) == [1e-3, 0.5, 0.5, 0.5]

    @dataclasses.dataclass
    class Mine(Supervisor):  # a subclass whose __post_init__ sets a field (it recursed without end)
        def __post_init__(self) -> None:
            super().__post_init__()
            self.lower = [*self.lower, JointDamping(3.0)] if len(self.lower) < 2 else self.lower

    mine = Mine(simple_context, sup.level1, sup.tracking, [JointDamping(1.0)], sup.config)
    assert len(mine.lower) == 2 and list(mine.damping) == [1e-3, 0.5, 0.5, 0.5]
    mine.config = dataclasses.replace(mine.config, damping=0.2)
    assert len(mine.lower) == 2 and list(mine.damping) == [0.2, 0.2, 0.2, 0.2]


def test_fast_engine_refuses_a_non_command():
    eng = tpsm_envs.make_engine(tpsm_envs.scenarios.make("planar"), "fast")
    with pytest.raises(ConfigurationError) as err:
        eng.run(10, 0.5)
    assert err.value.parameter == "command" and eng.t == 0.0


# ------------------------------------------------------------- start values
@pytest.mark.parametrize(
    "kwargs, parameter",
    [
        ({"f_ar": 5.0}, "f_ar"),
        ({"f_ar": -0.1}, "f_ar"),
        ({"f_ar": np.nan}, "f_ar"),
        ({"s": 100.0}, "s"),
        ({"s": -1.0}, "s"),
        ({"s": np.nan}, "s"),
        ({"t": np.nan}, "t"),
        ({"t": "now"}, "t"),
    ],
)
def test_initial_state_refuses_out_of_range_start_values(kwargs, parameter):
    with pytest.raises(ConfigurationError) as err:
        system().initial_state(np.zeros(2), **kwargs)
    assert err.value.parameter == parameter


# ------------------------------------------- shapes that do not fit the system
def _bad_gradient():
    return FunctionConstraint("plane", lambda q, t: [q[0]], lambda q, t: [1.0, 0.0, 0.0], 1, K)


@pytest.mark.parametrize(
    "build, parameter, words",
    [
        (lambda: system([JointSpeedLimits([1.0, 1.0, 1.0])]), "joint_speed.limits", "3 limits for a system of 2"),
        (lambda: system([JointPositionLimits([7], -1.0, 1.0)]), "joint_limits.joints", "joint 7 does not exist"),
        (lambda: system([_bad_gradient()]), "plane.gradient", "returned shape (3,), expected (1, 2)"),
        (lambda: system(path=ConstantPath((0.0, 0.0, 0.0))), "path", "shape (3,), expected (2,)"),
        (lambda: system(weights=np.ones(3)), "weights", "has 3 entries, but v_ref(s) and the coordination's v have 2"),
    ],
)
def test_shapes_that_do_not_fit_the_system_are_named_at_the_start(build, parameter, words):
    """Each of these used to pass construction and fail at a tick with a bare NumPy error."""
    sup = build()
    with pytest.raises(ConfigurationError) as err:
        sup.initial_state(np.zeros(2))
    assert err.value.parameter == parameter
    assert words in str(err.value)


class _BadTask:
    name = "bad_task"

    def equations(self, ctx):
        return np.eye(3), np.zeros(3)  # three columns on a two-joint system


def _raising_constraint():
    return FunctionConstraint("broken", lambda q, t: [1.0 / 0.0], lambda q, t: [[1.0, 0.0]], 1, K)


def _failing_context(q, qdot, t):
    raise IndexError("index 2 is out of bounds")


def _short_coordination(ctx):
    return ctx.q[:1], np.eye(1, 2)


def test_scenario_group_names_come_from_the_supervisor():
    """Left out (or empty), ``group_names`` is the supervisor's level-1 groups; given, it must match."""
    sup = system()
    assert Scenario("x", None, sup, np.zeros(2), None, (slice(0, 2),)).group_names == ("wall",)
    assert Scenario("x", None, sup, np.zeros(2), None, (slice(0, 2),), ["wall"]).group_names == ("wall",)
    assert Scenario("x", None, sup, 0.0 * np.ones(2), None, (slice(0, 2),)).q0.shape == (2,)


@pytest.mark.parametrize(
    "build, call, parameter, message",
    [
        (system, {"q": "ab"}, "q0", "q0: must be numbers, got 'ab'"),
        (system, {"q": [[0.0, 0.0]]}, "q0", "q0: must be a vector, got shape (1, 2)"),
        (
            system,
            {"q": [0.0, 0.0], "qdot": [0.0, 0.0, 0.0]},
            "qdot0",
            "qdot0: must have the shape of q0, (2,), got (3,)",
        ),
        (system, {"q": [0.0, np.nan]}, "q0", "q0: start state must be finite, got [0.0, nan]"),
        (
            system,
            {"q": [0.0, 0.0], "qdot": [np.inf, 0.0]},
            "qdot0",
            "qdot0: start state must be finite, got [inf, 0.0]",
        ),
        (
            system,
            {"q": [0.0, 0.0], "qdot": "x", "parameter": "qA0", "speed_parameter": "qdotA0"},
            "qdotA0",
            "qdotA0: must be numbers, got 'x'",
        ),
        (
            lambda: dataclasses.replace(system(), context=_failing_context),
            {"q": [0.0, 0.0]},
            "context",
            "context: failed on the start state (q0 of shape (2,)): IndexError: index 2 is out of bounds",
        ),
        (
            lambda: system([_raising_constraint()]),
            {"q": [0.0, 0.0]},
            "constraint 'broken'",
            "constraint 'broken': failed on the start state: ZeroDivisionError: float division by zero",
        ),
        (
            lambda: dataclasses.replace(
                system(),
                tracking=TrackingTask(_short_coordination, RampPath((1.0, 0.5), s_end=1.0), [1.0, 1.0], 25, 10),
            ),
            {"q": [0.0, 0.0]},
            "coordination",
            "coordination: returned v of shape (1,) and J_pq of shape (1, 2), expected (2,) and (2, 2) "
            "(k = 2 weights of W2) (system of n = 2 joints)",
        ),
        (
            lambda: dataclasses.replace(system(), lower=[_BadTask()]),
            {"q": [0.0, 0.0]},
            "level 3 task 'bad_task'",
            "level 3 task 'bad_task': returned A of shape (3, 3) and b of shape (3,), expected (m, 2) and (m,) "
            "(system of n = 2 joints)",
        ),
    ],
)
def test_a_bad_start_or_part_is_refused_with_the_whole_message(build, call, parameter, message):
    """The exact messages of ``initial_state``'s checks and of its shape check (``_check_shapes``):
    the parameter first, then what it got and what was expected."""
    with pytest.raises(ConfigurationError) as err:
        build().initial_state(**call)
    assert err.value.parameter == parameter
    assert str(err.value) == message


class _Namespace:
    def __init__(self, **fields):
        self.__dict__.update(fields)


@pytest.mark.parametrize(
    "context, words",
    [
        (lambda q, qdot, t: {"q": q, "qdot": qdot, "t": t}, "got dict with .q = None"),
        (lambda q, qdot, t: _Namespace(q=list(q), qdot=qdot, t=t), "got _Namespace with .q = [0.0, 0.0]"),
        (lambda q, qdot, t: _Namespace(q=q, qdot=qdot[:1], t=t), ".qdot is an array of shape (2,)"),
    ],
)
def test_a_context_without_the_start_state_is_named(context, words):
    """A context must carry q and qdot as arrays of the start's shape (the Context protocol);
    one that does not used to fail with a bare AttributeError."""
    sup = system()
    sup = dataclasses.replace(sup, context=context)
    with pytest.raises(ConfigurationError) as err:
        sup.initial_state(np.zeros(2))
    assert err.value.parameter == "context"
    assert words in str(err.value)


@pytest.mark.parametrize("s_end", [np.nan, np.inf, -1.0, 0.0])
def test_a_path_end_that_is_not_a_positive_number_is_named(s_end):
    """It used to be accepted and then blamed on ``duration`` (simulate's default is 2 s_end / sdot_max)."""
    with pytest.raises(ConfigurationError, match="s_end must be a finite number > 0") as err:
        system(path=RampPath((1.0, 0.5), s_end=s_end))
    assert err.value.parameter == "path"


def test_simulate_names_its_engine_argument_when_no_compiled_engine_exists():
    with pytest.raises(ConfigurationError, match="no compiled engine is available") as err:
        tpsm_envs.simulate(scenario(system()), 0.01, engine="fast")
    assert err.value.parameter == "engine"  # make_engine's own argument is called backend


def test_configuration_errors_survive_a_process_boundary():
    """Pickled (as a multiprocessing pool returns a worker's exception) and rebuilt
    with their parameter; a two-argument exception does not rebuild by default."""
    import pickle

    from tpsm_envs.errors import InfeasibleStartError

    for error in (ConfigurationError("duration", "must be > 0"), InfeasibleStartError("q0", "outside level 1")):
        add_note(error, "while building the scenario")
        copy = pickle.loads(pickle.dumps(error))
        assert type(copy) is type(error)
        assert (copy.parameter, copy.message, str(copy)) == (error.parameter, error.message, str(error))
        assert copy.__notes__ == ["while building the scenario"]


class _Turn:
    """An angle from 3.0 to 3.5 rad (through pi), returned continuous or wrapped into [-pi, pi)."""

    s_end = 1.0

    def __init__(self, wrapped: bool):
        self.wrapped = wrapped

    def __call__(self, s):
        angle = 3.0 + 0.5 * s
        return np.array([(angle + np.pi) % (2 * np.pi) - np.pi if self.wrapped else angle])


def test_a_path_with_wrapped_angles_tracks_like_its_continuous_form():
    """The path's discrete-time derivatives (Appendix) take an angle's jump of 2 pi the short
    way round, as the tracking error does (``angular``). Without that, the wrapped path's one
    jump gave vdot_ref = 2 pi / Ts and a command of ~1e7 rad/s^2, with no flag raised."""
    runs = {}
    for wrapped in (False, True):
        sup = small_supervisor(
            [JointPositionLimits([0], [-10.0], [10.0])],
            _Turn(wrapped),
            n=1,
            sample_time=TS,
            tracking_kwargs={"angular": [True]},
        )
        sc = Scenario("turn", None, sup, [3.0], None, [slice(0, 1)], ())
        runs[wrapped] = tpsm_envs.simulate(sc, 1.5, engine="reference")
    plain, wrapped = runs[False], runs[True]
    assert wrapped.reason == "" and wrapped.t_end is not None
    # Up to the path end's last, shortened step: the ramp start's feed-forward, 0.5 / tau_AR = 10 rad/s^2.
    assert np.abs(plain.qddot[:-1]).max() < 50.0
    np.testing.assert_allclose(wrapped.qddot, plain.qddot, atol=1e-6)
    np.testing.assert_allclose(wrapped.q, plain.q, atol=1e-9)


def test_a_constraint_returning_the_wrong_shape_is_named():
    class Wrong(JointPositionLimits):
        def evaluate(self, ctx):
            rows = super().evaluate(ctx)
            return type(rows)(phi=rows.phi, lg=rows.lg[:, :1], sigma=rows.sigma)

    sup = system([Wrong([0], -1.0, 1.0, name="wrong")])
    with pytest.raises(ConfigurationError, match=r"returned lg of shape \(2, 1\), expected \(2, 2\)") as err:
        sup.initial_state(np.zeros(2))
    assert err.value.parameter == "constraint 'wrong'"


def test_plain_forms_of_valid_arguments_are_accepted():
    """Integral floats as joint indices, 0-d arrays as gains, 0 / 1 as flags, a task
    that only has ``equations`` (duck typing), lists as the start state."""
    assert JointPositionLimits([1.0], -1.0, 1.0).joints.tolist() == [1]
    assert JointDamping(np.array(5.0)).gain == 5.0
    assert SlidingModeTask([wall()], np.array(10.0)).u_plus == 10.0
    cfg = SupervisorConfig(1e-3, autoregulation=0, count_equalities=np.True_)
    assert cfg.autoregulation is False and cfg.count_equalities is True
    sc = tpsm_envs.scenarios.make("planar", autoregulation=0)
    assert sc.params.autoregulation is False and sc.supervisor.config.autoregulation is False

    class Still:
        def equations(self, ctx):
            return np.eye(ctx.q.size), -ctx.qdot

    sup = small_supervisor([wall()], ConstantPath((0.0, 0.0)), n=2, sample_time=TS)
    sup = dataclasses.replace(sup, lower=[Still()])
    sup.tick(sup.initial_state([0.0, 0.0]), [0.0, 0.0], [0.0, 0.0])
    sc = Scenario("x", None, sup, [0.0, 0.0], None, [slice(0, 2)], ())
    assert sc.q0.dtype == float and sc.qdot0.tolist() == [0.0, 0.0] and sc.joints == (slice(0, 2),)


def test_function_constraint_row_names():
    con = FunctionConstraint("pair", lambda q, t: q, lambda q, t: np.eye(2), 2, K, row_names=["left", "right"])
    assert con.row_names == ["left", "right"]
    assert system([con]).level1.row_names == ["left", "right"]


def test_joint_speed_limits_take_one_value_with_n_joints():
    with pytest.raises(ConfigurationError, match="n_joints") as err:
        JointSpeedLimits(3.0)
    assert err.value.parameter == "joint_speed.limits"
    limits = JointSpeedLimits(3.0, n_joints=2)
    np.testing.assert_array_equal(limits.limits, [3.0, 3.0])
    sup = system([wall(), limits])
    state = sup.initial_state(np.zeros(2), [1.0, -2.0])
    info = sup.tick(state, np.zeros(2), np.array([1.0, -2.0]))
    np.testing.assert_allclose(info.phi[2:], [1.0 - 3.0, -2.0 - 3.0, -1.0 - 3.0, 2.0 - 3.0])
    with pytest.raises(ConfigurationError, match="2 values for n_joints = 3"):
        JointSpeedLimits([1.0, 2.0], n_joints=3)


# ------------------------------------------------------------ wrong objects
def _puma_supervisor() -> Supervisor:
    return tpsm_envs.scenarios.make("puma").supervisor


@pytest.mark.parametrize(
    "build, parameter",
    [
        (lambda: SlidingModeTask([wall()], "10"), "u_plus"),
        (lambda: SlidingModeTask([42], 10.0), "constraints"),
        (lambda: SlidingModeTask(wall(), 10.0), "constraints"),
        (lambda: JointDamping("5"), "gain"),
        (lambda: JointPositionLimits([1.7], -1.0, 1.0), "joint_limits.joints"),
        (lambda: JointPositionLimits([-1], -1.0, 1.0), "joint_limits.joints"),
        (lambda: JointPositionLimits([0, 0], -1.0, 1.0), "joint_limits.joints"),
        (lambda: JointPositionLimits([0, 1], [-1.0, -1.0, -1.0], 1.0), "joint_limits.lower"),
        (lambda: JointPositionLimits([0, 1], -1.0, [1.0, 1.0, 1.0]), "joint_limits.upper"),
        (lambda: JointPositionLimits([0], 0.0, np.nan), "joint_limits.upper"),
        (lambda: JointPositionLimits([0], True, 1.0), "joint_limits.lower"),
        (lambda: FunctionConstraint("c", lambda q, t: [0.0], lambda q, t: [[1.0]], 1, K, equality="no"), "c.equality"),
        (lambda: ReferenceEngine(scenario(system())).run(True), "ticks"),
        (lambda: Scenario("x", None, system(), np.zeros(2), None, (slice(0, 3),), ("wall",)), "joints"),
        (lambda: Scenario("x", None, system(), np.zeros(2), None, slice(0, 2), ("wall",)), "joints"),
        (lambda: Scenario("x", None, system(), np.zeros(2), None, (slice(0, 2),), (), disturbance=3), "disturbance"),
        (lambda: PlanarChain((1.0,), base="ab"), "base"),
        (lambda: Supervisor(simple_context, system().level1, system().tracking, lower=JointDamping(1.0)), "lower"),
        (lambda: _puma_supervisor().initial_state(np.zeros(4)), "context"),  # 4 joints for two 6-joint arms
        (lambda: tpsm_envs.make_engine(tpsm_envs.scenarios.make("planar"), "fast").run(True), "ticks"),
        (lambda: TrackingTask(identity_coordination, ConstantPath((0.0,)), [1.0], "4", 1.0), "kp"),
        (lambda: TrackingTask(None, ConstantPath((0.0,)), [1.0], 4.0, 1.0), "coordination"),
        (lambda: TrackingTask(identity_coordination, lambda s: np.zeros(1), [1.0], 4.0, 1.0), "path"),
        (lambda: SupervisorConfig(1e-3, max_excursion=-np.inf), "max_excursion"),
        (lambda: SupervisorConfig(1e-3, max_excursion=np.nan), "max_excursion"),
        (lambda: SupervisorConfig(1e-3, autoregulation=2), "autoregulation"),
        (lambda: Scenario("x", None, system(), [0.0, "a"], None, (slice(0, 2),), ()), "q0"),
        (lambda: Scenario("x", None, system(), [0.0, 0.0], [0.0], (slice(0, 2),), ()), "qdot0"),
        (lambda: Scenario("x", None, system(), [0.0, 0.0], None, (slice(2, 4),), ()), "joints"),
        (lambda: Scenario("x", None, "sup", [0.0, 0.0], None, (slice(0, 2),), ()), "supervisor"),
        # From a review: a (2, 1) column was flattened, and group_names was never read.
        (lambda: Scenario("x", None, system(), np.zeros((2, 1)), None, (slice(0, 2),)), "q0"),
        (lambda: Scenario("x", None, system(), np.zeros(2), None, (slice(0, 2),), ("nonsense",)), "group_names"),
        (lambda: Scenario("x", None, system(), np.zeros(2), None, (slice(0, 2),), "wall"), "group_names"),
        (lambda: FunctionConstraint("f", lambda q, t: 0, lambda q, t: 0, 1.5, K), "f.size"),
        (lambda: FunctionConstraint("f", lambda q, t: 0, lambda q, t: 0, 1, [0.1, 0.2]), "f.approach_time"),
        (lambda: FunctionConstraint("f", 0.0, lambda q, t: 0, 1, K), "f.sigma"),
        (lambda: FunctionConstraint("f", lambda q, t: 0, lambda q, t: 0, 2, K, row_names=["a"]), "f.row_names"),
        (lambda: SupervisorConfig(1e-3, damping="a"), "damping"),
        (lambda: SupervisorConfig(1e-3, autoregulation="no"), "autoregulation"),
        (lambda: SupervisorConfig(1e-3, count_equalities=None), "count_equalities"),
        (lambda: system(damping=(0.001, 0.1, 0.1, 0.1)), "damping"),
        (lambda: PlanarChain(link_lengths=0.5), "link_lengths"),
        (lambda: PlanarChain((1.0, 1.0), base_angle=np.nan), "base_angle"),
        (lambda: DHLink(alpha=np.nan, a=0.0, d=0.0), "alpha"),
        (lambda: DHLink(alpha=0.0, a="0.65", d=0.0), "a"),
    ],
)
def test_wrong_arguments_raise_configuration_errors(build, parameter):
    with pytest.raises(ConfigurationError) as err:
        build()
    assert err.value.parameter == parameter


def test_public_subpackages_are_listed():
    assert {"supervisor", "kinematics", "scenarios", "simulate"} <= set(tpsm_envs.__all__)
    for name in tpsm_envs.__all__:
        assert getattr(tpsm_envs, name) is not None


def test_supervisor_checks_the_kinds_of_its_parts():
    level1 = SlidingModeTask([wall()], U_PLUS)
    tracking = TrackingTask(identity_coordination, ConstantPath((0.0, 0.0)), np.ones(2), 25.0, 10.0)
    cfg = SupervisorConfig(TS)
    Supervisor(simple_context, level1, tracking, [JointDamping(1.0)], cfg)
    for kwargs, parameter in (
        ({"level1": [wall()]}, "level1"),
        ({"tracking": identity_coordination}, "tracking"),
        ({"lower": [np.eye(2)]}, "lower"),
        ({"config": {"sample_time": TS}}, "config"),
        ({"context": None}, "context"),
    ):
        args = {"context": simple_context, "level1": level1, "tracking": tracking, "config": cfg} | kwargs
        with pytest.raises(ConfigurationError) as err:
            Supervisor(**args)
        assert err.value.parameter == parameter


def test_simulate_refuses_an_engine_of_another_scenario_and_a_bad_command():
    a, b = scenario(system(), "a"), scenario(system(), "b")
    with pytest.raises(ConfigurationError, match="another scenario") as err:
        tpsm_envs.simulate(a, 0.01, engine=ReferenceEngine(b))
    assert err.value.parameter == "engine"
    with pytest.raises(ConfigurationError) as err:
        tpsm_envs.simulate(a, 0.01, engine=object())
    assert err.value.parameter == "engine"
    with pytest.raises(ConfigurationError) as err:
        tpsm_envs.simulate(a, 0.01, command=0.5)
    assert err.value.parameter == "command"
    tr = tpsm_envs.simulate(a, 0.01, engine=ReferenceEngine(a))
    assert tr.ticks == 20 and tr.scenario == "a"


def four_levels(wall_at: float) -> Supervisor:
    """Three free joints, four levels: (1) the wall q0 <= ``wall_at``; (2) v = q0 + q1 tracks 1.0;
    (3) a sliding-mode level of its own, q1 <= 0.2 (eqs. 18-19 at a lower priority); (4) damping."""
    soft = JointPositionLimits([1], lower=[-10.0], upper=[0.2], approach_time=K, name="soft")
    tracking = TrackingTask(
        lambda ctx: (np.array([ctx.q[0] + ctx.q[1]]), np.array([[1.0, 1.0, 0.0]])),
        ConstantPath((1.0,)),
        np.ones(1),
        25.0,
        10.0,
    )
    return Supervisor(
        simple_context,
        SlidingModeTask([wall(wall_at)], U_PLUS),
        tracking,
        [SlidingModeTask([soft], U_PLUS), JointDamping(1.0)],
        SupervisorConfig(TS, damping=0.0),
    )


@pytest.mark.parametrize("wall_at", [0.5, 5.0])
def test_four_levels_with_a_lower_sliding_mode_level_in_closed_loop(wall_at):
    """More than three levels, one of them a sliding-mode task below the tracking (eq. 13 for any
    number of levels). With the wall far (5.0) every level is met: q1 stops at its limit 0.2
    (within the band) and q0 >= 0.8 makes v = 1. With the wall at 0.5, levels 1 and 2 need
    q1 = 0.5: the lower sliding-mode level gives way (q1 > 0.2) and never pushes q0 past the wall
    or v off the reference. Level 4 never moves the third joint, which no level above asks for."""
    run = run_closed_loop(four_levels(wall_at), [0.0, 0.0, 0.0], [0.0, 0.0, 0.3], 8_000)  # 4 s
    q, last = run["q"], run["q"][-1]
    assert np.max(q[:, 0]) <= wall_at + BAND and not any(run["aborted"])
    assert last[0] + last[1] == pytest.approx(1.0, abs=1e-3)  # level 2 met
    if wall_at == 5.0:  # q1 rises to its limit and is held there, then drifts back inside (damped)
        assert 0.15 < np.max(q[:, 1]) <= 0.2 + BAND and last[1] <= 0.2 and last[0] >= 0.8 - 1e-3
    else:  # level 3 presses q0 against the wall, which holds it within its chattering (~0.007 rad)
        assert 0.49 <= last[0] <= 0.5 and last[1] > 0.45
    # the third joint only has level 4: qddot = -K3 qdot exactly, so qdot(4 s) = 0.3 e^-4
    assert np.all(np.abs(run["qddot"][:, 2] + run["qdot"][:, 2]) < 1e-9)
    assert run["qdot"][-1][2] == pytest.approx(0.3 * np.exp(-4.0), rel=1e-3)


@pytest.mark.parametrize(
    ("build", "parameter"),
    [
        (lambda: tpsm_envs.scenarios.make("planar", damping=True), "damping"),
        (lambda: tpsm_envs.scenarios.make("planar", damping=("1e-3", "0.3", "0.3")), "damping"),
        (lambda: tpsm_envs.scenarios.make("planar", damping=[True, 0.1]), "damping"),
        (lambda: tpsm_envs.scenarios.make("planar", initial_error=[True, -0.2, 0.0]), "initial_error"),
        (lambda: SupervisorConfig(TS, damping="0.1"), "damping"),
        (lambda: tpsm_envs.simulate("planar", True), "duration"),
        (lambda: JointSpeedLimits([True, 1.0]), "joint_speed.limits"),
        (lambda: JointPositionLimits([0], [-1.0], [1.0], approach_time=True), "joint_limits.approach_time"),
        (lambda: TrackingTask(identity_coordination, ConstantPath((0.0,)), [True], 25.0, 10.0), "weights"),
        (lambda: system().initial_state([0.0, 0.0], [0.0, 0.0], f_ar=True), "f_ar"),
        (lambda: system().initial_state([0.0, "0.1"], [0.0, 0.0]), "q0"),
    ],
)
def test_bools_and_strings_are_not_numbers(build, parameter):
    """``True`` read as 1.0 and ``"0.1"`` read as a number passed silently (an audit): refused, named."""
    with pytest.raises(ConfigurationError) as err:
        build()
    assert err.value.parameter == parameter


def test_stress_and_disturbance_settings_refuse_bools():
    from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
    from tpsm_envs.stress import StressConfig

    with pytest.raises(ConfigurationError, match="bounded_amplitude: must be a finite number > 0, got True"):
        StressConfig(bounded_amplitude=True)
    assert StressConfig(control_dt=np.float32(0.02)).control_dt == pytest.approx(0.02)  # NumPy numbers are numbers
    with pytest.raises(ConfigurationError, match=r"disturbance\.amplitude"):
        SinusoidalDisturbance((True,) * 2, (1.0,) * 2, (0.0,) * 2)


# ------------------------------------------- from a custom-robot review (2026-12-24)
class Follow(SpeedConstraint):
    """``qdot_0 + 0.1 = 0``: joint 0 follows a conveyor at -0.1 rad/s (a speed equality)."""

    def __init__(self, speed: float = -0.1) -> None:
        super().__init__("follow", 1, equality=True)
        self.speed = speed

    def compute(self, ctx):
        lg = np.zeros((1, ctx.q.size))
        lg[0, 0] = 1.0
        return np.array([ctx.qdot[0] - self.speed]), lg


def test_a_speed_row_that_rest_cannot_meet_counts_as_moving():
    follow = Follow().evaluate(simple_context(np.zeros(2), [-0.1, 0.3], 0.0))
    assert follow.phi == pytest.approx([0.0]) and np.all(follow.moving)
    assert not np.any(Follow(speed=0.0).evaluate(simple_context(np.zeros(2), [0.2, 0.0], 0.0)).moving)
    limits = JointSpeedLimits(1.0, n_joints=2).evaluate(simple_context(np.zeros(2), [0.9, -0.5], 0.0))
    assert not np.any(limits.moving)  # |qdot| <= 1 holds at rest


def test_after_a_safe_stop_the_robot_comes_to_rest_though_a_speed_equality_moves_it():
    """Joint 0 follows a conveyor (a speed equality) into its lower limit: level 1 becomes
    infeasible and the stop latches. The brake used to keep the equality (only rows with an
    explicit time derivative counted as moving), and joint 0 went on at 0.1 rad/s past
    the stop (Section 5.3.1: "the robots must be stopped"). Now it drops it, keeps the limit
    and the robot is at rest within the brake's time."""
    limit = JointPositionLimits([0], lower=[-0.05], upper=[10.0], approach_time=K, name="limit")
    sup = system([Follow(), limit], path=ConstantPath((0.0, 0.0)))
    q, qdot = np.zeros(2), np.array([-0.1, 0.0])
    state = sup.initial_state(q, qdot)
    stopped_at, worst = None, -np.inf
    for k in range(4000):  # 2 s
        info = sup.tick(state, q, qdot)
        assert np.all(np.isfinite(info.qddot))
        if info.aborted and stopped_at is None:
            stopped_at = k
        q, qdot = q + TS * qdot + 0.5 * TS**2 * info.qddot, qdot + TS * info.qddot
        worst = max(worst, -0.05 - q[0])
    assert stopped_at is not None and state.reason == "level1_infeasible"
    assert np.abs(qdot).max() < 1e-6  # at rest (brake gain 50: e^-50 per second)
    assert worst <= 0.0  # the kept limit held


def test_a_non_finite_lower_level_is_a_safe_stop_not_an_exception():
    """A Jacobian of level 2 going NaN raised LinAlgError ('SVD did not converge') out of tick;
    now the stop latches with reason 'nonfinite' and the command is the finite joint brake."""
    calls = {"n": 0}

    def coordination(ctx):
        calls["n"] += 1
        jac = np.eye(ctx.q.size)
        if calls["n"] > 3:
            jac[0, 0] = np.nan
        return ctx.q.copy(), jac

    sup = system()
    sup.tracking.coordination = coordination
    state = sup.initial_state(np.zeros(2))
    qdot = np.array([0.2, -0.1])
    infos = [sup.tick(state, np.zeros(2), qdot) for _ in range(5)]
    first = next(k for k, info in enumerate(infos) if info.aborted)
    assert first >= 1 and state.reason == "nonfinite" and all(info.aborted for info in infos[first:])
    np.testing.assert_array_equal(infos[first].qddot, -sup.config.brake_gain * qdot)  # the joint brake
    for info in infos[first + 1 :]:  # then the brake below level 1 (no level 2 to evaluate)
        np.testing.assert_allclose(info.qddot, -sup.config.brake_gain * qdot, rtol=1e-3)


def test_infinite_joint_limits_are_refused_naming_the_side():
    with pytest.raises(
        ConfigurationError, match=r"^joint_limits\.lower: must be one finite number.*FunctionConstraint"
    ):
        JointPositionLimits([0], lower=-np.inf, upper=1.5)
    with pytest.raises(ConfigurationError, match=r"^joint_limits\.upper: must be one finite number"):
        JointPositionLimits([0, 1], lower=-1.0, upper=[1.0, np.inf])


def test_a_path_that_reuses_its_output_buffer_gives_the_same_run():
    """The tick kept v_ref(s) and J_pq without a copy: a path returning one buffer updated in
    place made vdot_ref, vddot_ref and Jdot_pq of eq. (39) zero."""

    class Buffered(RampPath):
        def __call__(self, s):
            out = self.__dict__.setdefault("_buf", np.zeros(2))
            out[:] = super().__call__(s)
            return out

    runs = []
    for path in (RampPath((1.0, 0.5), s_end=1.0), Buffered((1.0, 0.5), s_end=1.0)):
        sup = system(path=path)
        state = sup.initial_state(np.zeros(2))
        runs.append(np.array([sup.tick(state, np.zeros(2), np.zeros(2)).qddot for _ in range(50)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(runs[0]).max() > 0.0


def test_a_dh_chain_keeps_its_own_copy_of_base_and_tool_and_refuses_plain_tuples():
    from tpsm_envs.kinematics import ModifiedDHChain

    base = np.eye(4)
    chain = ModifiedDHChain((DHLink(0.0, 0.0, 0.3), DHLink(np.pi / 2, 0.0, 0.0)), base=base)
    before = chain.tool_pose([0.1, 0.2])
    base[0, 3] = np.nan  # the caller edits its array afterwards
    np.testing.assert_array_equal(chain.tool_pose([0.1, 0.2]), before)
    with pytest.raises(ConfigurationError, match=r"^links\[1\]: must be a DHLink, got tuple"):
        ModifiedDHChain((DHLink(0.0, 0.0, 0.3), (np.pi / 2, 0.0, 0.0)))


def test_tracking_and_speed_limit_arguments_refuse_what_they_used_to_reshape():
    """From the review: indices given as ``angular`` became a mask, 2-D weights and limits were
    flattened, and ``n_joints=True`` meant one joint."""
    with pytest.raises(ConfigurationError, match=r"^angular: must be a mask of 2 booleans .*not indices"):
        TrackingTask(identity_coordination, ConstantPath((0.0, 0.0)), [1.0, 1.0], 1.0, 1.0, angular=[1, 2])
    ok = TrackingTask(identity_coordination, ConstantPath((0.0, 0.0)), [1.0, 1.0], 1.0, 1.0, angular=[0, 1])
    assert ok.angular.tolist() == [False, True]
    with pytest.raises(ConfigurationError, match=r"^weights: must be numbers, one per coordinate"):
        TrackingTask(identity_coordination, ConstantPath((0.0, 0.0)), [[1.0], [1.0]], 1.0, 1.0)
    with pytest.raises(ConfigurationError, match=r"^joint_speed\.n_joints: must be an integer >= 1, got True"):
        JointSpeedLimits(3.0, n_joints=True)
    with pytest.raises(ConfigurationError, match=r"^joint_speed\.limits: must be one value or one per joint"):
        JointSpeedLimits([[1.0, 2.0]])


class _SpeedNorm(SpeedConstraint):
    """``|qdot|^2 - c^2 <= 0``, curved in qdot."""

    def __init__(self, c: float) -> None:
        super().__init__("speed_norm", 1)
        self.c = c

    def compute(self, ctx):
        qd = np.asarray(ctx.qdot, dtype=float)
        return np.array([qd @ qd - self.c**2]), 2.0 * qd[None, :]


class _SpeedDifference(SpeedConstraint):
    """``qdot_0 - qdot_1 - c <= 0``, affine in qdot."""

    def __init__(self, c: float) -> None:
        super().__init__("speed_difference", 1)
        self.c = c

    def compute(self, ctx):
        qd = np.asarray(ctx.qdot, dtype=float)
        return np.array([qd[0] - qd[1] - self.c]), np.array([[1.0, -1.0]])


@pytest.mark.parametrize(("ts", "low", "high"), [(5e-4, 1.1, 1.6), (2e-3, 4.0, 7.0)])
def test_a_speed_constraint_curved_in_qdot_is_predicted_to_first_order(ts, low, high):
    """docs/custom-system.md: the predictive switching extrapolates phi to first order, so a
    speed-norm limit peaks 1.3 bands past zero at Ts = 0.5 ms and 5.5 at 2 ms, where an affine
    speed row of the same run stays below zero; a stiff gain crosses the norm limit at rest
    (where L_g phi = 0) in one tick, and the supervisor stops."""
    u1 = 10.0
    path = ConstantPath((5.0, -5.0))
    peaks = {}
    for row in (_SpeedNorm(1.0), _SpeedDifference(1.0)):
        sup = small_supervisor([row], path, n=2, u_plus=u1, sample_time=ts, kp=25.0, kv=10.0, damping=0.0)
        run = run_closed_loop(sup, [0.0, 0.0], [0.0, 0.0], ticks=int(1.0 / ts))
        assert not any(run["aborted"])
        peaks[row.name] = float(np.max(run["phi"][:, 0])) / (ts * u1)
    assert low < peaks["speed_norm"] < high
    assert peaks["speed_difference"] < 0.0
    stiff = small_supervisor([_SpeedNorm(1.0)], path, n=2, u_plus=u1, sample_time=ts, kp=400.0, kv=40.0, damping=0.0)
    run = run_closed_loop(stiff, [0.0, 0.0], [0.0, 0.0], ticks=3)
    assert run["phi"][1, 0] > 0.5 and run["reason"][1] == "excursion"
