"""The Gymnasium environments: API, spaces, actions, options, seeding, copies, vector envs (issue 4).

The reference engine is slow (0.5-0.8 ms per supervisor tick), so most tests use
a short agent period (``control_dt = 0.002`` s: 4 ticks for the planar task, 10
for PUMA) and few steps; the environment is the same at any ``control_dt``.
Physics at the default period is in ``test_envs_shield.py``.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import pickle
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from helpers import neutral

import tpsm_envs
from tpsm_envs.engine import Recorder
from tpsm_envs.envs import ENV_IDS, SafetyGymnasiumWrapper
from tpsm_envs.envs.base import COST_TERMS, REWARD_TERMS
from tpsm_envs.envs.planar_bar_carry_v0 import PlanarBarCarryEnv
from tpsm_envs.envs.puma_bar_carry_v0 import PumaBarCarryEnv
from tpsm_envs.errors import ActionError, ConfigurationError

PLANAR, PUMA = ENV_IDS
BACKEND = "reference"
FAST_DT = 0.002
MODES = ("speed", "reference", "speed+reference")
ACTION_DIM = {(PLANAR, "speed"): 1, (PLANAR, "reference"): 3, (PLANAR, "speed+reference"): 4}
ACTION_DIM |= {(PUMA, "speed"): 1, (PUMA, "reference"): 6, (PUMA, "speed+reference"): 7}


def make(env_id: str, **kwargs):
    kwargs.setdefault("backend", BACKEND)
    kwargs.setdefault("control_dt", FAST_DT)
    return gym.make(env_id, **kwargs)


def same_state(a, b) -> bool:
    """Exact equality of engine states (dicts, dataclasses, arrays)."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and same_state(dataclasses.asdict(a), dataclasses.asdict(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_state(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


def rollout(env, actions, seed=None, options=None):
    """(obs, reward, terminated, truncated, info) of a reset and a sequence of actions."""
    out = [env.reset(seed=seed, options=options)]
    for a in actions:
        out.append(env.step(a))
    return out


# ------------------------------------------------------------ registration
def test_ids_registered_by_import_and_module_form():
    assert ENV_IDS == ("tpsm_envs/PlanarBarCarry-v0", "tpsm_envs/PumaBarCarry-v0")
    for env_id in ENV_IDS:
        assert env_id in gym.registry
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == 1000
        assert isinstance(spec.entry_point, str)
    env = gym.make("tpsm_envs:PlanarBarCarry-v0", backend=BACKEND)
    assert isinstance(env.unwrapped, PlanarBarCarryEnv)
    env = gym.make("tpsm_envs:PumaBarCarry-v0", backend=BACKEND)
    assert isinstance(env.unwrapped, PumaBarCarryEnv)


def test_import_is_cheap_and_lazy():
    code = (
        "import sys, time; t = time.perf_counter(); import tpsm_envs; dt = time.perf_counter() - t; "
        "import gymnasium as gym; assert 'tpsm_envs/PumaBarCarry-v0' in gym.registry; "
        "heavy = [m for m in ('tpsm_envs.envs.base', 'tpsm_envs.engine', 'matplotlib') if m in sys.modules]; "
        "print(dt, heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split(" ", 1)
    assert float(out[0]) < 0.5
    assert out[1].strip() == "[]"


# --------------------------------------------------------------- checkers
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("mode", MODES)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id, mode):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")  # the [rl] extra
    env = gym.make(env_id, action_mode=mode, backend=BACKEND)  # the default agent period
    check_env(env.unwrapped)  # also makes and renders every render mode through the spec
    sb3_checker.check_env(env.unwrapped, warn=True)
    assert env.action_space.shape == (ACTION_DIM[(env_id, mode)],)
    assert env.action_space.dtype == np.float32
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_space_float32_finite_and_named(env_id):
    env = make(env_id)
    space = env.observation_space
    assert space.dtype == np.float32
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    names = env.unwrapped.observation_names
    assert len(names) == space.shape[0] == (41 if env_id == PLANAR else 69)
    assert len(set(names)) == len(names)
    obs, _ = env.reset()
    assert obs.dtype == np.float32 and obs in space


@pytest.mark.parametrize(("env_id", "task_rows"), [(PLANAR, 14), (PUMA, 14)])
def test_joint_speed_limits_in_level_1_not_in_the_observation(env_id, task_rows):
    """The environments add ``qdot_max`` (eqs. 22-23) as the last level-1 group: above the paper
    run's fastest joints, reported in info, not observed; ``scenario_overrides`` removes or replaces it."""
    env = make(env_id)
    u = env.unwrapped
    cls = type(u)
    n = u.n
    limits = np.broadcast_to(np.asarray(cls.default_qdot_max, dtype=float), (n,))
    assert u.scenario.params.speed_limits(n).tolist() == limits.tolist()
    assert u.row_names[task_rows:] == tuple(
        [f"joint_speed.max[{j}]" for j in range(n)] + [f"joint_speed.min[{j}]" for j in range(n)]
    )
    assert not any("joint_speed" in name for name in u.observation_names)
    _, info = env.reset()
    assert info["shield"]["phi"].shape == (task_rows + 2 * n,)
    np.testing.assert_array_equal(info["shield"]["phi"][task_rows:], np.concatenate([-limits, -limits]))
    off = make(env_id, scenario_overrides={"qdot_max": None})
    assert off.unwrapped.m == task_rows and off.observation_space == env.observation_space
    other = make(env_id, scenario_overrides={"qdot_max": 3.0})
    assert other.unwrapped.scenario.params.qdot_max == 3.0
    with pytest.raises(ConfigurationError) as err:
        make(env_id, scenario_overrides={"qdot_max": -1.0})
    assert err.value.parameter == "qdot_max"


@pytest.mark.parametrize("env_id", [PLANAR, PUMA])
def test_unknown_make_argument_is_named_with_the_known_ones(env_id):
    with pytest.raises(ConfigurationError) as err:
        make(env_id, speed_limit=2.0)
    assert err.value.parameter == "speed_limit"
    known = str(err.value).split("known: ")[1]
    assert "'action_mode'" in known and "'scenario_overrides'" in known and "'initial_error'" in known
    assert ("'obstacle_center'" in known) == (env_id == PUMA)


def test_joint_speed_limit_holds_and_counts_as_intervention():
    """A low limit (2 rad/s) meets the paper's start transient: every joint stays within
    ``qdot_max + Ts u1+`` (the band of eq. 41, in rad/s) and the steps it acts in count as intervention."""
    env = make(PLANAR, action_mode="speed", control_dt=0.02, scenario_overrides={"qdot_max": 2.0})
    u = env.unwrapped
    env.reset()
    band = u.scenario.supervisor.band_limit
    acted = 0
    for _ in range(60):
        _, _, terminated, _, info = env.step(np.ones(1, dtype=np.float32))
        assert np.max(np.abs(u.engine.qdot)) <= 2.0 + band
        assert info["shield"]["max_excess"] == 0.0 and not terminated
        speed_rows = [r for r in info["shield"]["active"] if r.startswith("joint_speed")]
        if speed_rows:
            acted += 1
            assert info["cost_terms"]["intervention"] > 0
    assert acted > 0


def _table(doc: str, section: str) -> list[list[str]]:
    body = re.split(r"\n\s*## ", doc.split(f"## {section}", 1)[1], maxsplit=1)[0]
    rows = [line.strip() for line in body.splitlines() if line.strip().startswith("|")]
    return [[c.strip() for c in row.strip("|").split("|")] for row in rows[2:]]


def _number(text: str) -> float:
    text = text.strip("`")
    return {"pi": np.pi, "-pi": -np.pi}.get(text, None) or float(text)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_docstring_is_the_manual_and_matches_the_spaces(env_id):
    env = make(env_id)
    cls = type(env.unwrapped)
    doc = cls.__doc__
    for section in (
        "## Description",
        "## Action Space",
        "## Observation Space",
        "## Rewards",
        "## Cost",
        "## Starting State",
        "## Episode End",
        "### Termination",
        "### Truncation",
        "## Arguments",
        "## Version History",
    ):
        assert section in doc, section
    low, high = env.observation_space.low, env.observation_space.high
    covered = []
    for num, _, lo, hi, _unit in _table(doc, "Observation Space"):
        a, _, b = num.partition("-")
        idx = list(range(int(a), int(b or a) + 1))
        covered += idx
        np.testing.assert_allclose(low[idx], _number(lo), rtol=1e-6)
        np.testing.assert_allclose(high[idx], _number(hi), rtol=1e-6)
    assert covered == list(range(env.observation_space.shape[0]))
    args = {re.sub(r"[`*\s]", "", r[0]) for r in _table(doc, "Arguments")}
    params = set(inspect.signature(cls.__init__).parameters) - {"self", "variation"}
    params |= set(cls.variation_defaults)
    assert params == {a for arg in args for a in arg.split(",")}


# ---------------------------------------------------------------- actions
@pytest.mark.parametrize(
    "bad",
    [
        [np.nan, 0, 0, 0],
        [1.0, np.inf, 0, 0],
        [1.0, 0, -np.inf, 0],
        [1.0, 0, 0],
        [[1.0, 0, 0, 0]],
        1.0,
        "1.0",
        ["1", "0", "0", "0"],
        [True, False, True, False],
        [1 + 0j, 0, 0, 0],
        None,
        {"speed": 1.0},
        [object(), 0, 0, 0],
    ],
)
def test_bad_actions_raise_value_error_and_leave_state(bad):
    env = make(PLANAR).unwrapped
    env.reset(seed=0)
    env.step(neutral(env))
    before = env.engine.get_state()
    with pytest.raises(ValueError) as info:
        env.step(bad)
    assert isinstance(info.value, ActionError)
    assert "action" in str(info.value)
    assert same_state(before, env.engine.get_state())
    # The environment carries on as if the bad call never happened.
    ref = make(PLANAR).unwrapped
    ref.reset(seed=0)
    ref.step(neutral(ref))
    assert data_equivalence(env.step(neutral(env))[0], ref.step(neutral(ref))[0], exact=True)


def _assert_alike(a, b, where="step"):
    """Same structure, keys in the same order and leaf types; numbers equal up to round-off
    (the two engines' kernels differ in the last bits), everything else exactly."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            _assert_alike(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, tuple) and not all(isinstance(v, str) for v in a):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_alike(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=where)
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12), where
    else:
        assert a == b, where


@pytest.mark.parametrize(
    "env_id, mode, steps",
    [(PLANAR, "speed", 12), (PLANAR, "reference", 12), (PLANAR, "speed+reference", 12), (PUMA, "speed+reference", 6)],
)
def test_fast_and_reference_backends_step_alike(env_id, mode, steps):
    """The compiled backend's step reads the engine's summary row directly, the reference's
    builds a StepSummary: the same observations, rewards, flags and info, type for type
    (Python floats, ints, bools, tuples; arrays of the same dtype and shape), the same active
    rows, values equal up to the engines' round-off."""
    out = {}
    # A tight bar-angle limit (planar) puts active rows, and so margins, in most steps.
    overrides = {"theta_max": 0.02} if env_id == PLANAR else {}
    for backend in ("fast", "reference"):
        env = make(
            env_id, action_mode=mode, backend=backend, disturbance_amplitude=1.0, scenario_overrides=overrides
        ).unwrapped
        env.action_space.seed(7)
        runs = [env.reset(seed=3)]
        for _ in range(steps):
            runs.append(env.step(env.action_space.sample() * 1.5))  # some entries clipped
        out[backend] = runs
    if env_id == PLANAR and mode != "reference":
        assert sum(bool(r[-1]["shield"]["margins"]) for r in out["fast"][1:]) >= 3  # rows were active
    for i, (a, b) in enumerate(zip(out["fast"], out["reference"], strict=True)):
        _assert_alike(a, b, f"step {i}")
    info = out["fast"][-1][-1]
    assert type(info["shield"]["max_excess"]) is float and type(info["ticks"]) is int
    assert type(info["is_success"]) is bool and type(info["shield"]["active"]) is tuple


def test_float64_int_and_out_of_range_actions():
    envs = [make(PLANAR).unwrapped for _ in range(2)]
    for e in envs:
        e.reset(seed=0)
    a = np.array([0.2, -0.5, 0.3, 1.0], dtype=np.float32)
    o1 = envs[0].step(a)[0]
    o2 = envs[1].step(a.astype(np.float64))[0]
    assert data_equivalence(o1, o2, exact=True)
    # Clipped to [-1, 1] as documented: 7 acts as 1 and -3 as -1.
    o1 = envs[0].step(np.array([7.0, -3.0, 0.0, 1.0]))[0]
    o2 = envs[1].step(np.array([1, -1, 0, 1]))[0]  # integers are numbers too
    assert data_equivalence(o1, o2, exact=True)
    # A scalar is accepted where the action has one entry.
    speed = make(PLANAR, action_mode="speed").unwrapped
    speed.reset()
    speed.step(0.5)
    speed.step([0.5])


def test_speed_action_maps_to_path_speed():
    env = make(PLANAR, action_mode="speed").unwrapped
    env.reset()
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([-1.0]))  # speed 0: the path stays put
        assert info["s"] == 0.0
    # Without auto-regulation the action is still the ceiling of f_AR, which the integrator of
    # eq. (43) follows at Ts / tau_AR per tick (no jump in sdot): 0 -> 0.5 in 0.025 s, then
    # s advances at exactly half of sdot_max.
    env = make(PLANAR, action_mode="speed", autoregulation=False).unwrapped
    env.reset()
    cfg, ts = env.scenario.supervisor.config, env.scenario.sample_time
    ramp = ts / cfg.tau_ar
    f_prev, s_prev = 0.0, 0.0
    for step in range(1, 21):
        _, _, _, _, info = env.step(np.array([0.0]))  # half of sdot_max
        f = info["shield"]["f_ar"]
        assert f == pytest.approx(min(0.5, step * env.ticks_per_step * ramp), abs=1e-12)
        if f_prev == pytest.approx(0.5, abs=1e-12):
            assert info["s"] - s_prev == pytest.approx(0.5 * cfg.sdot_max * FAST_DT, rel=1e-9)
        f_prev, s_prev = f, info["s"]
    assert f_prev == pytest.approx(0.5, abs=1e-12)


def test_reference_offsets_have_documented_bounds():
    env = make(PUMA, action_mode="reference", max_offset_position=0.05, max_offset_angle=0.02).unwrapped
    env.reset()
    command, offset = env._command(np.array([1, -1, 0.5, 1, -1, 0.5]))
    assert command.speed == 1.0
    np.testing.assert_allclose(offset, [0.05, -0.05, 0.025, 0.02, -0.02, 0.01])
    env = make(PLANAR).unwrapped
    command, offset = env._command(np.array([0.0, 2.0, -1.0, 1.0]))
    assert command.speed == 0.5
    np.testing.assert_allclose(offset, [0.1, -0.1, 0.1])
    # The defaults: 0.1 m / 0.1 rad planar, 0.05 m / 0.05 rad PUMA (the range the stress run holds).
    env = make(PUMA).unwrapped
    _, offset = env._command(np.array([1.0, 1, -1, 1, 1, -1, 1]))
    np.testing.assert_allclose(offset, [0.05, -0.05, 0.05, 0.05, -0.05, 0.05])
    env = make(PUMA, max_offset_position=0.1).unwrapped  # one argument given, the other its default
    _, offset = env._command(np.array([1.0, 1, 0, 0, 1, 0, 0]))
    np.testing.assert_allclose(offset, [0.1, 0, 0, 0.05, 0, 0])


# ------------------------------------------------------- options, arguments
def test_unknown_reset_option_and_bad_arguments_raise():
    env = make(PLANAR)
    env.reset()
    with pytest.raises(ValueError, match="unknown reset option 'obstacle_center'"):
        env.reset(options={"obstacle_center": (0, 0, 0)})  # a PUMA option
    with pytest.raises(ValueError, match="initial_error"):
        env.reset(options={"initial_error": [0.0, 0.0]})
    with pytest.raises(ValueError, match="disturbance_amplitude"):
        env.reset(options={"disturbance_amplitude": -1.0})
    with pytest.raises(ValueError, match="control_dt"):
        make(PLANAR, control_dt=0.0203)
    with pytest.raises(ValueError, match="action_mode"):
        make(PLANAR, action_mode="joints")
    with pytest.raises(ValueError, match="obstacle_radius"):
        make(PLANAR, obstacle_radius=0.3)
    # Fields an argument sets: the message names that argument (it said "pass it directly",
    # and R_so or disturbance passed directly are unknown arguments).
    for env_id, field, argument in (
        (PUMA, "R_so", "the argument obstacle_radius"),
        (PUMA, "obstacle_center", "the argument obstacle_center"),
        (PLANAR, "autoregulation", "the argument autoregulation"),
        (PLANAR, "disturbance", "disturbance_amplitude (a random sinusoidal d_c per episode"),
    ):
        with pytest.raises(ValueError, match=re.escape(f"scenario_overrides: '{field}' is set by {argument}")):
            make(env_id, scenario_overrides={field: None})
    make(PUMA, obstacle_radius=0.3).close()  # what the message says works
    with pytest.raises(ValueError, match="render_mode"):
        PlanarBarCarryEnv(render_mode="ansi")
    with pytest.raises(ValueError, match="outside level 1"):
        make(PUMA, obstacle_center=(0.51, 1.11, 0.35))  # the sphere swallows the start


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"control_dt": 1e30}, r"^control_dt: is too long: 1e\+30 s is more than 10,000,000 supervisor ticks"),
        ({"control_dt": True}, r"^control_dt: must be a finite number > 0, got True"),
        ({"control_dt": "0.02"}, r"^control_dt: must be a finite number > 0, got '0.02'"),
        ({"disturbance_amplitude": "1"}, r"^disturbance_amplitude: must be a finite number >= 0"),
        ({"tracking_weight": np.True_}, r"^tracking_weight: must be a finite number >= 0"),
        ({"initial_error": [5.0, 5.0, 0.0]}, r"^initial_error: \[5.0, 5.0, 0.0\] is not reachable"),
        ({"initial_error": [True, False, True]}, r"^initial_error: must be 3 numbers"),
        (
            {"initial_error": [0.0, 0.0, 4.0]},
            r"^initial_error\[2\]: is an angle error and must lie in \[-pi, pi\], got 4.0$",
        ),
    ],
)
def test_bad_arguments_are_refused_at_construction(kwargs, match):
    """Found by an audit: a huge control_dt overflowed on the first step, bools and numeric strings passed
    as numbers, and an unreachable initial_error was accepted and then failed every reset."""
    with pytest.raises(ConfigurationError, match=match):
        make(PLANAR, **kwargs)


def test_a_bool_seed_is_refused():
    env = make(PLANAR)
    with pytest.raises(ConfigurationError, match=r"^seed: must be None or an integer >= 0, got True"):
        env.reset(seed=True)
    env.reset(seed=np.int64(3))  # NumPy integers are seeds


def test_puma_obstacle_variation_by_argument_and_option():
    env = make(PUMA, obstacle_radius=0.2).unwrapped
    names = env.observation_names
    i = names.index("obstacle_x")
    obs, _ = env.reset()
    np.testing.assert_allclose(obs[i : i + 4], [0.0, 0.95, 0.2, 0.2], rtol=1e-6)
    obs, _ = env.reset(options={"obstacle_center": (0.1, 1.0, 0.1), "obstacle_radius": 0.15})
    np.testing.assert_allclose(obs[i : i + 4], [0.1, 1.0, 0.1, 0.15], rtol=1e-6)
    assert env.scenario.params.obstacle_center == (0.1, 1.0, 0.1) and env.scenario.params.R_so == 0.15
    obs, _ = env.reset()  # options hold for one episode
    np.testing.assert_allclose(obs[i : i + 4], [0.0, 0.95, 0.2, 0.2], rtol=1e-6)


@pytest.mark.parametrize(
    ("env_id", "e0"), [(PLANAR, (0.0, 0.0, 0.0)), (PLANAR, (0.1, -0.1, 0.05)), (PUMA, (0.05, 0, -0.03, 0, 0, 0.1))]
)
def test_initial_error_start_inside_level1(env_id, e0):
    env = make(env_id, initial_error=e0).unwrapped
    obs, info = env.reset()
    np.testing.assert_allclose(info["tracking_error"], e0, atol=1e-8)
    shield = info["shield"]
    assert shield["active"] == () and shield["max_excess"] == 0.0
    assert shield["max_sigma_ineq"] < 0 and shield["max_abs_sigma_eq"] < 1e-8  # rigid bar exact
    np.testing.assert_array_equal(env.engine.qdot, 0.0)  # at rest
    i = env.observation_names.index(f"e_{env.coordinate_names[0]}")
    np.testing.assert_allclose(obs[i : i + env.k], e0, atol=1e-6)
    _, _, _, _, info = env.step(neutral(env))
    assert info["shield"]["max_excess"] == 0.0


def test_initial_error_by_option_and_unreachable():
    env = make(PLANAR)
    _, info = env.reset()
    np.testing.assert_allclose(info["tracking_error"], [-0.1, -0.2, 0.0], atol=1e-4)  # the paper's e(0)
    _, info = env.reset(options={"initial_error": [0.05, 0.05, 0.0]})
    np.testing.assert_allclose(info["tracking_error"], [0.05, 0.05, 0.0], atol=1e-8)
    with pytest.raises(ValueError, match="initial_error"):
        env.reset(options={"initial_error": [0.0, 0.0, 0.3]})  # the bar angle limit is 0.1 rad
    puma = make(PUMA)
    with pytest.raises(ConfigurationError, match=r"^initial_error\[3\]: is an angle error"):
        puma.reset(options={"initial_error": [0.0, 0.0, 0.0, 6.0, 0.0, 0.0]})  # wrapped, it would be -0.28
    _, info = puma.reset(options={"initial_error": [0.0, 0.0, 0.0, 0.05, 0.0, 0.0]})
    np.testing.assert_allclose(info["tracking_error"], [0.0, 0.0, 0.0, 0.05, 0.0, 0.0], atol=1e-8)


def test_disturbance_amplitude_drawn_from_np_random():
    env = make(PLANAR, disturbance_amplitude=2.0).unwrapped
    env.reset(seed=3)
    d1 = env.scenario.params.disturbance
    assert d1.amplitude == (2.0,) * 6
    assert all(0.2 <= f <= 2.0 for f in d1.frequency)
    env.reset(seed=3)
    assert env.scenario.params.disturbance == d1
    env.reset(seed=4)
    assert env.scenario.params.disturbance != d1
    env.reset(options={"disturbance_amplitude": 0.0})
    assert env.scenario.params.disturbance is None


# ------------------------------------------------------------- determinism
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_multistep_determinism_under_seeds(env_id):
    steps = 12
    space = make(env_id).action_space
    space.seed(7)
    actions = [space.sample() for _ in range(steps)]
    runs = []
    for seed in (11, 11, 12):
        env = make(env_id, disturbance_amplitude=5.0)
        first = rollout(env, actions, seed=seed)
        second = rollout(env, actions[:4])  # a reset without a seed continues the generator
        runs.append(first + second)
    assert data_equivalence(runs[0], runs[1], exact=True)
    assert not data_equivalence([r[0] for r in runs[0]], [r[0] for r in runs[2]])
    # Without randomness in use, the seed does not matter.
    a = rollout(make(env_id), actions[:4], seed=1)
    b = rollout(make(env_id), actions[:4], seed=2)
    assert data_equivalence(a, b, exact=True)


# ------------------------------------------------------------------ copies
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_round_trip_continue_identically(env_id, how):
    env = make(env_id, disturbance_amplitude=3.0, render_mode="rgb_array")
    space = env.action_space
    space.seed(0)
    actions = [space.sample() for _ in range(8)]
    env.reset(seed=5)
    for a in actions[:3]:
        env.step(a)
    env.render()  # a live figure must not get in the way
    clone = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    assert clone.unwrapped is not env.unwrapped
    assert clone.spec == env.spec
    a_out = [env.step(a) for a in actions[3:]] + [env.reset()]
    b_out = [clone.step(a) for a in actions[3:]] + [clone.reset()]
    assert data_equivalence(a_out, b_out, exact=True)
    frame = clone.render()
    assert frame.dtype == np.uint8
    # A fresh (never reset) environment copies too.
    fresh = make(env_id)
    copied = copy.deepcopy(fresh)
    assert data_equivalence(fresh.reset(seed=1), copied.reset(seed=1), exact=True)


# ------------------------------------------------------------ reward, cost
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_terms_sum_and_follow_the_formula(env_id):
    env = make(env_id, progress_weight=50.0, tracking_weight=3.0, intervention_weight=2.0, time_weight=0.5)
    u = env.unwrapped
    env.action_space.seed(1)
    _, info = env.reset(seed=0)
    s_prev = info["s"]
    for _ in range(6):
        _, reward, _, _, info = env.step(env.action_space.sample())
        terms = info["reward_terms"]
        assert set(terms) == {"progress", "tracking", "intervention", "time"}
        assert reward == sum(terms.values())
        dt = info["ticks"] * u.engine.sample_time
        e = info["tracking_error"]
        w2 = np.asarray(u.scenario.params.W2)
        assert terms["progress"] == pytest.approx(50.0 * (info["s"] - s_prev) / u.scenario.s_end, rel=1e-9, abs=1e-15)
        assert terms["tracking"] == pytest.approx(-3.0 * float(np.sum(w2 * e * e)) * dt, rel=1e-12)
        assert terms["intervention"] == pytest.approx(-2.0 * info["cost_terms"]["intervention"] * dt, rel=1e-12)
        assert terms["time"] == pytest.approx(-0.5 * dt, rel=1e-12)
        assert info["cost"] == sum(info["cost_terms"].values())
        s_prev = info["s"]


def test_the_intervention_term_is_weighted_by_the_step_length_while_the_shield_acts():
    """The formula test above may never see the shield act in its random steps; here a
    2 rad/s joint-speed limit meets the start, so f_int > 0 on some steps, and the term is
    -intervention_weight * f_int * dt there too (a mutation audit: without the dt it passed)."""
    env = make(
        "tpsm_envs/PlanarBarCarry-v0",
        action_mode="speed",
        control_dt=0.02,
        intervention_weight=2.0,
        scenario_overrides={"qdot_max": 2.0},
    )
    env.reset(seed=0)
    acted = 0
    for _ in range(60):
        _, _, terminated, _, info = env.step(np.ones(1, dtype=np.float32))
        f_int = info["cost_terms"]["intervention"]
        dt = info["ticks"] * env.unwrapped.engine.sample_time
        assert info["reward_terms"]["intervention"] == pytest.approx(-2.0 * f_int * dt, rel=1e-12, abs=1e-15)
        acted += f_int > 0
        assert not terminated
    assert acted > 0


def test_a_safe_stop_inside_the_band_still_costs_a_violation():
    """A stop that latches with every row inside the band (level1_infeasible, max_excess 0:
    a level-1 tolerance no solve can meet) counts as a violation, as the environments'
    "Cost" docstring says of every safe stop (a mutation audit: dropping the stop from the rule passed)."""
    env = make("tpsm_envs/PlanarBarCarry-v0", scenario_overrides={"level1_tolerance": 1e-15})
    env.reset(seed=0)
    env.action_space.seed(0)
    _, _, terminated, _, info = env.step(env.action_space.sample())
    assert terminated and info["shield"]["reason"] == "level1_infeasible"
    assert info["shield"]["max_excess"] == 0.0
    assert info["cost_terms"]["violation"] == 1.0 and info["cost"] >= 1.0


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_reports_the_shield(env_id):
    env = make(env_id)
    _, info = env.reset()
    step_info = env.step(neutral(env))[4]
    keys = {
        "active",
        "margins",
        "active_last",
        "phi",
        "max_excess",
        "intervention",
        "regulated",
        "f_ar",
        "f_ar_min",
        "max_sigma_ineq",
        "max_abs_sigma_eq",
        "abort",
        "reason",
        "stop_rows",
        "amplitude",
    }
    for i in (info, step_info):
        assert set(i["shield"]) == keys
        assert i["shield"]["phi"].shape == (len(env.unwrapped.row_names),)
        assert i["shield"]["abort"] is False and i["shield"]["reason"] == "" and i["shield"]["stop_rows"] == ()
        assert i["shield"]["amplitude"] == 1.0  # the paper's start: eq. (27) as written
    assert {"t", "s", "progress", "tracking_error", "reward_terms", "cost", "cost_terms", "ticks", "is_success"} <= set(
        step_info
    )
    # reset's info has the same keys (a wrapper reading info["cost"] after reset got a KeyError), all zero
    assert set(info) == set(step_info)
    assert set(info["reward_terms"]) == set(step_info["reward_terms"]) == set(REWARD_TERMS)
    assert set(info["cost_terms"]) == set(step_info["cost_terms"]) == set(COST_TERMS)
    assert info["cost"] == 0.0 and info["ticks"] == 0 and not any(info["reward_terms"].values())
    assert not any(info["cost_terms"].values()) and step_info["ticks"] == env.unwrapped.ticks_per_step


def test_tracking_error_is_to_the_path_not_to_the_offset_set_point():
    env = make(PLANAR, action_mode="reference").unwrapped
    env.reset()
    action = np.array([1.0, -1.0, 0.5])
    command, _offset = env._command(action)
    # Record the step's ticks on a snapshot of the engine, then take the step itself.
    state = env.engine.get_state()
    rec = Recorder(env.ticks_per_step, env.n, env.k, env.m)
    env.engine.run(env.ticks_per_step, command, recorder=rec, until_stopped=True)
    env.engine.set_state(state)
    _, _, _, _, info = env.step(action)
    i = rec.size - 1
    sup = env.scenario.supervisor
    v, _ = sup.tracking.coordination(sup.context(rec.q[i], rec.qdot[i], rec.t[i]))
    expected = sup.tracking.error(np.asarray(sup.tracking.path(rec.s[i])), v)  # v_ref(s) - v, no offset
    np.testing.assert_allclose(info["tracking_error"], expected, atol=1e-12)
    assert np.max(np.abs(rec.e[i] - expected)) > 0.04  # the engine's own error is to the offset set point


# --------------------------------------------------------- episode end
def test_termination_on_path_end():
    env = make(PLANAR, scenario_overrides={"s_end": 0.02})
    env.reset()
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(neutral(env))
        if terminated:
            break
    assert terminated and not truncated
    assert info["is_success"] and info["s"] == 0.02 and not info["shield"]["abort"]
    with pytest.raises(gym.error.ResetNeeded, match="terminated"):  # as the PettingZoo env
        env.step(neutral(env))
    env.reset()
    env.step(neutral(env))


def test_episode_state_is_checked_before_the_action():
    """A step before reset or after the end raises ResetNeeded whatever the action, as the
    PettingZoo environment does (a malformed action raised ActionError first; the unwrapped
    env, since gym.make's OrderEnforcing hides the before-reset case)."""
    env = make(PLANAR, scenario_overrides={"s_end": 0.02}).unwrapped
    bad = np.ones(env.action_space.shape[0] + 1)
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        env.step(bad)
    env.reset()
    with pytest.raises(ActionError):
        env.step(bad)
    while not env.step(neutral(env))[2]:
        pass
    with pytest.raises(gym.error.ResetNeeded, match="terminated"):
        env.step(bad)


def test_termination_on_safe_stop():
    # Far too weak to hold level 1 (eq. 20), with eq. (27) as written (no amplitude beyond u1+).
    env = make(PLANAR, scenario_overrides={"u1_plus": 0.05, "max_amplitude": 1.0})
    obs, _ = env.reset()
    for _ in range(200):
        obs, _, terminated, _, info = env.step(neutral(env))
        if terminated:
            break
    assert terminated and not info["is_success"]
    assert info["shield"]["abort"] and info["shield"]["reason"] == "excursion"
    assert info["cost_terms"]["violation"] == 1.0
    assert obs in env.observation_space
    with pytest.raises(gym.error.ResetNeeded):  # no more cost from a stopped episode
        env.step(neutral(env))
    clone = pickle.loads(pickle.dumps(env.unwrapped))
    with pytest.raises(gym.error.ResetNeeded):
        clone.step(neutral(env))


def test_truncation_by_time_limit():
    env = make(PLANAR, max_episode_steps=3)
    env.reset()
    flags = [env.step(neutral(env))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


# ------------------------------------------------------------ vector, safety
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec(env_id):
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync", backend=BACKEND, control_dt=FAST_DT)
    obs, infos = venv.reset(seed=0)
    assert obs.shape == (2, venv.single_observation_space.shape[0]) and obs.dtype == np.float32
    for _ in range(2):
        obs, rewards, _terminated, _truncated, infos = venv.step(venv.action_space.sample())
    assert rewards.shape == (2,) and infos["cost"].shape == (2,)
    assert obs in venv.observation_space
    venv.close()


def test_safety_gymnasium_six_tuple():
    env = SafetyGymnasiumWrapper(make(PUMA))
    env.reset(seed=0)
    out = env.step(env.action_space.sample())
    assert len(out) == 6
    _obs, reward, cost, terminated, truncated, info = out
    assert isinstance(cost, float) and cost == info["cost"]
    assert isinstance(reward, float) and isinstance(terminated, bool) and truncated is False


def test_readme_example_runs():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text().split("## Safe-RL environments", 1)[1]
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    for image in ("docs/images/planar_bar_carry_v0.png", "docs/images/puma_bar_carry_v0.png"):
        assert image in text and (root / image).stat().st_size > 10_000
    code = code.replace("range(150)", "range(3)").replace(
        'render_mode="rgb_array")', f'render_mode="rgb_array", backend="{BACKEND}", control_dt={FAST_DT})'
    )
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["frame"].shape == (480, 640, 3) and scope["frame"].dtype == np.uint8


def test_package_exports():
    assert tpsm_envs.envs.PlanarBarCarryEnv is PlanarBarCarryEnv
    assert tpsm_envs.envs.PumaBarCarryEnv is PumaBarCarryEnv
    with pytest.raises(ConfigurationError, match="backend"):
        PlanarBarCarryEnv(backend="gpu")
