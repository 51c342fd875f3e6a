"""What ``tpsm-eval`` measures and how (baselines/evaluate.py, common.py, policies.py).

From a mutation audit of baselines/: these behaviours were documented (module
docstrings, docs/results.md) but no test pinned them: the cost metric, safe-stop
counting, the seeding of the episodes and of the policy, deterministic versus
stochastic model actions, the aggregates' statistics, per-seed aggregates, a
model's own action mode, the training logs' episode cost, and the random
policy's range.
"""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import helpers
from helpers import FAST_ENV

import baselines.evaluate as evaluate_module
from baselines.common import BaselinesError, EpisodeCost, action_mode_from_dim
from baselines.evaluate import aggregate, evaluate, evaluate_policy, run_episode
from baselines.evaluate import build_parser as eval_parser
from baselines.evaluate import main as eval_main
from baselines.policies import AnalyticPolicy, RandomPolicy

pytestmark = pytest.mark.rl

FAST = FAST_ENV
#: Slow joint-speed limits: the shield acts from the first steps, so the cost is > 0.
LIMITED = {"scenario_overrides": {"qdot_max": 1.0}}


def small_env(name="planar", mode="speed", steps=15, **kwargs):
    return helpers.small_env(name, mode, steps, **kwargs)


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """An untrained PPO model per action mode of planar (stochastic: its actions vary with the seed)."""
    from stable_baselines3 import PPO

    out = tmp_path_factory.mktemp("models")
    paths = {}
    for mode in ("speed", "reference"):
        env = small_env(mode=mode)
        model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=0, device="cpu")
        paths[mode] = out / f"{mode}.zip"
        model.save(paths[mode])
        env.close()
    return paths


# ------------------------------------------------------------------ one episode
def test_the_cost_is_the_sum_of_the_steps_costs():
    """``cost`` of a record is the episode's summed ``info["cost"]`` (README, results.md: the
    headline safety number); here it is > 0, so it cannot pass as the violation count (0)."""
    env = small_env(mode="reference", **LIMITED)
    policy = AnalyticPolicy.from_env(env)
    record = run_episode(policy, env, seed=0)
    env2 = small_env(mode="reference", **LIMITED)
    obs, _ = env2.reset(seed=0)
    total, done = 0.0, False
    while not done:
        obs, _, terminated, truncated, info = env2.step(policy.predict(obs)[0])
        total += info["cost"]
        done = terminated or truncated
    assert record["cost"] == pytest.approx(total, rel=1e-12)
    assert record["cost"] > 0 and record["violations"] == 0


class _StopAt(gym.Wrapper):
    """Reports a safe stop at step ``k`` (terminated, ``shield.abort``, reason ``"test"``)."""

    def __init__(self, env, k=3):
        super().__init__(env)
        self.k, self.n = k, 0

    def reset(self, **kwargs):
        self.n = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.n += 1
        if self.n == self.k:
            info = {**info, "shield": {**info["shield"], "abort": True, "reason": "test"}}
            terminated = True
        return obs, reward, terminated, truncated, info


def test_a_safe_stop_is_counted_with_its_reason(monkeypatch):
    """``abort`` / ``reason`` of a record and ``counts.aborts`` (results.md: "no episode ended in
    a safe stop" rests on them)."""
    env = _StopAt(small_env())
    record = run_episode(AnalyticPolicy.from_env(env), env, seed=0)
    assert record["abort"] == 1 and record["reason"] == "test" and record["length"] == 3
    assert record["success"] == 0 and math.isnan(record["time_to_finish"])

    real = evaluate_module.make_env
    monkeypatch.setattr(evaluate_module, "make_env", lambda *a, **k: _StopAt(real(*a, **k)))
    result = evaluate("analytic", "planar", seeds=[0, 1], episodes=2, env_kwargs=FAST, max_episode_steps=15)
    assert result["counts"] == {"episodes": 4, "aborts": 4, "successes": 0}
    assert result["aggregates"]["aborts"]["mean"] == 1.0


# ------------------------------------------------------------------ seeding
def test_the_first_reset_is_seeded_and_the_later_ones_continue_the_generator():
    """evaluate_policy's docstring: a seed fixes the whole sequence of episodes (here the random
    disturbance of each episode)."""
    env = small_env(**{"disturbance_amplitude": 2.0})
    policy = AnalyticPolicy.from_env(env)
    records = evaluate_policy(policy, env, 3, seed=7)
    by_hand = [run_episode(policy, env, seed=7), run_episode(policy, env), run_episode(policy, env)]
    assert [r["return"] for r in records] == [r["return"] for r in by_hand]
    assert len({r["return"] for r in records}) == 3  # the disturbance differs between episodes
    again = evaluate_policy(policy, small_env(**{"disturbance_amplitude": 2.0}), 3, seed=7)
    assert [r["return"] for r in again] == [r["return"] for r in records]


def test_the_policy_is_seeded_with_the_seed():
    """A random policy reseeded elsewhere in between gives the same episodes: evaluate_policy
    seeds it (``set_seed``)."""
    env = small_env()
    policy = RandomPolicy.from_env(env, seed=123)
    first = evaluate_policy(policy, env, 2, seed=3)
    policy.set_seed(999)
    policy.predict(env.observation_space.sample())
    second = evaluate_policy(policy, env, 2, seed=3)
    assert [r["return"] for r in first] == [r["return"] for r in second]
    assert first[0]["return"] != evaluate_policy(policy, env, 1, seed=4)[0]["return"]


# ------------------------------------------------------ deterministic or not
def test_deterministic_is_the_default_and_stochastic_runs_are_seeded(untrained, tmp_path):
    """``--deterministic`` (the default, which docs/results relies on: the benchmark never passes
    the flag) and ``--no-deterministic``: recorded in results.json, acted on, and seeded."""
    assert eval_parser().parse_args(["--env", "planar", "--out", "x"]).deterministic is True
    args = ["--env", "planar", "--policy", str(untrained["speed"]), "--episodes", "1", "--seeds", "0"]
    args += ["--max-episode-steps", "15", "--env-kwargs", "control_dt=0.002", "--no-progress", "--quiet"]
    returns = {}
    runs = {"det": [], "det1": ["--seeds", "1"], "sto": ["--no-deterministic"], "sto2": ["--no-deterministic"]}
    runs["sto1"] = ["--no-deterministic", "--seeds", "1"]
    for name, extra in runs.items():
        assert eval_main([*args, *extra, "--out", str(tmp_path / name)]) == 0
        result = json.loads((tmp_path / name / "results.json").read_text())
        assert result["deterministic"] is name.startswith("det")
        returns[name] = result["episodes"][0]["return"]
    assert returns["det"] != returns["sto"]
    # The undisturbed episode does not depend on the seed, the model's sampling does:
    # SB3Policy.set_seed seeds it with the evaluation's seed.
    assert returns["det"] == returns["det1"]
    assert returns["sto"] == returns["sto2"] and returns["sto"] != returns["sto1"]


# ------------------------------------------------------------- aggregates
def _records(returns, times):
    keys = {m.episode_key for m in evaluate_module.METRICS}
    return [{**dict.fromkeys(keys, 0.0), "return": r, "time_to_finish": t} for r, t in zip(returns, times, strict=True)]


def test_aggregates_are_mean_population_std_min_max_and_count():
    """aggregate's docstring: population std; time_to_finish over the successful episodes only
    (its n their number); None where no value exists."""
    agg = aggregate(_records([1.0, 2.0, 6.0], [math.nan, 3.0, math.nan]))
    assert agg["return"] == {"mean": 3.0, "std": pytest.approx(np.std([1.0, 2.0, 6.0])), "min": 1.0, "max": 6.0, "n": 3}
    assert agg["return"]["std"] != pytest.approx(np.std([1.0, 2.0, 6.0], ddof=1))
    assert agg["time_to_finish"] == {"mean": 3.0, "std": 0.0, "min": 3.0, "max": 3.0, "n": 1}
    none = aggregate(_records([1.0], [math.nan]))["time_to_finish"]
    assert none == {"mean": None, "std": None, "min": None, "max": None, "n": 0}


def test_per_seed_aggregates_are_each_seeds_own():
    result = evaluate("random", "planar", seeds=[0, 1], episodes=2, env_kwargs=FAST, max_episode_steps=15)
    for seed in (0, 1):
        own = [e["return"] for e in result["episodes"] if e["seed"] == seed]
        assert result["per_seed"][str(seed)]["return"]["mean"] == pytest.approx(np.mean(own), rel=1e-12)
        assert result["per_seed"][str(seed)]["return"]["n"] == 2
    assert result["per_seed"]["0"]["return"]["mean"] != result["per_seed"]["1"]["return"]["mean"]


# ------------------------------------------------------------- action modes
def test_a_model_acts_in_its_own_action_mode(untrained):
    """evaluate.py's docstring: a model acts in its own mode (run.json, else its action size)."""
    assert action_mode_from_dim("planar", 1) == "speed"
    assert action_mode_from_dim("planar", 3) == "reference"
    assert action_mode_from_dim("planar", 4) == "speed+reference"
    assert action_mode_from_dim("puma", 6) == "reference" and action_mode_from_dim("puma", 7) == "speed+reference"
    result = evaluate(untrained["reference"], "planar", env_kwargs=FAST, max_episode_steps=3)
    assert result["action_mode"] == "reference"
    policy = AnalyticPolicy.from_env(small_env(mode="reference"))
    assert evaluate(policy, "planar", env_kwargs=FAST, max_episode_steps=3)["action_mode"] == "reference"


def test_evaluate_policy_refuses_a_policy_of_another_action_size():
    policy = AnalyticPolicy.from_env(small_env(mode="reference"))
    with pytest.raises(BaselinesError, match=r"^the policy acts with shape \(3,\), the environment"):
        evaluate_policy(policy, small_env(mode="speed"), 1)


# ------------------------------------------------------------- training logs
def test_episode_cost_sums_one_episode_at_a_time():
    """EpisodeCost (monitor.csv's episode_cost / episode_violations): the last step's info holds
    that episode's sum of info["cost"] alone."""
    env = EpisodeCost(small_env(mode="reference", **LIMITED))
    policy = AnalyticPolicy.from_env(env)
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            total += info["cost"]
            done = terminated or truncated
        assert info["episode_cost"] == pytest.approx(total, rel=1e-12) and total > 0
        assert info["episode_violations"] == 0


def test_the_random_policy_covers_the_whole_action_box():
    env = small_env(mode="speed+reference")
    policy = RandomPolicy.from_env(env, seed=0)
    acts = np.array([policy.predict(env.observation_space.sample())[0] for _ in range(2000)])
    assert np.all(acts.min(axis=0) < -0.95) and np.all(acts.max(axis=0) > 0.95)
    assert np.all(np.abs(acts) <= 1.0)


def test_results_csv_has_a_row_per_episode_with_the_reason_and_blanks_for_missing_values(monkeypatch, tmp_path):
    """results.csv: one row per episode; time_to_finish of an unfinished episode is blank (not
    "nan"), and the safe stop's reason is a column."""
    import csv

    real = evaluate_module.make_env
    monkeypatch.setattr(evaluate_module, "make_env", lambda *a, **k: _StopAt(real(*a, **k)))
    result = evaluate("analytic", "planar", seeds=[0], episodes=2, env_kwargs=FAST, max_episode_steps=15)
    paths = evaluate_module.write_results(result, tmp_path)
    rows = list(csv.DictReader(paths["csv"].open()))
    assert len(rows) == 2 and [r["episode"] for r in rows] == ["0", "1"]
    assert all(r["reason"] == "test" and r["time_to_finish"] == "" and r["abort"] == "1" for r in rows)
    assert float(rows[0]["return"]) == pytest.approx(result["episodes"][0]["return"])


def test_the_cli_defaults_are_the_documented_ones():
    """tpsm-eval's help: 5 episodes per seed, seed 0, the model's own action mode, auto backend."""
    args = eval_parser().parse_args(["--env", "planar", "--out", "x"])
    assert (args.episodes, args.seeds, args.action_mode, args.backend) == (5, [0], None, "auto")
    assert args.policy == "analytic" and args.max_episode_steps is None
