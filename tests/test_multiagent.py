"""The PettingZoo environment ``bar_carry_v0`` and its shared-policy SB3 adapter (issue 5).

Long runs (whole episodes, PettingZoo's API tests over 1000 cycles, random
episodes, PPO) use the compiled engine (``backend="auto"``); the bit-for-bit
comparison with ``simulate()`` uses the reference engine over a prefix.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import pickle
import re
import types
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

import tpsm_envs
from tpsm_envs import scenarios, simulate
from tpsm_envs.envs import ENV_IDS
from tpsm_envs.errors import ActionError, ConfigurationError
from tpsm_envs.kinematics.rotations import matrix_from_rpy, rpy_rate_matrix
from tpsm_envs.multiagent import bar_carry_v0
from tpsm_envs.multiagent.bar_carry_v0 import AGENTS, coordination_offset, end_references

SCENARIOS = ("planar", "puma")
ENV_ID = dict(zip(SCENARIOS, ENV_IDS, strict=True))
#: Sizes of the documented spaces: agent action, agent observation, state.
SIZES = {"planar": (3, 34, 45), "puma": (4, 54, 75)}
FAST_DT = 0.002
#: PUMA settings that bring level 1 into play within a few steps (the sphere right under the bar).
NEAR_PUMA = {"obstacle_center": (0.51, 1.11, 0.03), "obstacle_radius": 0.2, "control_dt": 0.01}
#: The sphere out of the way (level 2 alone decides where the bar goes).
FAR_PUMA = {"obstacle_center": (0.0, 0.95, -2.0), "obstacle_radius": 0.1}

pytestmark = pytest.mark.filterwarnings("ignore:bar_carry_v0. ignoring reset options")


def make(scenario: str, **kwargs) -> bar_carry_v0.BarCarryParallelEnv:
    kwargs.setdefault("backend", "auto")
    return bar_carry_v0.parallel_env(scenario, **kwargs)


def neutral(env) -> dict[str, np.ndarray]:
    return {a: np.concatenate([[1.0], np.zeros(env.action_space(a).shape[0] - 1)]).astype(np.float32) for a in AGENTS}


def single_neutral(env) -> np.ndarray:
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    a[0] = 1.0
    return a


def sample(env) -> dict[str, np.ndarray]:
    return {a: env.action_space(a).sample() for a in env.agents}


def same_state(a, b) -> bool:
    """Exact equality of engine states (dicts, dataclasses, arrays)."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and same_state(dataclasses.asdict(a), dataclasses.asdict(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_state(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


# ------------------------------------------------------- PettingZoo checks
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api_test(scenario):
    parallel_api_test(make(scenario), num_cycles=1000)  # whole episodes at the default agent period


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_aec_api_test(scenario):
    api_test(bar_carry_v0.env(scenario, backend="auto"), num_cycles=1000)
    api_test(bar_carry_v0.raw_env(scenario, backend="auto"), num_cycles=200)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_max_cycles_test(scenario):
    if scenario == "planar":
        max_cycles_test(bar_carry_v0)  # the module's own factories (default scenario)
    else:
        mod = types.SimpleNamespace(
            parallel_env=lambda **kw: bar_carry_v0.parallel_env("puma", **kw),
            env=lambda **kw: bar_carry_v0.env("puma", **kw),
        )
        max_cycles_test(mod)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_seed_tests(scenario):
    kw = {"disturbance_amplitude": 3.0, "control_dt": FAST_DT}
    # PettingZoo < 1.24.2 has no num_cycles argument here (it runs 500), and before 1.28 it
    # stops after the first step (any() of the terminations dict reads its keys), so
    # test_multistep_determinism_under_seeds below is the multi-step check there.
    cycles = {"num_cycles": 200} if "num_cycles" in inspect.signature(parallel_seed_test).parameters else {}
    parallel_seed_test(lambda: make(scenario, **kw), **cycles)
    seed_test(lambda: bar_carry_v0.env(scenario, backend="auto", **kw), num_cycles=100)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_state_and_render_tests(scenario):
    state_test(bar_carry_v0.env(scenario), make(scenario), num_cycles=200)
    render_test(lambda render_mode=None: bar_carry_v0.env(scenario, render_mode=render_mode, width=160, height=120))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_multistep_determinism_under_seeds(scenario):
    """Same seed: identical observations, rewards, terminations and infos over 300 steps."""
    space = make(scenario).action_space(AGENTS[0])
    space.seed(3)
    actions = [{a: space.sample() for a in AGENTS} for _ in range(300)]

    def run(seed, more_steps=20):
        env = make(scenario, disturbance_amplitude=5.0, max_cycles=10_000)
        out = [env.reset(seed=seed)]
        for joint in actions:
            out.append(env.step(joint))
            out.append(env.state())
            if not env.agents:
                break
        out.append(env.reset())  # without a seed the generator continues
        for joint in actions[:more_steps]:
            out.append(env.step(joint))
        return out

    a, b, c = run(11), run(11), run(12)
    assert len(a) > 500
    assert data_equivalence(a, b, exact=True)
    assert not data_equivalence(a, c)


# ------------------------------------------------------------- API details
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_factories_metadata_agents_and_spaces(scenario):
    par = make(scenario)
    assert par.metadata["name"] == "bar_carry_v0" and par.metadata["is_parallelizable"]
    assert par.metadata["render_modes"] == ["human", "rgb_array"]
    assert par.metadata["render_fps"] == pytest.approx(50.0)
    assert par.possible_agents == ["robot_0", "robot_1"] and par.agents == []
    par.reset()
    assert par.agents == par.possible_agents and par.agents is not par.possible_agents
    n_act, n_obs, n_state = SIZES[scenario]
    for agent in AGENTS:
        act, obs = par.action_space(agent), par.observation_space(agent)
        assert act is par.action_space(agent) and obs is par.observation_space(agent)  # memoised
        assert act.shape == (n_act,) and act.dtype == np.float32
        assert np.all(act.low == -1) and np.all(act.high == 1)
        assert obs.shape == (n_obs,) and obs.dtype == np.float32
        assert np.all(np.isfinite(obs.low)) and np.all(np.isfinite(obs.high)) and np.all(obs.low < obs.high)
        assert len(par.observation_names(agent)) == n_obs
        assert par.observation_spaces[agent] is obs and par.action_spaces[agent] is act  # ParallelEnv's dicts
    assert list(par.observation_spaces) == list(par.action_spaces) == list(AGENTS)
    assert par.state_space.shape == (n_state,) and par.state_space.dtype == np.float32
    assert np.all(np.isfinite(par.state_space.low)) and len(par.state_names) == n_state
    assert par.state() in par.state_space
    with pytest.raises(ValueError, match="robot_2"):
        par.observation_space("robot_2")
    aec = bar_carry_v0.env(scenario, backend="auto")
    assert aec.metadata["name"] == "bar_carry_v0" and aec.unwrapped.scenario_name == scenario
    assert isinstance(bar_carry_v0.raw_env(scenario).unwrapped, bar_carry_v0.BarCarryParallelEnv)


def test_an_env_whose_spaces_were_queried_is_collected():
    """The spaces are per-instance attributes: a method cache (functools.lru_cache)
    would hold every env whose spaces were ever asked for, and memory would grow
    with each env a sweep creates."""
    import gc
    import weakref

    par = make("planar")
    par.reset(seed=0)
    par.step({agent: par.action_space(agent).sample() for agent in par.agents})
    par.observation_space("robot_0")
    par.close()
    ref = weakref.ref(par)
    del par
    gc.collect()
    assert ref() is None


def test_bad_arguments_raise():
    with pytest.raises(ConfigurationError, match="scenario"):
        bar_carry_v0.parallel_env("tower")
    with pytest.raises(ConfigurationError, match="speed_rule"):
        bar_carry_v0.parallel_env(speed_rule="max")
    with pytest.raises(ConfigurationError, match="max_cycles"):
        bar_carry_v0.parallel_env(max_cycles=0)
    with pytest.raises(ConfigurationError, match="action_mode"):
        bar_carry_v0.parallel_env(action_mode="speed")
    with pytest.raises(ConfigurationError, match="own_tracking_weight"):
        bar_carry_v0.parallel_env(own_tracking_weight=-1.0)
    with pytest.raises(ConfigurationError, match="obstacle_center"):
        bar_carry_v0.parallel_env("planar", obstacle_center=(0, 0, 0))  # a PUMA argument
    # the known arguments listed are this environment's, not the single-agent one's (action_mode is fixed here)
    with pytest.raises(ConfigurationError, match=r"^foo: unknown argument of bar_carry_v0; known: \[") as err:
        bar_carry_v0.parallel_env("puma", foo=1)
    listed = set(str(err.value).split("known: ")[1].strip("[]").replace("'", "").split(", "))
    assert {"max_cycles", "speed_rule", "obstacle_center", "control_dt", "scenario_overrides"} <= listed
    assert not listed & {"action_mode", "max_offset_angle", "self", "kwargs", "variation"}


def test_reset_options_vary_the_episode_and_unknown_keys_warn():
    env = make("puma")
    env.reset(options={"obstacle_center": (0.1, 0.9, 0.3)})
    np.testing.assert_allclose(env.state()[-10:-7], [0.1, 0.9, 0.3])  # obstacle centre entries of the state
    with pytest.warns(UserWarning, match="ignoring reset options"):
        env.reset(options={"colour": "red"})
    with pytest.raises(ValueError, match="initial_error"):
        env.reset(options={"initial_error": [0.0]})


def test_the_documented_filter_makes_an_unknown_reset_option_an_error():
    """docs/multiagent.md's remedy for a typo in a reset option (a review: it ran an
    undisturbed episode with a warning only)."""
    text = (Path(__file__).parents[1] / "docs" / "multiagent.md").read_text()
    (snippet,) = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "filterwarnings" in b]
    env = make("planar")
    with warnings.catch_warnings():
        exec(compile(snippet, "docs/multiagent.md", "exec"), {})
        with pytest.raises(UserWarning, match=r"ignoring reset options \['disturbance_amplitud'\]"):
            env.reset(seed=0, options={"disturbance_amplitud": 1.0})
        env.reset(seed=0, options={"disturbance_amplitude": 0.5})  # a known option still works


# ------------------------------------------- neutral = the paper's controller
@pytest.mark.parametrize(("scenario", "steps"), [("planar", 60), ("puma", 10)])
def test_neutral_joint_action_is_simulate_bit_for_bit(scenario, steps):
    """Reference engine: the neutral joint action runs the ticks of ``simulate()``, exactly."""
    sc = scenarios.make(scenario)
    env = make(scenario, backend="reference")
    ticks = env.single_agent_env.ticks_per_step
    tr = simulate(sc, duration=(steps * ticks + 1) * sc.sample_time, engine="reference")
    env.reset()
    for i in range(steps):
        _, _, _, _, infos = env.step(neutral(env))
        last = (i + 1) * ticks - 1
        for info in infos.values():
            assert info["s"] == tr.s[last] and info["shield"]["f_ar"] == tr.f_ar[last]
            np.testing.assert_array_equal(info["shield"]["phi"][: tr.phi.shape[1]], tr.phi[last])
            assert np.all(info["shield"]["phi"][tr.phi.shape[1] :] < 0)  # the env's joint-speed rows never engage
            np.testing.assert_array_equal(info["tracking_error"], tr.e[last])
    np.testing.assert_array_equal(env.single_agent_env.engine.q, tr.q[steps * ticks])
    np.testing.assert_array_equal(env.single_agent_env.engine.qdot, tr.qdot[steps * ticks])


@pytest.mark.parametrize(("scenario", "t_end"), [("planar", 6.21), ("puma", 10.0)])
def test_neutral_joint_action_is_the_single_agent_env_and_the_paper(scenario, t_end):
    """Whole episode: step by step identical to the single-agent env's neutral action; the paper's metrics."""
    env = make(scenario)
    single = gym.make(ENV_ID[scenario], backend="auto").unwrapped
    _, infos = env.reset(seed=0)
    obs, info = single.reset(seed=0)
    n_single = obs.size
    assert np.array_equal(env.state()[:n_single], obs)
    assert data_equivalence(infos["robot_0"]["shield"], info["shield"], exact=True)
    total_cost = 0.0
    steps = 0
    while env.agents:
        _, rewards, terms, truncs, infos = env.step(neutral(env))
        obs, reward, terminated, _, info = single.step(single_neutral(single))
        steps += 1
        assert np.array_equal(env.state()[:n_single], obs)
        for agent in AGENTS:
            mine = infos[agent]
            assert mine["reward_terms"]["team"] == reward
            assert rewards[agent] == reward + mine["reward_terms"]["own"]
            assert data_equivalence(mine["team_reward_terms"], info["reward_terms"], exact=True)
            for key in ("shield", "cost", "cost_terms", "tracking_error", "t", "s", "ticks", "is_success"):
                assert data_equivalence(mine[key], info[key], exact=True), key
            assert terms[agent] == terminated and not truncs[agent]
            assert mine["shield"]["max_excess"] == 0.0
        assert same_state(env.single_agent_env.engine.get_state(), single.engine.get_state())
        total_cost += infos["robot_0"]["cost"]
    assert terminated and info["is_success"] and not info["shield"]["abort"]
    assert env.agents == [] and all(terms.values())
    assert info["t"] == pytest.approx(t_end, abs=0.05)  # Sections 7.4, 8.4: the path at full speed
    assert steps > 300 and total_cost > 0  # the path pushes into level 1: the shield intervenes


# --------------------------------------------------------------- the map
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_coordination_offset_is_the_bar_through_the_moved_ends(scenario):
    rng = np.random.default_rng(0)
    env = make(scenario)
    length = env.single_agent_env.scenario.params.L_bar
    path = env.single_agent_env.scenario.supervisor.tracking.path
    d = 2 if scenario == "planar" else 3
    for s in (0.0, 1.3):
        v_ref = np.asarray(path(s), dtype=float)
        ends_ref = end_references(scenario, v_ref, length)
        assert np.linalg.norm(ends_ref[1] - ends_ref[0]) == pytest.approx(length)
        np.testing.assert_allclose(ends_ref.mean(axis=0), v_ref[:d])
        # The same offset at both ends: a translation, the angles exactly unchanged.
        same = rng.uniform(-0.1, 0.1, d)
        off = coordination_offset(scenario, v_ref, same, same, length)
        np.testing.assert_allclose(off[:d], same, rtol=0, atol=1e-17)
        assert np.all(off[d:] == 0.0)
        for _ in range(5):
            d0, d1 = rng.uniform(-0.1, 0.1, (2, d))
            off = coordination_offset(scenario, v_ref, d0, d1, length)
            target = v_ref + off
            np.testing.assert_allclose(target[:d], v_ref[:d] + (d0 + d1) / 2, atol=1e-15)
            moved = (ends_ref[1] + d1) - (ends_ref[0] + d0)
            if scenario == "planar":
                direction = np.array([np.cos(target[2]), np.sin(target[2])])
            else:
                rot_ref, rot = matrix_from_rpy(v_ref[3:]), matrix_from_rpy(target[3:])
                direction = rot[:, 2]
                # The smallest rotation: its axis is normal to the reference bar (no roll about the bar).
                turn = rot @ rot_ref.T
                axis = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
                assert abs(axis @ rot_ref[:, 2]) < 1e-12
            np.testing.assert_allclose(direction, moved / np.linalg.norm(moved), atol=1e-12)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_coordination_offset_linearisation(scenario):
    """Small offsets: angle offset = n . Delta / L (planar), E^-1 (w x Delta) / L (PUMA), to second order."""
    env = make(scenario)
    length = env.single_agent_env.scenario.params.L_bar
    v_ref = np.asarray(env.single_agent_env.scenario.supervisor.tracking.path(0.5), dtype=float)
    rng = np.random.default_rng(1)
    d = 2 if scenario == "planar" else 3
    for eps in (1e-3, 1e-4):
        d0, d1 = eps * rng.standard_normal((2, d))
        diff = d1 - d0
        off = coordination_offset(scenario, v_ref, d0, d1, length)[d:]
        if scenario == "planar":
            th = v_ref[2]
            linear = np.array([(-np.sin(th) * diff[0] + np.cos(th) * diff[1]) / length])
        else:
            w = matrix_from_rpy(v_ref[3:])[:, 2]
            linear = np.linalg.solve(rpy_rate_matrix(v_ref[3:]), np.cross(w, diff) / length)
        assert np.max(np.abs(off - linear)) < 10 * (eps / length) ** 2


def test_speed_votes_combine_by_the_rule():
    for rule, expected in (("min", 0.25), ("mean", 0.5)):
        env = make("planar", speed_rule=rule, control_dt=FAST_DT)
        single = gym.make(ENV_ID["planar"], control_dt=FAST_DT, backend="auto").unwrapped
        env.reset()
        single.reset()
        joint = {"robot_0": np.array([-0.5, 0.0, 0.0]), "robot_1": np.array([0.5, 0.0, 0.0])}
        for _ in range(10):
            _, _, _, _, infos = env.step(joint)
            _, _, _, _, info = single.step(np.array([2 * expected - 1, 0.0, 0.0, 0.0]))  # that speed, one agent
            assert infos["robot_0"]["command"]["speed"] == expected == infos["robot_1"]["command"]["speed"]
            assert infos["robot_0"]["s"] == info["s"] and info["s"] > 0
    env = make("planar", control_dt=FAST_DT)
    env.reset()
    for _ in range(5):  # one robot votes to stop: the bar stays at the start of the path
        _, _, _, _, infos = env.step({"robot_0": np.array([1.0, 0.0, 0.0]), "robot_1": np.array([-1.0, 0.0, 0.0])})
    assert infos["robot_0"]["s"] == 0.0


def test_end_offsets_move_the_bar_they_hold():
    """PUMA away from the sphere: holding offsets, the bar settles on the set point they define."""
    env = make("puma", **FAR_PUMA)
    env.reset()
    joint = {"robot_0": np.array([-1.0, 0.5, 0.0, 0.0]), "robot_1": np.array([-1.0, 0.5, 0.0, -0.5])}
    for _ in range(220):  # speed 0: the path stays at s = 0 (the angles settle in ~4 s, W_2 weighs them 0.1)
        _, _, _, _, infos = env.step(joint)
    info = infos["robot_0"]
    offset = info["command"]["offset"]
    np.testing.assert_allclose(offset[:3], [0.05, 0.0, -0.025], atol=1e-15)
    assert np.max(np.abs(offset[3:])) > 0.05  # robot_1 lowered its end: the bar tilts
    np.testing.assert_allclose(info["tracking_error"], -offset, atol=1e-3)  # the error to the path is -offset
    for i, agent in enumerate(AGENTS):
        np.testing.assert_allclose(infos[agent]["end_offset"], 0.1 * joint[agent][1:], atol=1e-15)
        # Each end sits near its moved reference (the bar is rigid: up to the stretch component).
        np.testing.assert_allclose(infos[agent]["end_error"], -infos[agent]["end_offset"], atol=3e-3)
    assert i == 1 and info["shield"]["max_excess"] == 0.0


# ------------------------------------------------ observations, state, rewards
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_observations_are_own_joints_plus_shared_entries_of_the_state(scenario):
    env = make(scenario, control_dt=FAST_DT)
    single = env.single_agent_env
    observations, infos = env.reset(seed=0)
    n = single.n
    for _ in range(3):
        state = env.state()
        assert state.dtype == np.float32 and state in env.state_space
        names = env.state_names
        assert names[: len(single.observation_names)] == single.observation_names
        for i, agent in enumerate(AGENTS):
            obs = observations[agent]
            assert obs.dtype == np.float32 and obs in env.observation_space(agent)
            own = [f"q{j + 1}" for j in range(i * n // 2, (i + 1) * n // 2)]
            onames = env.observation_names(agent)
            assert [nm[4:-1] for nm in onames[: n // 2]] == own  # sin(q_j) of its own joints
            for k, nm in enumerate(onames):
                src = names.index(f"{agent}.{nm}" if nm.startswith("e_end_") else nm)
                assert obs[k] == state[src]
            d = len(infos[agent]["end_error"])
            assert onames[3 * (n // 2) + d :] == single.observation_names[3 * n :]  # the shared entries
            np.testing.assert_array_equal(
                obs[3 * (n // 2) : 3 * (n // 2) + d], np.clip(infos[agent]["end_error"], -1, 1).astype(np.float32)
            )
        observations, _, _, _, infos = env.step(sample(env))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_rewards_are_team_plus_own_share(scenario):
    env = make(scenario, control_dt=FAST_DT, own_tracking_weight=3.0, tracking_weight=2.0)
    single = env.single_agent_env
    length = single.scenario.params.L_bar
    path = single.scenario.supervisor.tracking.path
    for a in AGENTS:
        env.action_space(a).seed(5)
    env.reset()
    for _ in range(8):
        _, rewards, _, _, infos = env.step(sample(env))
        info = infos["robot_0"]
        v_ref = np.asarray(path(info["s"]), dtype=float)
        v = v_ref - info["tracking_error"]
        geo = single.scenario.geometry(single.engine.q)
        teams = {infos[a]["reward_terms"]["team"] for a in AGENTS}
        assert len(teams) == 1
        team = teams.pop()
        assert team == sum(info["team_reward_terms"].values())
        dt = info["ticks"] * single.engine.sample_time
        for i, agent in enumerate(AGENTS):
            terms = infos[agent]["reward_terms"]
            assert set(terms) == {"team", "own"} and rewards[agent] == terms["team"] + terms["own"]
            sign = 1.0 if i == 1 else -1.0  # robot_1 holds the end at +L/2 along the bar
            if scenario == "planar":
                ends = [m[:2] + sign * length / 2 * np.array([np.cos(m[2]), np.sin(m[2])]) for m in (v_ref, v)]
            else:
                ends = [m[:3] + sign * length / 2 * matrix_from_rpy(m[3:])[:, 2] for m in (v_ref, v)]
            err = ends[0] - ends[1]
            np.testing.assert_allclose(infos[agent]["end_error"], err, atol=1e-12)
            assert terms["own"] == pytest.approx(-3.0 * float(err @ err) * dt, rel=1e-9)
            # p_i is the agent's tool, up to the rigid bar's band.
            tool = geo[agent][-1][: len(err)]
            np.testing.assert_allclose(ends[1], tool, atol=3e-3)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_infos_per_agent_cost_and_shield(scenario):
    env = make(scenario, control_dt=FAST_DT)
    _, reset_infos = env.reset()
    assert set(reset_infos) == set(AGENTS)
    _, _, _, _, infos = env.step(sample(env))
    a, b = infos["robot_0"], infos["robot_1"]
    keys = {"t", "s", "progress", "tracking_error", "cost", "cost_terms", "shield", "ticks", "is_success"}
    keys |= {"reward_terms", "team_reward_terms", "end_error", "end_offset", "command"}
    assert set(a) == set(b) == keys
    for r in reset_infos.values():  # reset's infos have the step's keys, nothing run yet
        assert set(r) == keys and set(r["reward_terms"]) == {"team", "own"} and r["cost"] == 0.0 == r["ticks"]
        assert set(r["team_reward_terms"]) == set(a["team_reward_terms"]) and not any(r["team_reward_terms"].values())
        assert r["command"]["speed"] == 1.0 and not np.any(r["command"]["offset"]) and not np.any(r["end_offset"])
        assert r["end_offset"].shape == a["end_offset"].shape
        assert r["command"]["offset"].shape == a["command"]["offset"].shape
    assert a["cost"] == b["cost"] == sum(a["cost_terms"].values())
    assert data_equivalence(a["shield"], b["shield"], exact=True)
    assert a["shield"] is not b["shield"] and a["shield"]["phi"] is not b["shield"]["phi"]  # each agent's own dict
    assert set(a["shield"]) == {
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


def test_terminations_and_truncations_end_all_agents_together():
    env = make("planar", control_dt=FAST_DT, max_cycles=3)
    env.reset()
    for i in range(3):
        _, _, terms, truncs, _ = env.step(neutral(env))
        assert set(terms) == set(truncs) == set(AGENTS)
        assert not any(terms.values()) and all(truncs.values()) == (i == 2)
    assert env.agents == []
    with pytest.raises(gym.error.ResetNeeded):
        env.step({})
    env = make("puma", scenario_overrides={"s_end": 0.05})  # the path ends after a few steps
    env.reset()
    while env.agents:
        _, _, terms, truncs, infos = env.step(neutral(env))
    assert all(terms.values()) and not any(truncs.values()) and all(i["is_success"] for i in infos.values())


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ({"robot_0": [1.0, 0.0, 0.0]}, "no action for agent 'robot_1'"),
        (
            {"robot_0": [1.0, 0.0, 0.0], "robot_1": [1.0, 0.0, 0.0], "robot_2": [0.0, 0.0, 0.0]},
            "unknown agent 'robot_2'",
        ),
        ({"robot_0": [1.0, 0.0, 0.0], "robot1": [1.0, 0.0, 0.0]}, "unknown agent 'robot1'"),
        ({"robot_0": [1.0, np.nan, 0.0], "robot_1": [1.0, 0.0, 0.0]}, "agent 'robot_0' must be finite"),
        ({"robot_0": [1.0, 0.0, 0.0], "robot_1": [1.0, 0.0, np.inf]}, "agent 'robot_1' must be finite"),
        ({"robot_0": [1.0, 0.0, 0.0], "robot_1": [1.0, 0.0, 0.0, 0.0]}, r"agent 'robot_1' must have shape \(3,\)"),
        ({"robot_0": [[1.0, 0.0, 0.0]], "robot_1": [1.0, 0.0, 0.0]}, r"agent 'robot_0' must have shape \(3,\)"),
        ({"robot_0": ["1", "0", "0"], "robot_1": [1.0, 0.0, 0.0]}, "agent 'robot_0' must be numeric"),
        ({"robot_0": None, "robot_1": [1.0, 0.0, 0.0]}, "agent 'robot_0' must be numeric"),
        ([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], "must be a dict"),
    ],
)
def test_bad_joint_actions_raise_value_errors_naming_the_agent_and_leave_state(bad, match):
    env = make("planar", control_dt=FAST_DT)
    env.reset()
    env.step(neutral(env))
    before = env.single_agent_env.engine.get_state()
    state = env.state()
    with pytest.raises(ValueError, match=match) as info:
        env.step(bad)
    assert isinstance(info.value, ActionError)
    assert same_state(before, env.single_agent_env.engine.get_state()) and np.array_equal(state, env.state())
    ref = make("planar", control_dt=FAST_DT)
    ref.reset()
    ref.step(neutral(ref))
    assert data_equivalence(env.step(neutral(env)), ref.step(neutral(ref)), exact=True)


def test_aec_form_checks_each_action_when_given():
    aec = bar_carry_v0.env("planar", backend="auto", control_dt=FAST_DT)
    aec.reset()
    assert aec.agent_selection == "robot_0"
    with pytest.raises(ActionError, match="agent 'robot_0' must be finite"):
        aec.step(np.array([1.0, np.nan, 0.0], dtype=np.float32))
    assert aec.agent_selection == "robot_0"  # still its turn
    with pytest.raises(ActionError, match=r"agent 'robot_0' must have shape \(3,\)"):
        aec.step(np.zeros(4, dtype=np.float32))
    aec.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    assert aec.agent_selection == "robot_1"


def test_aec_form_step_before_reset_or_after_the_end_says_reset():
    """It raised AttributeError before reset and a bare KeyError after the episode (the parallel form: ResetNeeded)."""
    aec = bar_carry_v0.env("planar", backend="auto", control_dt=FAST_DT, max_cycles=2)
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        aec.step(np.zeros(3, dtype=np.float32))
    aec.reset(seed=0)
    for agent in aec.agent_iter():
        _, _, terminated, truncated, _ = aec.last()
        aec.step(None if terminated or truncated else np.ones(3, dtype=np.float32))
    assert aec.agents == []
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        aec.step(np.zeros(3, dtype=np.float32))
    aec.reset(seed=0)  # and it goes on
    aec.step(np.ones(3, dtype=np.float32))
    assert aec.agent_selection == "robot_1"


def test_float64_int_and_out_of_range_actions_are_accepted_and_clipped():
    envs = [make("planar", control_dt=FAST_DT) for _ in range(2)]
    for e in envs:
        e.reset()
    a = envs[0].step({"robot_0": np.array([7.0, -3.0, 0.5]), "robot_1": np.array([1, -1, 0])})
    b = envs[1].step({"robot_0": np.array([1, -1, 0.5], np.float32), "robot_1": np.array([1.0, -1.0, 0.0])})
    assert data_equivalence(a, b, exact=True)


# ---------------------------------------------------------- the shield
def _random_episodes(env, episodes: int, steps: int, seed: int) -> list[dict]:
    for agent in AGENTS:
        env.action_space(agent).seed(seed + AGENTS.index(agent))
    infos_all = []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        for _ in range(steps):
            observations, rewards, _, _, infos = env.step(sample(env))
            for agent in AGENTS:
                assert observations[agent] in env.observation_space(agent) and np.isfinite(rewards[agent])
            infos_all.append(infos)
            if not env.agents:
                break
    return infos_all


def _assert_within_band(infos_all: list[dict]) -> None:
    for infos in infos_all:
        for info in infos.values():
            sh = info["shield"]
            assert sh["max_excess"] == 0.0, sh
            assert not sh["abort"], sh["reason"]
            assert info["cost_terms"]["violation"] == 0.0
    assert any(i["robot_0"]["cost"] > 0 for i in infos_all)  # the shield was exercised, not idle


def test_random_joint_actions_never_leave_the_band_puma():
    env = make("puma", max_offset_position=0.2, **NEAR_PUMA)
    _assert_within_band(_random_episodes(env, episodes=4, steps=150, seed=1))


def test_random_joint_actions_never_leave_the_band_planar():
    env = make("planar")
    _assert_within_band(_random_episodes(env, episodes=3, steps=400, seed=2))


# ------------------------------------------------------ render and copies
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_render_rgb_array_is_the_single_agent_frame(scenario):
    env = make(scenario, render_mode="rgb_array", width=160, height=120, control_dt=FAST_DT)
    single = gym.make(
        ENV_ID[scenario], render_mode="rgb_array", width=160, height=120, control_dt=FAST_DT, backend="auto"
    ).unwrapped
    env.reset()
    single.reset()
    for _ in range(3):
        env.step(neutral(env))
        single.step(single_neutral(single))
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, single.render())
    env.close()
    single.close()


@pytest.mark.filterwarnings("error::UserWarning:tpsm_envs.*")
def test_render_human_headless():
    env = make("planar", render_mode="human", width=160, height=120, control_dt=FAST_DT)
    env.reset()
    env.step(sample(env))
    assert env.render() is None
    env.close()


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_continue_identically(how):
    env = make("puma", disturbance_amplitude=3.0, control_dt=FAST_DT)
    space = env.action_space("robot_0")
    space.seed(0)
    actions = [{a: space.sample() for a in AGENTS} for _ in range(6)]
    env.reset(seed=4)
    for joint in actions[:3]:
        env.step(joint)
    twin = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    assert twin.agents == env.agents and np.array_equal(twin.state(), env.state())
    for joint in actions[3:]:
        assert data_equivalence(env.step(joint), twin.step(joint), exact=True)


# ---------------------------------------------------- docs: the manual
def test_module_docstring_is_the_manual():
    doc = bar_carry_v0.__doc__
    for section in (
        "## Description",
        "## Agents",
        "## Action Spaces",
        "## Observation Spaces",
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
    planar, puma = doc.split("## Observation Spaces", 1)[1].split("## Rewards", 1)[0].split("PUMA (``q_own")
    for scenario, table in (("planar", planar), ("puma", puma)):
        n_act, n_obs, n_state = SIZES[scenario]
        env = make(scenario)
        rows = re.findall(r"^\| (\d+)(?:-(\d+))? ", table, flags=re.M)
        assert int(rows[0][0]) == 0 and int(rows[-1][1] or rows[-1][0]) == n_obs - 1
        assert env.observation_space("robot_0").shape == (n_obs,) and env.state_space.shape == (n_state,)
        assert env.action_space("robot_0").shape == (n_act,)
        assert f"{n_state} ({'PUMA' if scenario == 'puma' else 'planar'})" in doc
    assert "``Box(-1, 1, (1 + d,), float32)`` with ``d = 2`` (planar) or ``3``" in doc
    args = set(re.findall(r"^\| `(\w+)`", doc, flags=re.M))
    params = set(inspect.signature(bar_carry_v0.BarCarryParallelEnv).parameters) - {"kwargs"}
    assert params <= args


def test_docs_example_runs():
    text = (Path(__file__).parents[1] / "docs" / "multiagent.md").read_text()
    code = text.split("```python", 1)[1].split("```", 1)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(code, "docs/multiagent.md", "exec"), {})


def test_docs_render_example_runs():
    """docs/multiagent.md's render snippet (a rendering review: the page had none)."""
    text = (Path(__file__).parents[1] / "docs" / "multiagent.md").read_text()
    code = next(block for block in text.split("```python")[1:] if "render()" in block).split("```", 1)[0]
    scope: dict = {"bar_carry_v0": bar_carry_v0}
    exec(compile(code, "docs/multiagent.md", "exec"), scope)
    assert scope["frame"].shape == (240, 320, 3) and scope["frame"].dtype == np.uint8
    assert scope["env"].metadata["render_fps"] == pytest.approx(50.0)
    scope["env"].close()


# -------------------------------------------- the shared-policy SB3 adapter
def test_shared_policy_vec_env_layout_ids_and_autoreset():
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    from stable_baselines3.common.vec_env import VecCheckNan, VecEnv, VecMonitor

    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    envs = [make("planar", control_dt=FAST_DT, max_cycles=4) for _ in range(2)]
    twin = make("planar", control_dt=FAST_DT, max_cycles=4)
    venv = SharedPolicyVecEnv(envs)
    assert isinstance(venv, VecEnv) and venv.num_envs == 4
    assert venv.observation_space.shape == (34 + 2,) and venv.action_space == envs[0].action_space("robot_0")
    venv.seed(7)
    obs = venv.reset()
    twin_obs, _ = twin.reset(seed=7)
    assert obs.shape == (4, 36) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:, -2:], np.tile(np.eye(2), (2, 1)))  # sub-env j = agent j % 2 of copy j // 2
    for i, agent in enumerate(AGENTS):
        np.testing.assert_array_equal(obs[i, :-2], twin_obs[agent])
    rng = np.random.default_rng(0)
    for step in range(4):
        actions = rng.uniform(-1, 1, (4, 3)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        twin_obs, twin_rewards, _, _, twin_infos = twin.step({a: actions[i] for i, a in enumerate(AGENTS)})
        for i, agent in enumerate(AGENTS):  # copy 0 is the twin, agent by agent
            assert rewards[i] == np.float32(twin_rewards[agent]) and infos[i]["cost"] == twin_infos[agent]["cost"]
        assert np.all(dones == (step == 3))
    for j in range(4):
        assert infos[j]["TimeLimit.truncated"] and infos[j]["terminal_observation"].shape == (36,)
        np.testing.assert_array_equal(infos[j]["terminal_observation"][-2:], np.eye(2)[j % 2])
    assert np.all(obs[:, 11] == 0.0)  # reset after the end: s / s_end (entry 11) back to 0
    assert venv.get_attr("scenario_name") == ["planar"] * 4
    assert len(venv.env_method("state", indices=[0, 3])) == 2 and venv.env_is_wrapped(gym.Wrapper) == [False] * 4
    wrapped = VecMonitor(VecCheckNan(venv, raise_exception=True))
    wrapped.reset()
    for _ in range(5):
        wrapped.step(rng.uniform(-1, 1, (4, 3)).astype(np.float32))
    venv.close()
    with pytest.raises(ConfigurationError):
        SharedPolicyVecEnv([])


def test_shared_policy_vec_env_videos_play_in_real_time(tmp_path):
    """A rendering review: SB3's VecEnv keeps only render_modes in its metadata, so
    VecVideoRecorder wrote 30 fps videos of the 50 Hz environment (0.6x real time)."""
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    kwargs = {"render_mode": "rgb_array", "width": 160, "height": 120}
    for dt, fps in ((0.02, 50.0), (0.04, 25.0)):
        venv = SharedPolicyVecEnv([make("planar", control_dt=dt, **kwargs) for _ in range(2)])
        assert venv.metadata["render_fps"] == pytest.approx(fps) and "rgb_array" in venv.metadata["render_modes"]
        recorder = VecVideoRecorder(venv, str(tmp_path), record_video_trigger=lambda step: False, video_length=2)
        assert recorder.frames_per_sec == pytest.approx(fps)
        recorder.close()


def test_shared_policy_vec_env_names_what_it_cannot_take():
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv

    with pytest.raises(ConfigurationError, match=r"^envs: .*got AgentActionChecker: use parallel_env instead of env$"):
        SharedPolicyVecEnv(bar_carry_v0.env("planar"))
    with pytest.raises(ConfigurationError, match=r"^envs: copy 1 is an AEC environment .*use parallel_env"):
        SharedPolicyVecEnv([make("planar"), bar_carry_v0.env("planar")])
    with pytest.raises(ConfigurationError, match=r"^envs: must be a PettingZoo ParallelEnv .* got int$"):
        SharedPolicyVecEnv(3)
    one = make("planar")  # [env] * 2 stepped one simulation twice a step (a review)
    with pytest.raises(ConfigurationError, match=r"^envs: copies 0 and 2 are the same object: make each copy"):
        SharedPolicyVecEnv([one, make("planar"), one])
    with pytest.raises(ConfigurationError) as err:
        SharedPolicyVecEnv([make("planar"), make("puma")])
    assert str(err.value) == (
        "envs: agent 'robot_0' of copy 1 has other spaces than agent 'robot_0' of copy 0 "
        "(observation shape (54,) vs (34,), action shape (4,) vs (3,)): a shared policy needs one"
    )


def test_shared_policy_ppo_learns_and_drives_both_robots(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))  # SB3 makes its logger a folder; not /tmp/SB3-*
    from stable_baselines3 import PPO

    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv, joint_action

    venv = SharedPolicyVecEnv([make("puma", max_cycles=50) for _ in range(2)])
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    env = make("puma", max_cycles=50)
    observations, _ = env.reset(seed=0)
    actions = joint_action(model, observations, env.possible_agents)
    assert set(actions) == set(AGENTS) and all(actions[a] in env.action_space(a) for a in AGENTS)
    env.step(actions)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--episodes", "0"], "--episodes: must be >= 1, got 0"),
        (["--timesteps", "-5"], "--timesteps: must be >= 1, got -5"),
        (["--seed", "-1"], "--seed: must be >= 0, got -1"),
        (["--n-envs", "two"], "--n-envs: must be an integer, got 'two'"),
    ],
)
def test_train_multiagent_refuses_bad_counts_before_anything(args, message, capsys):
    from baselines import train_multiagent

    with pytest.raises(SystemExit) as exc:
        train_multiagent.main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_train_multiagent_version(capsys):
    from baselines import train_multiagent

    with pytest.raises(SystemExit) as exc:
        train_multiagent.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"train_multiagent {tpsm_envs.__version__}"


def test_train_multiagent_script(tmp_path, capsys, monkeypatch):
    pytest.importorskip("stable_baselines3")  # the [rl] extra
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))  # where SB3's default logger would go
    from stable_baselines3.common.logger import CSVOutputFormat

    from baselines import train_multiagent

    closed = []
    original_close = CSVOutputFormat.close
    monkeypatch.setattr(CSVOutputFormat, "close", lambda self: closed.append(self) or original_close(self))
    out = tmp_path / "run"
    argv = ["--scenario", "puma", "--timesteps", "300", "--n-steps", "64", "--max-cycles", "30", "--episodes", "1"]
    assert train_multiagent.main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    # PPO trains whole rollouts (64 steps x 4 sub-envs): 512 steps, and the summary says so
    # (it printed the 300 asked for; a fresh-install review found it).
    assert "bar_carry_v0 puma: 512 PPO steps (asked 300; whole rollouts of 64 x 4) in" in text
    assert "ppo (shared)" in text and "neutral (paper)" in text
    assert f"wrote {out / 'model.zip'}, {out / 'results.json'}" in text
    # the log's progress.csv is closed (it was left open, a ResourceWarning that failed a later test)
    assert len(closed) == 1 and closed[0].file.closed
    assert train_multiagent.main([*argv[:3], "64", *argv[4:]]) == 0  # no --out: says that nothing is kept
    assert "model not saved (give --out DIR to keep it)" in capsys.readouterr().out
    result = json.loads((out / "results.json").read_text())
    assert set(result["summary"]) == {"ppo (shared)", "neutral (paper)"}
    assert result["summary"]["neutral (paper)"]["violations"] == 0.0 and (out / "model.zip").exists()
    assert (out / "log" / "progress.csv").is_file() and not (tmp_path / "sb3").exists()
    assert result["args"]["timesteps"] == 300 and result["args"]["out"] == str(out)  # JSON types, not strings
    assert result["timesteps_trained"] == 512
    with pytest.raises(SystemExit) as exc:  # refused by argparse, before anything is built
        train_multiagent.main(["--scenario", "puma", "--timesteps", "64", "--backend", "gpu"])
    assert exc.value.code == 2 and "--backend: invalid choice: 'gpu'" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("")
    capsys.readouterr()
    assert train_multiagent.main([*argv, "--out", str(blocker / "x")]) == 2  # refused before training
    assert (
        capsys.readouterr().err.strip()
        == f"train_multiagent: error: --out: cannot create the folder '{blocker / 'x'}': '{blocker}' is a file"
    )
    # A finished run is not overwritten unasked (a review found it was, silently, unlike tpsm-train's).
    before = (out / "results.json").read_bytes()
    assert train_multiagent.main([*argv[:3], "64", *argv[4:], "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"train_multiagent: error: {out} holds a previous run (model.zip, results.json, log/progress.csv): "
        "give another --out, or --force to replace it"
    )
    assert (out / "results.json").read_bytes() == before
    assert train_multiagent.main([*argv[:3], "64", *argv[4:], "--out", str(out), "--force"]) == 0
    assert json.loads((out / "results.json").read_text())["args"]["timesteps"] == 64
