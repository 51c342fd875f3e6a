"""Reliability: the shield holds, and bad input cannot corrupt anything (issue 7).

* Property-based tests (hypothesis) over actions, seeds, reset options,
  scenario parameters and constructor arguments, valid and junk: every call
  either works or raises the documented error (a ``ValueError`` subclass of
  :mod:`tpsm_envs.errors` whose message starts with the parameter's name), and
  a failed call changes nothing (engine state, random generator, episode): a
  following step or reset works. NaN or inf written into any field of the
  engine state gives a ``"nonfinite"`` safe stop with a finite command.
* Constructed infeasible situations (``u1_plus`` too small for the speed, a
  sphere moving into the bar, contradictory level-1 rows, a NaN in the state,
  a disturbance beyond eq. 20) end in a safe stop with its reason on the very
  tick the stop condition first holds (N = 0 ticks, see each test), never in an
  exception or a NaN command, and the brake brings the joints to rest within
  the ticks its gain implies.
* Determinism: the same seed gives bit-identical rollouts of 1,000 steps
  (random actions and a random disturbance, so the generator matters) in both
  environments and the multi-agent one; another seed differs.
* A small stress run (``tpsm stress --small``, :mod:`tpsm_envs.stress`).

The property and infeasibility tests use the reference engine (the
specification) at a short agent period; determinism and the stress run use
the default engine (``"auto"``), as users do.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import warnings
from pathlib import Path

import gymnasium as gym
import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from helpers import ConstantPath, moved_starts, neutral, run_closed_loop, run_until_terminated, small_supervisor
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from packaging.version import Version

import tpsm_envs
from tpsm_envs import scenarios
from tpsm_envs.backends import make_engine
from tpsm_envs.engine import Recorder, ReferenceEngine
from tpsm_envs.envs import ENV_IDS
from tpsm_envs.envs.planar_bar_carry_v0 import PlanarBarCarryEnv
from tpsm_envs.envs.puma_bar_carry_v0 import PumaBarCarryEnv
from tpsm_envs.errors import ActionError, ConfigurationError, InfeasibleStartError
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import AbortReason, Command, FunctionConstraint

PLANAR, PUMA = ENV_IDS
BACKEND = "reference"
FAST_DT = 0.002  # 4 ticks (planar), 10 ticks (PUMA) per step
START_PARAMETERS = ("q0", "qA0/qB0")  # what an InfeasibleStartError of the scenarios names

PROPERTY = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,
)


# ------------------------------------------------------------------ helpers
def same(a, b) -> bool:
    """Exact equality of nested engine states (dicts, dataclasses, arrays; NaN equals NaN)."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and same(dataclasses.asdict(a), dataclasses.asdict(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def rng_state(env):
    u = env.unwrapped
    return None if u._np_random is None else u._np_random.bit_generator.state


_ENVS: dict = {}


def cached_env(env_id: str, mode: str = "speed+reference", **kwargs):
    """One environment per setting for all examples of a property (rebuilt if its episode ended)."""
    key = (env_id, mode, tuple(sorted(kwargs.items())))
    if key not in _ENVS:
        env = gym.make(env_id, action_mode=mode, backend=BACKEND, control_dt=FAST_DT, **kwargs)
        env.reset(seed=0)
        _ENVS[key] = env
    return _ENVS[key]


def assert_names(exc: ConfigurationError, allowed) -> None:
    """The documented error: a ValueError whose ``parameter`` is one of ``allowed`` and leads the message."""
    assert isinstance(exc, ValueError)
    assert exc.parameter in allowed, (exc.parameter, allowed, str(exc))
    assert str(exc).startswith(f"{exc.parameter}: ")


def rest_ticks(qdot_max: float, sample_time: float, brake_gain: float, stop_speed: float) -> int:
    """Ticks the brake ``qdot <- (1 - Ts k) qdot`` needs from ``qdot_max`` to ``stop_speed``, with 50 % slack.

    Level-1 rows kept while braking (``Supervisor._brake``) take their share of
    the command, so the decay is not exactly the pure brake's: measured 1.01x
    (planar, u1+ too small) to 1.27x (PUMA, moving sphere) of the pure brake.
    """
    if qdot_max <= stop_speed:
        return 1
    n = math.log(qdot_max / stop_speed) / -math.log(1.0 - sample_time * brake_gain)
    return math.ceil(1.5 * n) + 10


def brake_to_rest(eng, limit: int) -> tuple[int, float, float, bool]:
    """Run a stopped engine's brake until rest: ``(ticks, worst excess, worst inequality sigma, stopped)``."""
    ticks, excess, sigma, stopped = 0, 0.0, -math.inf, False
    while not stopped and ticks < limit:
        s = eng.run(min(500, limit - ticks), until_stopped=True)
        ticks += s.ticks
        excess = max(excess, s.max_excess)
        sigma = max(sigma, s.max_sigma_ineq) if s.ticks else sigma
        stopped = s.stopped  # also when no tick ran: at rest already
        if s.ticks == 0:
            break
    return ticks, excess, sigma, stopped


@contextlib.contextmanager
def quiet():
    """No floating-point warnings (pyproject turns tpsm_envs' RuntimeWarnings into errors): for junk
    and non-finite inputs, whose overflow is expected; what the tests check is the outcome."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def limit_excess(eng, phi: np.ndarray) -> np.ndarray:
    """``max`` over rows of ``phi`` (inequalities) or ``|phi|`` (equalities), per tick, shape (T,)."""
    return np.max(np.where(eng.equality, np.abs(phi), phi), axis=1)


# ======================================================== property tests
# --------------------------------------------------------------- actions
FLOATS = st.floats(allow_nan=True, allow_infinity=True)
EXTREMES = st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324, -5e-324, 0.0, -0.0, 1.0, -1.0, 3.0])


def actions(dim: int):
    """Anything a user might pass as an action (valid or not)."""
    wrong_shape = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=dim + 2).filter(
        lambda s: s != (dim,) and not (s == () and dim == 1)
    )
    wrong_dtype = st.sampled_from(
        [
            np.zeros(dim, dtype=complex),
            np.ones(dim, dtype=bool),
            np.zeros(dim, dtype=object),
            np.array(["0.5"] * dim),
            np.array([b"1"] * dim),
            np.array([1 + 2j] * dim),
        ]
    )
    return st.one_of(
        hnp.arrays(hnp.floating_dtypes(), (dim,)),  # NaN, inf, huge, subnormal, any float width
        hnp.arrays(hnp.integer_dtypes() | hnp.unsigned_integer_dtypes(), (dim,)),
        hnp.arrays(np.float64, (dim,), elements=EXTREMES),
        hnp.arrays(np.float64, wrong_shape, elements=st.floats(-1, 1)),
        wrong_dtype,
        st.lists(st.one_of(FLOATS, st.integers(-5, 5)), max_size=dim + 2),  # lists
        st.tuples(*[st.floats(-2, 2)] * dim),
        st.one_of(FLOATS, st.integers(-10, 10), st.just(np.float64(0.5))),  # scalars
        st.sampled_from([None, "abc", b"x", {"a": 1}, [[0.0] * dim], [None] * dim, ["1"] * dim, [[0.0], [1.0, 2.0]]]),
    )


def documented_valid(action, dim: int) -> bool:
    """The documented contract: float or integer dtype, shape (dim,) (a scalar when dim = 1), finite."""
    try:
        arr = np.asarray(action)
    except Exception:
        return False
    if arr.dtype.kind not in "fiu" or not (arr.shape == (dim,) or (arr.shape == () and dim == 1)):
        return False
    return bool(np.all(np.isfinite(arr.astype(np.float64))))


@pytest.mark.parametrize(
    ("env_id", "mode"),
    [(PLANAR, "speed"), (PLANAR, "speed+reference"), (PUMA, "reference"), (PUMA, "speed+reference")],
)
@PROPERTY
@given(data=st.data())
def test_any_action_steps_or_raises_action_error_and_changes_nothing(env_id, mode, data):
    env = cached_env(env_id, mode)
    u = env.unwrapped
    dim = env.action_space.shape[0]
    action = data.draw(actions(dim), label="action")
    before = u.engine.get_state()
    if documented_valid(action, dim):
        obs, reward, terminated, truncated, _ = env.step(action)
        after = u.engine.get_state()
        assert obs in env.observation_space and np.isfinite(reward)
        # Out-of-range entries are clipped: the step is that of the clipped float64 action, bit for bit.
        clipped = np.clip(np.asarray(action, dtype=np.float64).reshape(dim), -1.0, 1.0)
        u.engine.set_state(before)
        obs2, reward2, *_ = env.step(clipped)
        assert np.array_equal(obs, obs2) and reward == reward2 and same(after, u.engine.get_state())
        if terminated or truncated:
            env.reset(seed=0)
    else:
        with pytest.raises(ActionError, match=r"^action") as exc:
            env.step(action)
        assert isinstance(exc.value, ValueError)
        assert same(before, u.engine.get_state())  # the failed call changed nothing
        _, reward, *_ = env.step(neutral(env))  # and the environment is still usable
        assert np.isfinite(reward)


# ----------------------------------------------------------------- seeds
VALID_SEEDS = st.one_of(
    st.just(None),
    st.sampled_from([0, 2**32 - 1, 2**64]),
    st.integers(0, 2**70),
    st.integers(0, 2**31 - 1).flatmap(
        lambda i: st.sampled_from([np.int64(i), np.uint32(i), np.int32(i), np.uint64(i)])
    ),
    st.integers(0, 127).map(np.int8),
)
INVALID_SEEDS = st.one_of(
    st.integers(max_value=-1),
    st.integers(-(2**63), -1).map(np.int64),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(0, 10).map(np.float64),
    st.sampled_from(["0", b"1", [1], (1,), np.array([1]), 1j, {}, True, False, np.True_]),
)


@pytest.mark.parametrize("env_id", ENV_IDS)
@PROPERTY
@given(seed=VALID_SEEDS)
def test_valid_seeds_work_and_numpy_integers_equal_python_ints(env_id, seed):
    env = cached_env(env_id, disturbance_amplitude=1.0)  # the seed draws the disturbance
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    assert obs in env.observation_space
    if seed is not None:
        drawn = u.scenario.disturbance
        env.reset(seed=int(seed))
        assert u.scenario.disturbance == drawn
    _, reward, *_ = env.step(env.action_space.sample())
    assert np.isfinite(reward)


@pytest.mark.parametrize("env_id", ENV_IDS)
@PROPERTY
@given(seed=INVALID_SEEDS)
def test_invalid_seeds_raise_a_configuration_error_and_change_nothing(env_id, seed):
    env = cached_env(env_id, disturbance_amplitude=1.0)
    u = env.unwrapped
    before, generator, rng = u.engine.get_state(), u._np_random, rng_state(env)
    with pytest.raises(ConfigurationError) as exc:
        env.reset(seed=seed)
    assert_names(exc.value, ("seed",))
    assert same(before, u.engine.get_state()) and u._np_random is generator and same(rng, rng_state(env))
    env.step(neutral(env))  # the episode goes on


# ---------------------------------------------------------- reset options
def _option_values(name: str, k: int):
    junk = st.one_of(FLOATS, st.sampled_from([None, "abc", -1, [], [np.nan] * k, [1.0] * (k + 1), {"a": 1}]))
    if name == "initial_error":
        return st.one_of(st.none(), st.lists(st.floats(-0.3, 0.3), min_size=k, max_size=k), junk)
    if name == "disturbance_amplitude":
        return st.one_of(st.floats(0.0, 50.0), junk)
    if name == "obstacle_center":
        box = st.tuples(st.floats(-0.5, 0.7), st.floats(0.6, 1.5), st.floats(-0.3, 0.6))
        return st.one_of(box, junk)
    if name == "obstacle_radius":
        return st.one_of(st.floats(0.05, 0.5), junk)
    return junk


def reset_options(env_id: str):
    k = 3 if env_id == PLANAR else 6
    names = ["initial_error", "disturbance_amplitude"]
    if env_id == PUMA:
        names += ["obstacle_center", "obstacle_radius"]
    unknown = ["foo", "Ts", "seed", "obstacle_center" if env_id == PLANAR else "theta_max"]
    entry = st.sampled_from(names + unknown).flatmap(lambda n: st.tuples(st.just(n), _option_values(n, k)))
    as_dict = st.lists(entry, max_size=3).map(dict)
    return st.one_of(as_dict, as_dict, as_dict, st.none(), st.sampled_from(["abc", [("foo", 1)], 5, (1, 2)]))


@pytest.mark.parametrize("env_id", ENV_IDS)
@PROPERTY
@given(data=st.data())
def test_reset_options_work_or_raise_a_configuration_error_and_change_nothing(env_id, data):
    env = cached_env(env_id)
    u = env.unwrapped
    options = data.draw(reset_options(env_id), label="options")
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed")
    before, params, generator, rng = u.engine.get_state(), u.scenario.params, u._np_random, rng_state(env)
    try:
        obs, _ = env.reset(seed=seed, options=options)
    except ConfigurationError as exc:
        allowed = {"options", *START_PARAMETERS, *(options if isinstance(options, dict) else ())}
        assert_names(exc, allowed)
        assert same(before, u.engine.get_state()) and u.scenario.params == params
        assert u._np_random is generator and same(rng, rng_state(env))
        env.step(neutral(env))  # the previous episode goes on
        return
    assert obs in env.observation_space and isinstance(options, dict | None)
    _, reward, *_ = env.step(env.action_space.sample())
    assert np.isfinite(reward)


def test_an_obstacle_placed_on_the_bar_is_refused_at_reset_and_the_episode_goes_on():
    env = gym.make(PUMA, backend=BACKEND, control_dt=FAST_DT)
    u = env.unwrapped
    env.reset(seed=0)
    env.step(neutral(env))
    before = u.engine.get_state()
    bar_midpoint = u.scenario.geometry(u.engine.q)["bar"].mean(axis=0)
    with pytest.raises(InfeasibleStartError, match="collision"):
        env.reset(options={"obstacle_center": tuple(bar_midpoint), "obstacle_radius": 0.2})
    assert same(before, u.engine.get_state())
    _, _, terminated, _, info = env.step(neutral(env))
    assert not terminated and info["t"] == pytest.approx(2 * FAST_DT)


def _failed_first_reset_then_steps(env) -> None:
    with pytest.raises(InfeasibleStartError):
        env.reset(options={"obstacle_center": (0.51, 1.11, 0.35)})
    env.reset(seed=0)
    for k in range(3):
        _, _, terminated, _, info = env.step(neutral(env))
        assert not terminated and info["t"] == pytest.approx((k + 1) * FAST_DT)


@pytest.mark.parametrize("how", ["bare", "gym.make", "gym.make_vec"])
def test_a_failed_first_reset_leaves_the_environment_usable(how):
    """gym.make adds no PassiveEnvChecker (registered with disable_env_checker=True; see below)."""
    if how == "bare":
        _failed_first_reset_then_steps(PumaBarCarryEnv(backend=BACKEND, control_dt=FAST_DT))
    elif how == "gym.make":
        _failed_first_reset_then_steps(gym.make(PUMA, backend=BACKEND, control_dt=FAST_DT))
    else:
        envs = gym.make_vec(PUMA, num_envs=1, vectorization_mode="sync", backend=BACKEND, control_dt=FAST_DT)
        with pytest.raises(InfeasibleStartError):
            envs.reset(options={"obstacle_center": (0.51, 1.11, 0.35)})
        envs.reset(seed=0)
        for _ in range(3):
            envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))


@pytest.mark.xfail(
    Version(gym.__version__) >= Version("1.4"),  # 1.0-1.3 do not have the bug
    strict=True,
    raises=TypeError,
    reason="Gymnasium 1.4 PassiveEnvChecker (gym.make(..., disable_env_checker=False)): when the first "
    "reset() raises, its _previous_data stays None and every later step() raises TypeError('cannot unpack "
    "non-iterable NoneType object') in env_data_reuse_passive_checker; upstream, not in tpsm_envs",
)
def test_gymnasium_passive_checker_after_a_failed_first_reset():
    _failed_first_reset_then_steps(gym.make(PUMA, backend=BACKEND, control_dt=FAST_DT, disable_env_checker=False))


# ------------------------------------------------- scenario parameters
JUNK = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**20), 10**20),
    st.sampled_from([0, -1, 1, 2, 7, 0.5, 1e-300, 5e-324, 1e308, True, None, "abc", "", "1.0", b"x", 1j, [], {}]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=13).map(tuple),
    st.lists(st.floats(-3, 3), min_size=1, max_size=13).map(tuple),
    st.lists(st.sampled_from(["a", None, 1.0]), min_size=1, max_size=3),
    st.sampled_from(["current", "predictive", "kinematic", "switching"]),
    st.integers(1, 12).map(lambda n: SinusoidalDisturbance((1.0,) * n, (1.0,) * n, (0.0,) * n)),
)
SCENARIO_FIELDS = [(name, f.name) for name, (cls, _) in scenarios.SCENARIOS.items() for f in dataclasses.fields(cls)]


def test_the_reliability_page_counts_the_cases_it_lists():
    """docs/reliability.md's case counts are this file's (a review: "71 cases" after fields were added)."""
    doc = (Path(__file__).parents[1] / "docs" / "reliability.md").read_text()
    n = len(SCENARIO_FIELDS)
    planar = sum(name == "planar" for name, _ in SCENARIO_FIELDS)
    fields = f"every scenario field ({n} cases: {planar} planar, {n - planar} PUMA)"
    assert fields in doc
    assert f"every env constructor argument ({len(CONSTRUCTOR_CASES)} cases)" in doc


@pytest.mark.parametrize(("name", "field"), SCENARIO_FIELDS, ids=[f"{n}-{f}" for n, f in SCENARIO_FIELDS])
@settings(PROPERTY, max_examples=25)
@given(value=JUNK)
def test_scenario_parameters_work_or_raise_a_configuration_error_naming_them(name, field, value):
    try:
        with quiet():  # a huge but finite value (K1 = 4e307) may overflow to inf in the start check
            sc = scenarios.make(name, **{field: value})
    except ConfigurationError as exc:
        assert isinstance(exc, ValueError) and str(exc).startswith(f"{exc.parameter}: ")
        named = set(re.split(r"[^\w]+", exc.parameter))  # "disturbance.amplitude", "Ts * u1_plus"
        assert field in named or exc.parameter in START_PARAMETERS, (exc.parameter, str(exc))
        return
    # A scenario that was built runs: a few ticks, no exception, finite or stopped.
    with quiet():
        eng = ReferenceEngine(sc)
        summary = eng.run(3)
    assert summary.aborted or np.all(np.isfinite(eng.q))


CONSTRUCTOR_ARGS = [
    "action_mode",
    "control_dt",
    "autoregulation",
    "max_offset_position",
    "max_offset_angle",
    "initial_error",
    "disturbance_amplitude",
    "progress_weight",
    "tracking_weight",
    "intervention_weight",
    "time_weight",
    "backend",
    "render_mode",
    "width",
    "height",
    "scenario_overrides",
    "not_an_argument",
]
CONSTRUCTOR_CASES = [(PlanarBarCarryEnv, a) for a in CONSTRUCTOR_ARGS] + [
    (PumaBarCarryEnv, a) for a in [*CONSTRUCTOR_ARGS, "obstacle_center", "obstacle_radius"]
]
CONSTRUCTOR_VALUES = st.one_of(
    JUNK,
    st.sampled_from(["speed", "reference", "speed+reference", "rgb_array", "human", "reference", 0.004, 0.01, 16]),
    st.dictionaries(st.sampled_from(["u1_plus", "Ts", "K1", "bogus", "autoregulation", "R_so"]), JUNK, max_size=2),
)


@pytest.mark.parametrize(
    ("cls", "arg"), CONSTRUCTOR_CASES, ids=[f"{c.scenario_name}-{a}" for c, a in CONSTRUCTOR_CASES]
)
@settings(PROPERTY, max_examples=12)
@given(value=CONSTRUCTOR_VALUES)
def test_constructor_arguments_work_or_raise_a_configuration_error_naming_them(cls, arg, value):
    if arg == "backend" and value in ("auto", "fast"):
        return  # compiled engines are tested elsewhere
    if arg == "render_mode" and value == "human":
        return  # opens a window
    kwargs = {"backend": BACKEND, "control_dt": FAST_DT, arg: value}
    allowed = {arg, *START_PARAMETERS}
    if arg == "scenario_overrides" and isinstance(value, dict):
        allowed |= set(value)
    try:
        with quiet():
            env = cls(**kwargs)
    except ConfigurationError as exc:
        named = set(re.split(r"[^\w/]+", exc.parameter))
        assert named & allowed, (exc.parameter, str(exc))
        assert isinstance(exc, ValueError) and str(exc).startswith(f"{exc.parameter}: ")
        return
    try:
        with quiet():
            env.reset(seed=0)
    except ConfigurationError as exc:  # e.g. an initial_error no configuration near the start has
        assert exc.parameter in allowed, (exc.parameter, str(exc))
        return
    if env.unwrapped.ticks_per_step > 1000:
        return  # a valid but long agent period (e.g. control_dt = 7 s): a step would run the whole path
    with quiet():
        obs, reward, *_ = env.step(env.action_space.sample())
    assert obs in env.observation_space and np.isfinite(reward)


# ------------------------------------------- NaN / inf in the engine state
STATE_FIELDS = ["q", "qdot", "phi"] + [
    f"supervisor.{f}"
    for f in ("t", "s", "f_ar", "phi_prev", "v_ref_prev", "vdot_ref_prev", "jac_prev", "qddot_prev", "lgx_prev")
]
_MID_RUN: dict = {}


def mid_run_engine(name: str) -> ReferenceEngine:
    """A reference engine 0.1 s into the paper's run (moving, shield in play), reused."""
    if name not in _MID_RUN:
        eng = ReferenceEngine(scenarios.make(name))
        eng.run(200 if name == "planar" else 500)
        _MID_RUN[name] = (eng, eng.get_state())
    eng, state = _MID_RUN[name]
    eng.set_state(state)
    return eng


def inject(state: dict, field: str, index: int, value: float) -> dict:
    out = {**state, "supervisor": state["supervisor"].copy()}
    if field.startswith("supervisor."):
        name = field.split(".")[1]
        old = getattr(out["supervisor"], name)
        if np.ndim(old):
            arr = np.array(old, dtype=float)
            arr.flat[index % arr.size] = value
            setattr(out["supervisor"], name, arr)
        else:
            setattr(out["supervisor"], name, value)
    else:
        arr = np.array(state[field], dtype=float)
        arr.flat[index % arr.size] = value
        out[field] = arr
    return out


@pytest.mark.parametrize("name", ["planar", "puma"])
@PROPERTY
@given(
    field=st.sampled_from(STATE_FIELDS),
    index=st.integers(0, 100),
    value=st.sampled_from([np.nan, np.inf, -np.inf]),
)
def test_nonfinite_engine_state_never_gives_a_nonfinite_command(name, field, index, value):
    """Whatever field of the state is NaN or inf, no tick sends a non-finite command; a non-finite
    ``q`` or ``qdot`` latches ``"nonfinite"`` on the first tick (N = 1 tick: the first that reads it)."""
    eng = mid_run_engine(name)
    eng.set_state(inject(eng.get_state(), field, index, value))
    rec = Recorder(5, eng.n, eng.k, eng.m)
    with quiet():
        summary = eng.run(5, recorder=rec)
    arr = rec.arrays()
    assert np.all(np.isfinite(arr["qddot"]))
    if field in ("q", "qdot"):
        assert arr["aborted"][0] and summary.reason == AbortReason.NONFINITE
    if summary.aborted:
        assert summary.reason == AbortReason.NONFINITE


# ===================================================== infeasible situations
@pytest.mark.parametrize("engine", ["reference", "fast"])
@pytest.mark.parametrize("u1_plus", [0.5, 1.0, 2.0])
def test_u1_plus_too_small_for_the_speed_stops_on_the_tick_phi_passes_the_excursion_limit(u1_plus, engine):
    """The paper's planar run with u1+ = 0.5..2 instead of 10: the initial-error transient (u1+ = 0.5,
    stop at t ~ 0.72 s) or the stretched arms (t ~ 3.2 s) move the joints fast enough that the rigid bar
    (eq. 50) needs more than u1+ to stay in its band (eq. 20).

    Bounds: the stop latches on the first tick whose |phi| passes the excursion limit (10 Ts u1+; N = 0
    ticks after the crossing, the check runs every tick), within the paper run (12,416 ticks); no
    command is non-finite; the brake brings every joint below ``stop_speed`` within
    :func:`rest_ticks` of the speed at the stop; the inequality constraints themselves (sigma <= 0)
    hold while braking. With u1+ = 2 the bar-length row leaves its band on the negative side
    (phi < -10 Ts u1+), so an engine that checked phi instead of |phi| for equalities would not stop.
    Both engines (the fast one's safe stop is its own code). Eq. (27) as written
    (``max_amplitude=1``): the default ceiling would hold the band longer (see
    test_the_amplitude_ceiling_holds_what_u1_plus_alone_cannot).
    """
    sc = scenarios.make("planar", u1_plus=u1_plus, max_amplitude=1.0)
    eng = make_engine(sc, engine)
    rec = Recorder(12_416, eng.n, eng.k, eng.m)
    summary = eng.run(12_416, recorder=rec)
    arr = rec.arrays()
    assert summary.aborted and summary.reason == AbortReason.EXCURSION
    if u1_plus == 2.0:
        assert arr["phi"][-1][eng.equality].min() < -sc.params.excursion_limit
    assert np.all(np.isfinite(arr["qddot"]))
    beyond = np.flatnonzero(limit_excess(eng, arr["phi"]) > sc.params.excursion_limit)
    latched = np.flatnonzero(arr["aborted"])
    assert beyond.size and latched[0] == beyond[0] == len(arr["t"]) - 1
    cfg = sc.supervisor.config
    limit = rest_ticks(float(np.max(np.abs(eng.qdot))), sc.sample_time, cfg.brake_gain, cfg.stop_speed)
    ticks, _, sigma, stopped = brake_to_rest(eng, limit)
    assert stopped and ticks <= limit and np.max(np.abs(eng.qdot)) < cfg.stop_speed
    assert sigma <= 0.0


@pytest.mark.parametrize("engine", ["reference", "fast"])
@pytest.mark.parametrize(("tolerance", "latch_tick"), [(0.5, 0), (0.65, 0), (0.7, 8), (0.75, 48), (0.8, None)])
def test_level1_tolerance_sets_how_much_of_u1_plus_a_row_may_miss(engine, tolerance, latch_tick):
    """PUMA with lambda = 0.1 on level 1 (docs/reproduction.md): the weakest directions of the rigid-body
    rows get only 29-40 % of u1+, so a row misses 60-71 % of it from the first tick on. The safe stop
    latches on the first tick whose miss exceeds ``level1_tolerance * u1+``: at once up to 0.65, a few
    ticks later at 0.7 and 0.75 (the miss grows), not within 200 ticks at 0.8. Both engines."""
    sc = scenarios.make("puma", damping=(0.1, 0.1, 0.1), level1_tolerance=tolerance)
    eng = make_engine(sc, engine)
    rec = Recorder(200, eng.n, eng.k, eng.m)
    summary = eng.run(200, recorder=rec)
    latched = np.flatnonzero(rec.arrays()["aborted"])
    if latch_tick is None:
        assert not summary.aborted and latched.size == 0
    else:
        assert summary.reason == AbortReason.LEVEL1_INFEASIBLE and latched[0] == latch_tick


#: A start of the paper's planar run moved by up to 1e-7 rad per joint (one of 2,000 draws) where
#: the rigid bar's drift passes u1+ at ~5.15 s: with eq. (27) as written it ends in a safe stop.
ROUND_OFF_STOP_Q0 = (
    1.5707962453432784,
    0.49299999022158336,
    -1.905599996752266,
    1.570796388562536,
    -1.4125999244779697,
    1.9055999305318454,
)


def _pushed_joint(max_amplitude: float, push: float, ticks: int = 400):
    """One joint at rest at q = 0.4, level 2 holding it there, the limit ``q <= 0.5`` (eq. 24,
    K = 0.1 s) and a constant joint disturbance ``push`` [rad/s^2] (eq. 5) driving it into the
    limit. The row's drift, ``K push`` per second, exceeds u1+ = 10 (eq. 20) for push > 100.
    Returns the largest phi / band, whether the safe stop latched, and the switching
    amplitude reported (``TickInfo.amplitude``, multiples of u1+): largest and last."""
    from tpsm_envs.supervisor import JointPositionLimits

    limit = JointPositionLimits([0], lower=[-10.0], upper=[0.5], approach_time=0.1)
    sup = small_supervisor(
        [limit],
        ConstantPath((0.4,)),
        n=1,
        u_plus=10.0,
        sample_time=5e-4,
        damping=(0.0, 0.01),  # an exact level 1: the ceiling holds phi, a damped one would let it creep
        max_amplitude=max_amplitude,
    )
    run = run_closed_loop(sup, [0.4], [0.0], ticks, disturbance=push, f_ar=1.0)
    amplitude = run["amplitude"]
    return float(np.max(run["phi"][:, 0])) / sup.band, bool(run["aborted"][-1]), amplitude.max(), amplitude[-1]


@pytest.mark.parametrize(
    ("max_amplitude", "push", "held"),
    [(1.0, 80.0, True), (1.0, 150.0, False), (2.0, 150.0, True), (2.0, 250.0, False), (5.0, 450.0, True)],
)
def test_the_amplitude_ceiling_holds_a_row_whose_drift_outruns_u1_plus(max_amplitude, push, held):
    """SupervisorConfig.max_amplitude: a row whose drift pushes it faster than u1+ takes back
    (eq. 20 fails) gets the amplitude that cancels the drift, up to ``max_amplitude u1+``. A push of
    K d = 8 per second is held by u1+ = 10 alone; 15 needs the ceiling (2: up to 20), 25 passes a
    ceiling of 20 and leaves the band (up to the excursion stop), 45 is held by the default 5.
    ``TickInfo.amplitude`` reports the amplitude used: ``K d / u1+`` in the hold (1 for K d = 8;
    more while the joint still arrives), the ceiling where the push passes it."""
    worst, aborted, peak, last = _pushed_joint(max_amplitude, push)
    if held:
        assert worst <= 1.05 and not aborted, worst
        assert last == pytest.approx(max(1.0, 0.1 * push / 10.0), rel=0.02), last
        assert last <= peak <= max_amplitude, peak
    else:
        assert worst > 1.5 or aborted, worst
        assert peak == max_amplitude, peak


def test_the_amplitude_ceiling_holds_what_u1_plus_alone_cannot():
    """The paper's planar run from a start moved by round-off (ROUND_OFF_STOP_Q0): in the x-limit
    and bar-angle phase the joints move fast enough that the rigid bar's drift needs up to ~2.8 u1+
    (eq. 20). Eq. (27) as written (``max_amplitude=1``) lets the bar-length row leave its band and
    ends in an ``excursion`` safe stop at ~5.15 s; with the default ceiling (5 u1+) the path is
    finished with every row in the band. Both engines."""
    for engine in ("reference", "fast"):
        ends = {}
        for amp in (1.0, 5.0):
            sc = scenarios.make("planar", q0=ROUND_OFF_STOP_Q0, max_amplitude=amp)
            eng = make_engine(sc, engine)
            summary = eng.run(12_500)
            ends[amp] = (summary.aborted, summary.reason, summary.finished, summary.max_excess / sc.params.band)
            ends[amp] += (summary.peak_amplitude,)
        assert ends[1.0][:2] == (True, AbortReason.EXCURSION), (engine, ends)
        assert ends[5.0][:3] == (False, AbortReason.NONE, True) and ends[5.0][3] < 0.5, (engine, ends)
        # StepSummary.peak_amplitude reports the ceiling's work: 1 as written; 1.61 u1+ here
        # (held from the start, the drift stays below the ~2.8 u1+ it reaches as written).
        assert ends[1.0][4] == 1.0 and 1.3 < ends[5.0][4] < 2.0, (engine, ends)


def test_round_off_moved_paper_runs_finish_in_the_band():
    """100 starts of the paper's planar run moved by up to 1e-7 rad per joint (fast batch engine).
    Its last phase follows round-off (docs/reproduction.md), and with eq. (27) as written some
    draws' bar-length row leaves the band by up to 9 bands (one ends in a safe stop); with the
    default amplitude ceiling every draw finishes the path within half a band of it."""
    from tpsm_envs.fast.engine import BatchEngine

    starts = moved_starts(scenarios.params_for("planar").q0, 100, seed=11)
    band = scenarios.params_for("planar").band
    worst = {}
    for amp in (1.0, 5.0):
        eng = BatchEngine([scenarios.make("planar", q0=s, max_amplitude=amp) for s in starts])
        out = eng.run(12_500)
        worst[amp] = float(np.max(out.max_excess)) / band
        if amp == 5.0:
            assert not np.any(out.aborted) and np.all(out.finished)
            assert np.all(out.peak_amplitude <= 5.0) and np.any(out.peak_amplitude > 1.0)
        else:
            assert np.all(out.peak_amplitude == 1.0)
    assert worst[1.0] > 3.0 and worst[5.0] < 0.5, worst


def test_the_paper_runs_never_raise_the_amplitude():
    """In both paper runs every active row's drift stays below u1+ (at most 0.57 u1+ in the 3R run,
    0.07 in the PUMA run), so the ceiling never acts: the runs are the same bit for bit with
    ``max_amplitude=1`` (eq. 27 as written). Fast engine, the whole runs."""
    for name, ticks in (("planar", 12_500), ("puma", 50_200)):
        recs = []
        for amp in (1.0, 5.0):
            sc = scenarios.make(name, max_amplitude=amp)
            eng = make_engine(sc, "fast")
            rec = Recorder(ticks, eng.n, eng.k, eng.m)
            eng.run(ticks, recorder=rec)
            recs.append(rec.arrays())
        for key in ("q", "qdot", "qddot", "phi", "f_ar"):
            np.testing.assert_array_equal(recs[0][key], recs[1][key], err_msg=f"{name} {key}")
        assert np.all(recs[1]["amplitude"] == 1.0), name  # TickInfo.amplitude: never raised


def test_u1_plus_too_small_in_the_environment_ends_the_episode_in_a_reported_safe_stop():
    env = gym.make(PLANAR, backend=BACKEND, scenario_overrides={"u1_plus": 2.0, "max_amplitude": 1.0})
    env.reset(seed=0)
    infos, terminated, truncated = run_until_terminated(env, 200)  # the stop latches at t ~ 3.2 s (step 161)
    info = infos[-1]
    assert terminated and not truncated and not info["is_success"]
    assert info["shield"]["abort"] and info["shield"]["reason"] == "excursion" and info["cost"] >= 1.0
    assert all(i["shield"]["amplitude"] == 1.0 for i in infos)  # eq. (27) as written


def test_the_environment_reports_the_raised_amplitude():
    """``info["shield"]["amplitude"]``: the same u1+ = 2 with the default ceiling (5 u1+). The
    rows the drift outruns get up to 5 u1+, the step reports it (1 < amplitude <= 5), and the
    episode runs 200 steps without a stop (eq. 27 as written stops at step 161, the test above)."""
    env = gym.make(PLANAR, backend=BACKEND, scenario_overrides={"u1_plus": 2.0})
    _, info0 = env.reset(seed=0)
    assert info0["shield"]["amplitude"] == 1.0
    infos, _, _ = run_until_terminated(env, 200)
    amplitudes = np.array([i["shield"]["amplitude"] for i in infos])
    assert not any(i["shield"]["abort"] for i in infos) and len(infos) == 200
    assert 1.0 < amplitudes.max() <= 5.0 and np.all(amplitudes >= 1.0)


def test_a_sphere_moving_into_the_bar_stops_before_contact():
    """PUMA, the path held still (speed 0), a sphere (R = 0.1 m + 0.1 m margin) rising at 3 m/s from
    0.65 m under the bar: the shield lifts the bar out of its way. With eq. (27) as written
    (``max_amplitude=1``) it does so until the joints move too fast for the rigid-body rows (their
    drift passes u1+, eq. 20), and then stops; with the default ceiling (5 u1+) it holds every row
    in the band for the whole 0.4 s, without a stop.

    Bounds: the stop latches no later than the first tick whose phi passes the excursion limit
    (N = 0), within 0.4 s (2,000 ticks; the sphere needs 0.15 s to reach the still bar's margin);
    no collision row's sigma is > 0 before the stop (no contact); the brake then stops the robots
    ("the robots must be stopped", Section 5.3.1): it keeps no row of the moving sphere, the joints
    slow down, the bar's rows stay within a few bands, and the joints come to rest within
    :func:`rest_ticks`. The sphere, which keeps rising, then reaches the stopped bar's margin.
    """
    kwargs = {"obstacle_center": (0.51, 1.11, -0.3), "obstacle_velocity": (0.0, 0.0, 3.0), "R_so": 0.1}
    held = scenarios.make("puma", **kwargs)
    eng = make_engine(held, "fast")
    summary = eng.run(2000, Command(speed=0.0))
    assert not summary.aborted and summary.max_excess == 0.0 and summary.max_sigma_ineq < 0.0
    sc = scenarios.make("puma", max_amplitude=1.0, **kwargs)
    eng = ReferenceEngine(sc)
    rec = Recorder(2000, eng.n, eng.k, eng.m)
    summary = eng.run(2000, Command(speed=0.0), recorder=rec)
    arr = rec.arrays()
    assert summary.aborted and summary.reason in AbortReason.ALL
    assert np.all(np.isfinite(arr["qddot"]))
    latched = int(np.flatnonzero(arr["aborted"])[0])
    beyond = np.flatnonzero(limit_excess(eng, arr["phi"]) > sc.params.excursion_limit)
    assert beyond.size == 0 or latched <= beyond[0]
    collision = sc.supervisor.level1.groups["collision"]
    assert np.max(arr["sigma"][: latched + 1, collision]) < 0.0
    cfg = sc.supervisor.config
    limit = rest_ticks(float(np.max(np.abs(eng.qdot))), sc.sample_time, cfg.brake_gain, cfg.stop_speed)
    rec2 = Recorder(limit, eng.n, eng.k, eng.m)
    after = eng.run(limit, recorder=rec2, until_stopped=True)
    assert after.stopped and np.all(np.isfinite(rec2.arrays()["qddot"]))
    speed = np.linalg.norm(np.concatenate([arr["qdot"][latched:], rec2.arrays()["qdot"]]), axis=1)
    # Slower on every tick down to the rigid rows' chatter (~0.1 rad/s), never above the stop's speed.
    assert np.max(speed) <= speed[0] and np.all(np.diff(speed)[speed[1:] > 0.5] <= 1e-12)
    assert not np.any(arr["active"][latched + 1 :, collision]) and not np.any(rec2.arrays()["active"][:, collision])
    eq = sc.supervisor.level1.rows(sc.supervisor.context(eng.q, eng.qdot, 0.0)).equality
    assert np.max(np.abs(rec2.arrays()["sigma"][:, eq])) < 5 * sc.params.band


@pytest.mark.parametrize("engine", ["reference", "fast"])
def test_after_a_stop_the_brake_does_not_chase_a_fast_obstacle(engine):
    """A sphere rising into the still PUMA bar at 30 m/s (found by a review): the stop latches at
    0.06 s with the joints at 19 rad/s. A brake that kept the sphere's rows chased it, up to
    91 rad/s with commands of 16,000 rad/s^2, and gave up the bar's rows, which reached 3.4. The
    brake keeps no moving row: the joints slow down from the stop on and the bar holds."""
    sc = scenarios.make("puma", obstacle_center=(0.51, 1.11, -3.5), obstacle_velocity=(0.0, 0.0, 30.0), R_so=0.1)
    tr = tpsm_envs.simulate(sc, duration=0.16, engine=engine, command=Command(speed=0.0), progress=False)
    assert tr.reason == "excursion"
    i = int(np.argmax(tr.aborted))
    assert 0.05 < tr.t[i] < 0.07
    speed = np.linalg.norm(tr.qdot[i:], axis=1)
    assert np.all(np.diff(speed) <= 1e-12) and speed[-1] < 0.01 * speed[0]
    assert np.max(np.abs(tr.sigma[i:, tr.equality])) < 5 * sc.params.band


def squeeze_supervisor():
    """Three free joints; a rigid link 5 (q1 - q2) = 0 (equality; the factor keeps its sliding chatter
    in qdot, ``Ts u1+ / |L_g phi|`` = 0.007 rad/s, well below ``stop_speed``); ``q0 <= 0.5`` and a lower limit
    ``q0 >= 0.3 + 0.5 t`` that rises into it (FunctionConstraint rows, eq. 24 with K = 0.1 s). The
    feasible interval of q0 closes at t = 0.4 s; level 2 holds q0 at 0.4 and moves q1, q2 to 0.5."""
    k = 0.1
    link = FunctionConstraint(
        "link", lambda q, t: [5.0 * (q[1] - q[2])], lambda q, t: [[0.0, 5.0, -5.0]], 1, k, equality=True
    )
    upper = FunctionConstraint("upper", lambda q, t: [q[0] - 0.5], lambda q, t: [[1.0, 0.0, 0.0]], 1, k)
    lower = FunctionConstraint(
        "lower",
        lambda q, t: [0.3 + 0.5 * t - q[0]],
        lambda q, t: [[-1.0, 0.0, 0.0]],
        1,
        k,
        time_derivative=lambda q, t: [0.5],
    )
    return small_supervisor([link, upper, lower], ConstantPath((0.4, 0.5, 0.5)), n=3)


def test_contradictory_level_1_rows_stop_with_level1_infeasible_and_the_equality_stays_in_its_band():
    """Bounds: the stop latches (reason ``level1_infeasible``) no later than the first tick on which
    both limits have phi > 0 (N = 0: both rows are then active, ``L_g phi`` has rank 1 and the solve
    cannot meet both ``-u1+`` rows) and before the interval closes (800 ticks); the brake keeps the
    still-feasible equality (``Supervisor._brake``): its |phi| stays within the band on every tick
    after the stop; the joints it does not keep on the moving limit come to rest within
    :func:`rest_ticks`; every command is finite."""
    sup = squeeze_supervisor()
    ticks = 1200
    run = run_closed_loop(sup, [0.4, 0.0, 0.0], [0.0, 1.0, 1.0], ticks)
    assert np.all(np.isfinite(run["qddot"]))
    latched = int(np.flatnonzero(run["aborted"])[0])
    assert run["reason"][latched] == AbortReason.LEVEL1_INFEASIBLE == "level1_infeasible"
    both = np.flatnonzero((run["phi"][:, 1] > 0) & (run["phi"][:, 2] > 0))
    assert latched <= (both[0] if both.size else ticks) and latched < 800
    band_limit = sup.band_limit
    assert np.all(np.abs(run["phi"][latched + 1 :, 0]) <= band_limit)
    # q1, q2 come to rest; q0 keeps riding the rising lower limit on the ticks where the brake can
    # still meet all of level 1 (it replaces level 2), until the interval gets narrower than K qdot.
    qd = float(np.max(np.abs(run["qdot"][latched, 1:])))
    cfg = sup.config
    limit = rest_ticks(qd, cfg.sample_time, cfg.brake_gain, cfg.stop_speed)
    at_rest = np.flatnonzero(np.max(np.abs(run["qdot"][latched:, 1:]), axis=1) < cfg.stop_speed)
    assert at_rest.size and at_rest[0] <= limit
    assert np.max(np.abs(run["qdot"][-1, 1:])) < 0.1 * cfg.stop_speed  # and they stay there (chatter aside)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("where", ["q", "qdot"])
def test_nan_in_the_state_ends_the_episode_in_a_nonfinite_stop_with_finite_outputs(env_id, where):
    """Bounds: ``"nonfinite"`` on the first tick that reads the state (N = 1 tick); a finite command;
    a finite observation and reward; with a NaN position the finite joint speeds brake to rest."""
    env = gym.make(env_id, backend=BACKEND, control_dt=FAST_DT)
    u = env.unwrapped
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(3):
        env.step(env.action_space.sample())
    state = u.engine.get_state()
    snapshot = inject(state, where, 1, np.nan)
    eng = u.engine
    eng.set_state(snapshot)
    rec = Recorder(1, eng.n, eng.k, eng.m)
    with quiet():
        eng.run(1, recorder=rec)
    assert rec.aborted[0] and np.all(np.isfinite(rec.qddot[0])) and eng.reason == "nonfinite"
    eng.set_state(snapshot)
    with quiet():
        obs, reward, terminated, _, info = env.step(neutral(env))
    assert terminated and info["shield"]["abort"] and info["shield"]["reason"] == "nonfinite"
    assert np.all(np.isfinite(obs)) and obs in env.observation_space and np.isfinite(reward)
    # a safe stop is a violation even when no row was measured beyond the band
    assert info["shield"]["max_excess"] == 0.0 and info["cost_terms"]["violation"] == 1.0
    if where == "q":
        cfg = u.scenario.supervisor.config
        limit = rest_ticks(float(np.max(np.abs(state["qdot"]))), u.scenario.sample_time, cfg.brake_gain, cfg.stop_speed)
        with quiet():
            *_, stopped = brake_to_rest(eng, limit)
        assert stopped and np.max(np.abs(eng.qdot)) < cfg.stop_speed
    env.reset(seed=0)  # usable again
    env.step(neutral(env))


def test_a_disturbance_beyond_eq20_is_reported_and_ends_in_a_safe_stop():
    """d_c of 200 rad/s^2 on every joint (|L_g phi d_c| up to ~400 > u1+ = 10 for the rigid bar): the
    excursion is detected (every step beyond the band costs ``violation = 1``), and the stop latches
    on the first tick whose phi passes the excursion limit (N = 0)."""
    dist = SinusoidalDisturbance((200.0,) * 6, (1.0, 1.3, 0.7, 0.9, 1.1, 0.5), (0.0, 1.0, 2.0, 3.0, 4.0, 5.0))
    sc = scenarios.make("planar", disturbance=dist)
    eng = ReferenceEngine(sc)
    rec = Recorder(2000, eng.n, eng.k, eng.m)
    summary = eng.run(2000, recorder=rec)
    arr = rec.arrays()
    assert summary.aborted and summary.reason == AbortReason.EXCURSION and np.all(np.isfinite(arr["qddot"]))
    beyond = np.flatnonzero(limit_excess(eng, arr["phi"]) > sc.params.excursion_limit)
    assert np.flatnonzero(arr["aborted"])[0] == beyond[0]
    env = gym.make(PLANAR, backend=BACKEND, control_dt=FAST_DT)
    env.reset(seed=0, options={"disturbance_amplitude": 200.0})
    info = run_until_terminated(env, 200)[0][-1]
    assert info["shield"]["abort"] and info["shield"]["reason"] == "excursion"


def test_a_constant_offset_keeps_the_planar_rigid_bar_in_its_band():
    """A set point held at an offset of (-0.1 m, -0.1 m, +0.1 rad) stretches both planar arms (t ~ 3.08 s).

    With a level-2 damping of 0.1 (the earlier default) the joints reached ~11 rad/s there, the drift of the
    rigid-bar row reached u1+ (eq. 20) and |phi| grew to 8 bands; with 0.3 (the planar default) the
    row stays in its band. Reference engine."""
    env = gym.make(PLANAR, action_mode="speed+reference", backend=BACKEND)
    env.reset(seed=0)
    action = np.array([1.0, -1.0, -1.0, 1.0], dtype=np.float32)
    for _ in range(160):
        _, _, terminated, _, info = env.step(action)
        assert not terminated
        if info["shield"]["max_excess"] > 0:
            assert info["cost_terms"]["violation"] == 1.0  # reported, at least
        assert info["shield"]["max_excess"] == 0.0, (info["t"], info["shield"]["max_excess"])


#: Episodes of the full stress run without joint-speed limits (commit 680d558) that left the band
#: within eq. (20): (environment, episode) of ``StressConfig(episodes=3000)``, seed 0.
UNLIMITED_EXCURSIONS = [(PLANAR, 148), (PLANAR, 1176), (PLANAR, 1871), (PLANAR, 2002), (PLANAR, 2329), (PLANAR, 2717)]
UNLIMITED_EXCURSIONS += [(PUMA, 2758)]


def test_the_joint_speed_limits_keep_the_flagged_stress_episodes_in_the_band():
    """The episodes where the stretched planar arms (or PUMA bang-bang set points) drove the joints so
    fast that the rigid bar's drift passed u1+ (eq. 20): with the environments' default joint-speed
    limits (eqs. 22-23) none leaves the band; without them (``qdot_max=None``) and with eq. (27) as
    written (``max_amplitude=1``) they do. Without the limits, the default amplitude ceiling alone
    keeps the episode checked within one band.

    Without the limits, episode 2002 (bang-bang set points, no disturbance) is the one checked:
    it left the band by 3.50-3.84 bands in each of 30 starts moved by up to 1e-7 rad, where
    1871, the worst in the full run, stayed inside in 7 of 7 such starts."""
    from tpsm_envs.stress import StressConfig, episode_specs, run_episode

    config = StressConfig(episodes=3000)
    specs = {(s.env_id, s.episode): s for s in episode_specs(config)}
    for key in UNLIMITED_EXCURSIONS:
        spec = specs[key]
        assert spec.disturbance != "beyond_eq20"
        res = run_episode(spec, config)
        assert res.exception is None, res.exception
        assert res.excursion_steps == 0 and res.abort is None, (key, res.excursions, res.abort)
    unlimited = dataclasses.replace(config, scenario_overrides={"qdot_max": None, "max_amplitude": 1.0})
    res = run_episode(specs[(PLANAR, 2002)], unlimited)
    assert res.excursion_steps >= 1 and res.worst_excess > 2.0 * unlimited_band(), res.excursions
    assert {x["row"] for x in res.excursions} == {"bar_length"}
    ceiling_only = dataclasses.replace(config, scenario_overrides={"qdot_max": None})
    res = run_episode(specs[(PLANAR, 2002)], ceiling_only)
    assert res.abort is None and res.worst_excess < unlimited_band(), res.excursions


def unlimited_band() -> float:
    """The chattering band of the planar task, Ts u1+ (eq. 41)."""
    return scenarios.params_for("planar").band


# ============================================================== determinism
def _single_agent_rollout(env_id: str, seed: int, steps: int = 1000) -> list:
    """``steps`` steps of seeded random actions with a random disturbance; episodes restart without a seed."""
    env = gym.make(env_id, disturbance_amplitude=1.0)
    env.action_space.seed(seed)
    out = [env.reset(seed=seed)]
    for _ in range(steps):
        step = env.step(env.action_space.sample())
        out.append(step)
        if step[2] or step[3]:
            out.append(env.reset())  # the generator goes on
    out.append(env.unwrapped.engine.get_state())
    return out


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_gives_bit_identical_1000_step_rollouts(env_id):
    first = _single_agent_rollout(env_id, seed=123)
    second = _single_agent_rollout(env_id, seed=123)
    assert sum(len(x) == 5 for x in first) >= 1000
    assert data_equivalence(first[:-1], second[:-1], exact=True)
    assert same(first[-1], second[-1])
    other = _single_agent_rollout(env_id, seed=124, steps=50)
    assert not data_equivalence(first[:51], other[:51], exact=True)


def _multi_agent_rollout(scenario: str, seed: int, steps: int = 1000) -> list:
    from tpsm_envs.multiagent import bar_carry_v0

    env = bar_carry_v0.parallel_env(scenario=scenario, disturbance_amplitude=1.0)
    out = [env.reset(seed=seed)]
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)
    for _ in range(steps):
        if not env.agents:
            out.append(env.reset())
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        out.append(env.step(actions))
    out.append(env.state())
    return out


@pytest.mark.parametrize("scenario", ["planar", "puma"])
def test_same_seed_gives_bit_identical_1000_step_multi_agent_rollouts(scenario):
    first = _multi_agent_rollout(scenario, seed=7)
    second = _multi_agent_rollout(scenario, seed=7)
    assert sum(len(x) == 5 for x in first) >= 1000
    assert data_equivalence(first, second, exact=True)
    other = _multi_agent_rollout(scenario, seed=8, steps=50)
    assert not data_equivalence(first[:51], other[:51], exact=True)


# ============================================================== stress, CI size
def test_small_stress_run_passes():
    """``tpsm stress --small``: one short episode per environment, action mode, policy and disturbance
    setting; no exception, no NaN, every excursion reported and, past the limit, stopped (docs/reliability.md)."""
    from tpsm_envs.stress import StressConfig, format_report, run_stress

    config = StressConfig.small()
    report = run_stress(config, progress=False)
    totals = report["totals"]["all"]
    assert totals["episodes"] == 2 * len(config.combinations) == 54
    assert totals["exceptions"] == 0, report["first_traceback"]
    assert totals["nonfinite"] == 0 and totals["obs_outside"] == 0
    assert totals["unreported_excursions"] == 0 and totals["unstopped_beyond_limit"] == 0
    assert totals["steps"] > 0 and totals["ticks"] > 0
    assert report["passed"], [f["excursions"] for f in report["flagged"]]
    # The raised switching amplitude is counted from info["shield"]["amplitude"], within the ceiling:
    # the disturbance beyond eq. (20) raises it (measured: 106 steps in 10 of its 18 episodes).
    beyond = [s for s in report["by_setting"] if s["disturbance"] == "beyond_eq20"]
    assert sum(s["raised_steps"] for s in beyond) > 0 and 1.0 < totals["peak_amplitude"] <= 5.0
    assert totals["raised_steps"] >= totals["raised_episodes"] > 0
    assert "raised amplitude" in format_report(report)


@pytest.mark.parametrize("name", ["stress.json", "stress-epyc.json"])
def test_the_committed_stress_reports_format(name):
    """docs/reliability.md's tables come from these files; stress.json predates the amplitude
    counting, and format_report raised KeyError on it (found by a review)."""
    import json
    from pathlib import Path

    from tpsm_envs.stress import format_report

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / name
    text = format_report(json.loads(path.read_text()))
    assert ("not recorded" in text) == (name == "stress.json")
    assert "PASSED" in text or "FAILED" in text


def test_disturbed_band_is_the_disturbance_one_sample_term():
    """A bounded d_c adds ``Ts L_g phi_i d_c`` to each sample of phi (eq. 21 in the Euler step of eq. 41):
    the stress run's allowance is ``Ts A |L_g phi_i|_1`` per row, from the reference rows at that tick,
    and a step that stays within it is counted apart from the excursions (still reported by the env)."""
    from tpsm_envs.stress import StressConfig, _disturbed_allowance, episode_specs, run_episode

    env = gym.make(PLANAR, backend=BACKEND, control_dt=FAST_DT)
    env.reset(seed=0)
    u = env.unwrapped
    eng = u.engine
    rec = Recorder(3, eng.n, eng.k, eng.m)
    eng.run(3, recorder=rec)
    arr = rec.arrays()
    allowance = _disturbed_allowance(env, arr, 2.0)
    sup, ts = u.scenario.supervisor, u.scenario.sample_time
    expected = np.array(
        [
            2.0 * ts * np.abs(sup.level1.rows(sup.context(arr["q"][k], arr["qdot"][k], arr["t"][k])).lg).sum(axis=1)
            for k in range(3)
        ]
    )
    expected[1:] = np.maximum(expected[1:], expected[:-1])
    np.testing.assert_allclose(allowance, expected, rtol=1e-12)
    assert np.all(allowance > 0) and allowance.shape == arr["phi"].shape

    # The first bounded-disturbance planar episode of the full run in which a step overshoots the
    # band within its allowance (the first tick of a disturbed start overshoots by ~1e-4, 2 % of the
    # band, within its ~1e-3 allowance): not an excursion. Which episode it is follows round-off
    # (42 on the machine of the recorded run, 16 on another), so the test looks for it; 21 of the
    # first 300 bounded ones had one on the 2026-12-23 machine.
    config = StressConfig(episodes=3000)
    bounded = [s for s in episode_specs(config) if s.env_id == PLANAR and s.disturbance == "bounded"]
    res = None
    for spec in bounded[:300]:
        res = run_episode(spec, config)
        assert res.exception is None
        if res.disturbed_band_steps:
            break
    assert res.disturbed_band_steps >= 1 and res.excursion_steps == 0
    assert 0 < res.worst_disturbed_band_excess < 0.1 * u.scenario.params.band
