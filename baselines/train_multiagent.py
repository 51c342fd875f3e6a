"""Train one PPO policy for both robots of ``bar_carry_v0`` and compare it with the paper's controller.

::

    python -m baselines.train_multiagent --scenario planar --timesteps 50000 --out runs/ma-ppo-planar
    python -m baselines.train_multiagent --scenario puma --timesteps 20000 --n-envs 4 --episodes 5

Each robot is an agent of the PettingZoo environment
:mod:`tpsm_envs.multiagent.bar_carry_v0`; :class:`~tpsm_envs.multiagent.shared_policy.SharedPolicyVecEnv`
presents every agent as one sub-environment of a stable-baselines3 ``VecEnv``
(its observation ends with a one-hot agent id), so one PPO policy learns to
drive both (parameter sharing; no SuperSuit). After training, the policy and
the neutral joint action (both speed votes +1, no offsets: the paper's
controller) run the same evaluation episodes; the table reports per episode
means of the team return (sum of the team reward), the mean of the agents'
returns, the safety cost (sum of ``info["cost"]``), level-1 violations beyond
the chattering band (steps with ``info["shield"]["max_excess"] > 0``), safe
stops, success (path finished) and path progress. ``--out DIR`` writes
``model.zip``, ``results.json`` and the training log ``log/progress.csv``; an
``--out`` that already holds them is refused unless ``--force`` replaces them.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.common import BaselinesError, cli_guard
from tpsm_envs._paths import check_output_dir
from tpsm_envs.backends import BACKENDS
from tpsm_envs.multiagent import bar_carry_v0

__all__ = ["aggregate", "build_parser", "evaluate_joint_policy", "main", "neutral_joint_action", "run_episode"]

#: Per-episode quantities of the evaluation, in table order.
METRICS = ("team_return", "agent_return", "cost", "violations", "aborted", "success", "progress")

JointPolicy = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]


def neutral_joint_action(env) -> JointPolicy:
    """The paper's controller as a joint policy: every agent votes full speed and no offset."""
    neutral = {a: np.concatenate([[1.0], np.zeros(env.action_space(a).shape[0] - 1)]) for a in env.possible_agents}
    return lambda observations: {a: neutral[a] for a in observations}


def run_episode(env, policy: JointPolicy, seed: int | None = None) -> dict[str, float]:
    """One episode of a joint policy on a parallel environment; the metrics of :data:`METRICS`."""
    observations, _ = env.reset(seed=seed)
    team = cost = 0.0
    returns = dict.fromkeys(env.possible_agents, 0.0)
    violations = 0
    info: dict[str, Any] = {}
    while env.agents:
        observations, rewards, _, _, infos = env.step(policy(observations))
        info = infos[env.possible_agents[0]]
        team += info["reward_terms"]["team"]
        cost += info["cost"]
        violations += int(info["shield"]["max_excess"] > 0.0)
        for agent, r in rewards.items():
            returns[agent] += r
    return {
        "team_return": team,
        "agent_return": float(np.mean(list(returns.values()))),
        "cost": cost,
        "violations": float(violations),
        "aborted": float(info["shield"]["abort"]),
        "success": float(info["is_success"]),
        "progress": info["progress"],
    }


def evaluate_joint_policy(env, policy: JointPolicy, episodes: int, seed: int) -> list[dict[str, float]]:
    """``episodes`` episodes with seeds ``seed, seed + 1, ...``."""
    return [run_episode(env, policy, seed + i) for i in range(episodes)]


def aggregate(records: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean of every metric over the episodes."""
    return {m: float(np.mean([r[m] for r in records])) for m in METRICS}


def _at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    import tpsm_envs

    p = argparse.ArgumentParser(
        prog="train_multiagent", description="Shared-policy PPO on bar_carry_v0 against the paper's controller."
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {tpsm_envs.__version__}")
    p.add_argument("--scenario", choices=bar_carry_v0.SCENARIOS, default="planar")
    p.add_argument("--timesteps", type=_at_least(1), default=20_000, help="PPO steps (agent steps, summed over agents)")
    p.add_argument("--n-envs", type=_at_least(1), default=2, help="copies of the environment (2 agents each)")
    p.add_argument("--n-steps", type=_at_least(2), default=256, help="PPO rollout length per sub-environment")
    p.add_argument("--batch-size", type=_at_least(2), default=64)
    p.add_argument("--max-cycles", type=_at_least(1), default=1000, help="steps per episode before truncation")
    p.add_argument("--speed-rule", choices=bar_carry_v0.SPEED_RULES, default="min")
    p.add_argument("--backend", choices=BACKENDS, default="auto", help="engine (default: auto)")
    p.add_argument("--episodes", type=_at_least(1), default=3, help="evaluation episodes per policy")
    p.add_argument("--seed", type=_at_least(0), default=0)
    p.add_argument("--out", type=Path, default=None, help="directory for model.zip, results.json and log/progress.csv")
    p.add_argument("--force", action="store_true", help="train into an --out that holds a previous run (replaces it)")
    return p


#: What a run writes into ``--out``; one of them there marks a previous run.
RUN_FILES = ("model.zip", "results.json", "log/progress.csv")


def _make(args: argparse.Namespace):
    return bar_carry_v0.parallel_env(
        args.scenario, max_cycles=args.max_cycles, speed_rule=args.speed_rule, backend=args.backend
    )


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.out is not None:
        check_output_dir(args.out)  # before training, not after it
        previous = [name for name in RUN_FILES if (args.out / name).is_file()]
        if previous and not args.force:  # as tpsm-train: a finished run is not overwritten unasked
            raise BaselinesError(
                f"{args.out} holds a previous run ({', '.join(previous)}): give another --out, or --force to replace it"
            )
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger, configure
    from stable_baselines3.common.vec_env import VecMonitor

    from tpsm_envs.multiagent.shared_policy import SharedPolicyVecEnv, joint_action

    venv = VecMonitor(SharedPolicyVecEnv([_make(args) for _ in range(args.n_envs)]))
    venv.seed(args.seed)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    # SB3's default logger makes a /tmp/SB3-<date> folder on every run: log to --out instead.
    model.set_logger(
        configure(str(args.out / "log"), ["csv"]) if args.out is not None else Logger(folder=None, output_formats=[])
    )
    start = time.perf_counter()
    try:
        model.learn(total_timesteps=args.timesteps)
    finally:
        model.logger.close()  # its progress.csv: SB3 leaves the file open
    train_time = time.perf_counter() - start
    env = _make(args)
    agents = env.possible_agents
    policies: dict[str, JointPolicy] = {
        "ppo (shared)": lambda obs: joint_action(model, obs, agents),
        "neutral (paper)": neutral_joint_action(env),
    }
    eval_seed = args.seed + 10_000
    results = {name: evaluate_joint_policy(env, pol, args.episodes, eval_seed) for name, pol in policies.items()}
    summary = {name: aggregate(records) for name, records in results.items()}
    header = f"{'policy':<16}" + "".join(f"{m:>13}" for m in METRICS)
    trained = int(model.num_timesteps)  # whole rollouts of n_steps x sub-envs: at least --timesteps
    print(
        f"bar_carry_v0 {args.scenario}: {trained} PPO steps (asked {args.timesteps}; whole rollouts of "
        f"{args.n_steps} x {venv.num_envs}) in {train_time:.0f} s, {args.episodes} episodes"
    )
    print(header)
    for name, agg in summary.items():
        print(f"{name:<16}" + "".join(f"{agg[m]:>13.3f}" for m in METRICS))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        model.save(args.out / "model.zip")
        from baselines.evaluate import _json_safe

        settings = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
        payload = {"args": settings, "timesteps_trained": trained, "summary": summary, "episodes": results}
        (args.out / "results.json").write_text(json.dumps(_json_safe(payload), indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.out / 'model.zip'}, {args.out / 'results.json'}")
    else:
        print("model not saved (give --out DIR to keep it)")
    venv.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli_guard("train_multiagent", _main, argv)


if __name__ == "__main__":
    raise SystemExit(main())
