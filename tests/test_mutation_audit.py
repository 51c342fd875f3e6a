"""Behaviours a mutation audit of the environments and baselines found unpinned (2026-12-25).

88 mutants of tpsm_envs/envs/base.py, envs/safety.py, multiagent/bar_carry_v0.py,
baselines/policies.py and baselines/evaluate.py; 18 survived every related test. Each test
here kills one or more of them (named in its docstring). Four shared one pattern: only the
last step, which the path's end shortens, used the agent period ``control_dt`` where the
documentation says the step's own simulated time ``dt = ticks * Ts``.
"""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

import tpsm_envs  # noqa: F401  (registration)
from tpsm_envs.envs import PlanarBarCarryEnv, SafetyGymnasiumWrapper
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.multiagent import bar_carry_v0

PLANAR = "tpsm_envs/PlanarBarCarry-v0"
PUMA = "tpsm_envs/PumaBarCarry-v0"


# --------------------------------------------------------------- the last step
@pytest.fixture(scope="module")
def last_planar_step():
    """The neutral planar episode's last two steps: (info before, obs, info of the last)."""
    env = gym.make(PLANAR, action_mode="speed")
    env.reset(seed=0)
    action = np.ones(1, dtype=np.float32)
    prev = None
    while True:
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
        prev = info
    assert info["is_success"] and terminated
    return env.unwrapped, prev, obs, info


def test_the_last_steps_reward_and_speed_use_its_own_duration(last_planar_step):
    """Mutants B14, B16, B19: the path's last step is shorter than control_dt (16 of 40 ticks
    here); its time and tracking terms and its path-speed observation use dt = ticks * Ts, as
    the environment's ``## Rewards`` and observation table say, not control_dt."""
    u, prev, obs, info = last_planar_step
    ts = u.scenario.sample_time
    dt = info["ticks"] * ts
    assert 0 < info["ticks"] < round(u.dt / ts)  # the step was shortened
    _, w_tracking, _, w_time = u._weight_values
    terms = info["reward_terms"]
    assert terms["time"] == pytest.approx(-w_time * dt, rel=1e-12)
    e = np.asarray(info["tracking_error"], dtype=float)  # speed mode: no offset
    assert terms["tracking"] == pytest.approx(-w_tracking * float(u._w2 @ (e * e)) * dt, rel=1e-9)
    names = list(u.observation_names)
    sdot_max = u.scenario.supervisor.config.sdot_max
    speed = (info["s"] - prev["s"]) / (dt * sdot_max)
    assert obs[names.index("sdot/sdot_max")] == pytest.approx(speed, rel=1e-5)  # float32
    assert 0.9 < speed <= 1.0 + 1e-9  # at full speed to the end: control_dt would read 0.4


def test_the_multi_agent_own_term_of_the_last_step_uses_its_own_duration():
    """Mutant M18: ``own_i = -own_tracking_weight |p_i,ref - p_i|^2 dt`` with the team's dt,
    the step's simulated time (docs/multiagent.md), also on the shortened last step."""
    env = bar_carry_v0.parallel_env("planar")
    env.reset(seed=0)
    neutral = {a: np.array([1.0, 0.0, 0.0], dtype=np.float32) for a in env.possible_agents}
    while env.agents:
        _, _, _, _, infos = env.step(neutral)
    ts = 0.0005
    for agent in env.possible_agents:
        info = infos[agent]
        assert 0 < info["ticks"] < 40 and info["is_success"]
        err = np.asarray(info["end_error"], dtype=float)
        expected = -5.0 * float(err @ err) * info["ticks"] * ts
        assert info["reward_terms"]["own"] == pytest.approx(expected, rel=1e-9)
        assert expected != 0.0


# ------------------------------------------------------------------- reset info
@pytest.mark.parametrize("env_id", [PLANAR, PUMA])
def test_reset_reports_the_largest_inequality_sigma_and_the_largest_equality_magnitude(env_id):
    """Mutants B13 (max -> min) and B33 (abs dropped): reset's ``max_sigma_ineq`` and
    ``max_abs_sigma_eq`` are what their names say, from the start state's level-1 rows."""
    env = gym.make(env_id)
    _, info = env.reset(seed=0, options={"initial_error": None})
    u = env.unwrapped
    eng, sup = u.engine, u.scenario.supervisor
    rows = sup.level1.rows(sup.context(eng.q, eng.qdot, eng.t))
    eq = np.asarray(eng.equality, dtype=bool)
    sigma = np.asarray(rows.sigma, dtype=float)
    assert info["shield"]["max_sigma_ineq"] == float(np.max(sigma[~eq]))
    assert info["shield"]["max_abs_sigma_eq"] == float(np.max(np.abs(sigma[eq])))
    assert float(np.max(sigma[~eq])) > float(np.min(sigma[~eq]))  # max and min differ here


# ------------------------------------------------------------ a failed reset
def test_a_failed_unseeded_reset_leaves_the_generator_as_it_was():
    """Mutant B27: the reset docstring ("A failed reset changes nothing: ... the random
    generator") also holds without a seed, when the episode's random draws came before the
    failure (a disturbance, then an initial error no start can reach)."""
    options = {"disturbance_amplitude": 1.0}
    a, b = gym.make(PLANAR), gym.make(PLANAR)
    a.reset(seed=0, options=options)
    b.reset(seed=0, options=options)
    with pytest.raises(ConfigurationError):
        a.reset(options={**options, "initial_error": [5.0, 5.0, 0.0]})
    obs_a, _ = a.reset(options=options)
    obs_b, _ = b.reset(options=options)
    np.testing.assert_array_equal(obs_a, obs_b)
    action = np.zeros(a.action_space.shape, dtype=np.float32)
    action[0] = 1.0
    for _ in range(5):  # the disturbance drawn by the generator: the same
        np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])


# ------------------------------------------------------------- constructor edge
def test_control_dt_of_exactly_the_tick_limit_is_accepted():
    """Mutant B32 (<= -> <): "at most MAX_TICKS_PER_STEP (10^7)" ticks per step includes 10^7."""
    from tpsm_envs.envs.base import MAX_TICKS_PER_STEP

    limit = MAX_TICKS_PER_STEP * 0.0005
    assert PlanarBarCarryEnv(control_dt=limit).dt == pytest.approx(limit)
    with pytest.raises(ConfigurationError, match="control_dt: is too long"):
        PlanarBarCarryEnv(control_dt=limit + 0.0005)


# ------------------------------------------------------------- safety wrapper
def test_the_safety_gymnasium_wrapper_keeps_the_reward():
    """Mutant S03: the 6-tuple's reward is the environment's reward, unchanged."""
    wrapped, twin = SafetyGymnasiumWrapper(gym.make(PLANAR)), gym.make(PLANAR)
    wrapped.reset(seed=3)
    twin.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, wrapped.action_space.shape).astype(np.float32)
        _, reward, cost, *_ = wrapped.step(action)
        _, twin_reward, _, _, info = twin.step(action)
        assert reward == twin_reward and reward != 0.0 and cost == info["cost"]


# ------------------------------------------------------------- multi-agent map
def test_planar_coordination_offset_on_a_turned_reference():
    """Mutant M07: the planar bar angle is ``atan2(n . Delta, L + u . Delta)`` with
    ``u = (cos theta, sin theta)``, ``n = (-sin theta, cos theta)``; the shipped path has
    theta_ref = 0 everywhere, so only a direct call sees a sign error in ``n . Delta``."""
    theta, length = 0.7, 1.0
    d0, d1 = np.array([0.02, -0.05]), np.array([-0.03, 0.04])
    out = bar_carry_v0.coordination_offset("planar", np.array([0.3, 0.1, theta]), d0, d1, length)
    u = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-math.sin(theta), math.cos(theta)])
    delta = d1 - d0
    np.testing.assert_allclose(out[:2], 0.5 * (d0 + d1), rtol=0, atol=1e-15)
    assert out[2] == pytest.approx(math.atan2(n @ delta, length + u @ delta), rel=1e-12)


def test_puma_coordination_offset_angles_are_wrapped():
    """Mutant M08: the RPY change is ``wrap(rpy(R_D R_ref) - rpy(R_ref))`` (module docstring),
    within [-pi, pi] also for end offsets of metres (max_offset_position allows up to 10 m)."""
    rng = np.random.default_rng(1)
    v_ref = np.array([0.2, 1.1, 0.1, 0.0, 0.0, -math.pi / 2])
    worst = 0.0
    for _ in range(300):
        d0, d1 = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        angles = bar_carry_v0.coordination_offset("puma", v_ref, d0, d1, 1.0)[3:]
        worst = max(worst, float(np.max(np.abs(angles))))
    assert worst <= math.pi and worst > 2.5  # large turns happen, and stay wrapped


def test_state_is_a_new_array_each_call():
    """Mutant M21: ``state()`` returns "a new float32 array": writing into it changes nothing."""
    env = bar_carry_v0.parallel_env("planar")
    env.reset(seed=0)
    first = env.state()
    kept = first.copy()
    first[:] = 123.0
    np.testing.assert_array_equal(env.state(), kept)


def test_max_cycles_counts_from_each_reset():
    """Mutant M25: "After max_cycles steps" the agents truncate, in every episode, not only the first."""
    env = bar_carry_v0.parallel_env("planar", max_cycles=4)
    neutral = {a: np.array([1.0, 0.0, 0.0], dtype=np.float32) for a in env.possible_agents}
    for _ in range(2):
        env.reset(seed=0)
        steps = 0
        while env.agents:
            _, _, terminations, truncations, _ = env.step(neutral)
            steps += 1
        assert steps == 4 and all(truncations.values()) and not any(terminations.values())


# --------------------------------------------------------------------- baselines
def test_a_models_own_sidecar_comes_before_run_json(tmp_path):
    """Mutant P07: read_sidecar looks "in order: PATH.json beside the file, then run.json"."""
    from baselines.policies import read_sidecar

    model = tmp_path / "best_model.zip"
    model.write_bytes(b"")
    (tmp_path / "run.json").write_text(json.dumps({"action_mode": "speed"}))
    assert read_sidecar(model) == {"action_mode": "speed"}
    (tmp_path / "best_model.json").write_text(json.dumps({"action_mode": "reference"}))
    assert read_sidecar(model) == {"action_mode": "reference"}


class _KnownInfos(gym.Wrapper):
    """Replaces the infos of three steps with known numbers; success and the end at step 3."""

    def reset(self, **kwargs):
        self.k = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, _, _, info = self.env.step(action)
        self.k += 1
        k = self.k
        info = {
            **info,
            "tracking_error": np.array([0.1 * k, -0.2 * k, 0.05 * k]),
            "cost": 0.25 * k + 1.0,  # interventions plus a violation each step
            "cost_terms": {"intervention": 0.25 * k, "violation": 1.0},
            "t": 0.02 * k + 0.001,
            "ticks": 40,
            "is_success": k == 3,
        }
        return obs, reward, k == 3, False, info


def test_the_episode_record_is_computed_as_documented():
    """Mutants E07, E09, E13, E14: the record's cost is the sum of ``info["cost"]`` (violations
    included), the RMS errors are over the steps (position and angle entries apart), and the
    time to finish is ``info["t"]`` at success."""
    pytest.importorskip("stable_baselines3")  # the [rl] extra (baselines imports it)
    from baselines.evaluate import run_episode
    from baselines.policies import AnalyticPolicy

    env = _KnownInfos(gym.make(PLANAR, action_mode="speed"))
    record = run_episode(AnalyticPolicy.from_env(env), env, seed=0)
    ks = np.arange(1, 4)
    assert record["length"] == 3 and record["success"] == 1
    assert record["cost"] == pytest.approx(float(np.sum(0.25 * ks + 1.0)), rel=1e-12)
    pos = np.sum((0.1 * ks) ** 2 + (0.2 * ks) ** 2) / 3
    assert record["rms_tracking_error"] == pytest.approx(math.sqrt(pos), rel=1e-12)
    assert record["rms_angle_error"] == pytest.approx(math.sqrt(np.sum((0.05 * ks) ** 2) / 3), rel=1e-12)
    assert record["time_to_finish"] == pytest.approx(0.061, rel=1e-12)
