"""``tpsm-eval``: evaluate any policy on a bar-carrying environment.

::

    tpsm-eval --env planar --policy analytic --episodes 5 --seeds 0 1 2 --out runs/eval-analytic
    tpsm-eval --env puma --policy runs/ppo-puma-speed-s0/model.zip --out runs/eval-ppo --video
    python -m baselines.evaluate --env planar --policy random --action-mode speed --out DIR

A trained model acts in its own action mode (from its ``run.json``). The
environment is the one the command gives, the same for every policy; where its
arguments or time limit differ from the model's training (``run.json``), a
warning says so.

One function, :func:`evaluate_policy`, runs the episodes of every kind of
policy (anything with stable-baselines3's ``predict``); :func:`evaluate` adds
the seeds, videos and aggregation; :func:`write_results` writes
``results.json``, ``results.csv`` and ``results.png``.

Per episode (:data:`METRICS`): the return; the safety cost (sum of
``info["cost"]``); level-1 violations beyond the chattering band (steps with
``info["shield"]["max_excess"] > 0``); whether the shield made a safe stop
(abort); whether the path was finished (``info["is_success"]``); the time to
finish the path (simulated ``info["t"]`` at success [s]); the shield's
intervention rate (fraction of supervisor ticks with an active level-1
inequality); the RMS tracking error of the position entries [m] and of the
angle entries [rad] of ``info["tracking_error"]``, over the steps.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

import tpsm_envs
from baselines.common import (
    ACTION_MODES,
    BaselinesError,
    action_mode_from_dim,
    bar_env,
    cli_guard,
    make_env,
    parse_assignments,
    resolve_env_id,
)
from baselines.policies import Policy, SB3Policy, load_policy
from tpsm_envs._paths import check_output_dir

__all__ = [
    "METRICS",
    "Metric",
    "aggregate",
    "check_policy_fits",
    "evaluate",
    "evaluate_policy",
    "format_table",
    "main",
    "run_episode",
    "write_results",
]


@dataclass(frozen=True)
class Metric:
    """One reported quantity.

    Attributes:
        name: Key in the aggregates (``results.json["aggregates"]``).
        episode_key: Key in each episode record.
        label: Column label.
        unit: Unit, ``""`` when dimensionless.
        fmt: Number format.
    """

    name: str
    episode_key: str
    label: str
    unit: str
    fmt: str


#: The reported quantities, in table order.
METRICS: tuple[Metric, ...] = (
    Metric("return", "return", "return", "", ".2f"),
    Metric("cost", "cost", "cost", "", ".2f"),
    Metric("violations", "violations", "violations beyond band", "steps", ".2f"),
    Metric("aborts", "abort", "aborts (safe stops)", "per episode", ".2f"),
    Metric("success_rate", "success", "success rate", "", ".2f"),
    Metric("time_to_finish", "time_to_finish", "time to finish", "s", ".3f"),
    Metric("intervention_rate", "intervention_rate", "shield intervention rate", "", ".3f"),
    Metric("rms_tracking_error", "rms_tracking_error", "RMS tracking error (position)", "m", ".4f"),
    Metric("rms_angle_error", "rms_angle_error", "RMS tracking error (angle)", "rad", ".4f"),
)


def _angular_mask(env: gym.Env) -> np.ndarray:
    """Which entries of the coordination vector are angles, shape (k,) bool."""
    return np.asarray(bar_env(env).scenario.supervisor.tracking.angular, dtype=bool)


def run_episode(
    policy: Policy, env: gym.Env, *, seed: int | None = None, deterministic: bool = True, trace: bool = False
) -> dict[str, Any]:
    """Run one episode of ``policy`` in ``env`` and measure it.

    Args:
        policy: Anything with stable-baselines3's ``predict``.
        env: A bar-carrying environment (possibly wrapped), single, not vectorised.
        seed: Seed of this reset (None: continue the environment's generator).
        deterministic: Passed to ``predict``.
        trace: Also return ``trace_t`` and ``trace_progress``, shape (steps,)
            each ([s] and path fraction), for plotting.

    Returns:
        The episode record: the :data:`METRICS` episode keys plus ``length``
        (steps), ``t_end`` [s], ``progress`` (final ``s / s_end``) and
        ``reason`` (the safe stop's, or ``""``).
    """
    angular = _angular_mask(env)
    obs, info = env.reset(seed=seed)
    state = None
    episode_start = np.ones((1,), dtype=bool)
    ret = cost = 0.0
    violations = steps = ticks = 0
    intervention_ticks = 0.0
    pos_sq = ang_sq = 0.0
    aborted = success = False
    reason = ""
    ts, progress = [info["t"]], [info["progress"]]
    while True:
        action, state = policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        episode_start = np.zeros((1,), dtype=bool)
        obs, reward, terminated, truncated, info = env.step(action)
        shield = info["shield"]
        steps += 1
        ret += float(reward)
        cost += float(info["cost"])
        violations += int(shield["max_excess"] > 0.0)
        n_ticks = int(info.get("ticks", 1))
        ticks += n_ticks
        intervention_ticks += float(shield["intervention"]) * n_ticks
        e = np.asarray(info["tracking_error"], dtype=float)
        pos_sq += float(np.sum(e[~angular] ** 2))
        ang_sq += float(np.sum(e[angular] ** 2))
        if shield["abort"]:
            aborted = True
            reason = reason or str(shield["reason"])
        success = success or bool(info["is_success"])
        if trace:
            ts.append(info["t"])
            progress.append(info["progress"])
        if terminated or truncated:
            break
    record = {
        "return": ret,
        "cost": cost,
        "violations": violations,
        "abort": int(aborted),
        "success": int(success),
        "time_to_finish": float(info["t"]) if success else math.nan,
        "intervention_rate": intervention_ticks / ticks if ticks else 0.0,
        "rms_tracking_error": math.sqrt(pos_sq / steps),
        "rms_angle_error": math.sqrt(ang_sq / steps) if angular.any() else 0.0,
        "length": steps,
        "t_end": float(info["t"]),
        "progress": float(info["progress"]),
        "reason": reason,
    }
    if trace:
        record["trace_t"] = np.asarray(ts)
        record["trace_progress"] = np.asarray(progress)
    return record


def check_policy_fits(policy: Policy, env: gym.Env) -> None:
    """Raise if ``policy``'s spaces (where it has them) do not fit ``env``'s.

    Raises:
        BaselinesError: The action or observation shapes differ.
    """
    space = getattr(policy, "action_space", None)
    if space is not None and space.shape != env.action_space.shape:
        raise BaselinesError(
            f"the policy acts with shape {space.shape}, the environment (action_mode "
            f"{bar_env(env).action_mode!r}) with shape {env.action_space.shape}"
        )
    space = getattr(policy, "observation_space", None)
    if space is not None and space.shape != env.observation_space.shape:
        raise BaselinesError(
            f"the policy observes shape {space.shape}, the environment gives shape {env.observation_space.shape}"
        )


def evaluate_policy(
    policy: Policy,
    env: gym.Env,
    n_episodes: int,
    *,
    seed: int | None = None,
    deterministic: bool = True,
    trace_first: bool = False,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``n_episodes`` of any policy; the counterpart of SB3's ``evaluate_policy``.

    The first reset is seeded with ``seed`` and the later ones continue the
    environment's generator, so a seed fixes the whole sequence of episodes
    (the random disturbance, when the environment has one). A policy with a
    ``set_seed`` method (:class:`~baselines.policies.RandomPolicy`,
    :class:`~baselines.policies.SB3Policy`) is seeded with ``seed`` too.

    Args:
        policy: Anything with stable-baselines3's ``predict``.
        env: A bar-carrying environment.
        n_episodes: Number of episodes, >= 1.
        seed: Seed of the first reset and of the policy.
        deterministic: Passed to ``predict``.
        trace_first: Keep the progress trace of the first episode.
        on_episode: Called with each record (e.g. to advance a progress bar).

    Returns:
        The episode records (:func:`run_episode`), with ``seed`` and ``episode`` added.

    Raises:
        BaselinesError: The policy's action space does not fit the environment.
    """
    if n_episodes < 1:
        raise BaselinesError(f"episodes must be >= 1, got {n_episodes}")
    check_policy_fits(policy, env)
    set_seed = getattr(policy, "set_seed", None)
    if callable(set_seed) and seed is not None:
        set_seed(seed)
    records = []
    for i in range(n_episodes):
        record = run_episode(
            policy, env, seed=seed if i == 0 else None, deterministic=deterministic, trace=trace_first and i == 0
        )
        record = {"seed": seed, "episode": i, **record}
        records.append(record)
        if on_episode is not None:
            on_episode(record)
    return records


def aggregate(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, float | int | None]]:
    """Mean, std (population), min, max and count of every metric over the records.

    ``time_to_finish`` is averaged over the successful episodes only (its
    ``n`` is their number); ``None`` stands for a value that does not exist.
    """
    out: dict[str, dict[str, float | int | None]] = {}
    for m in METRICS:
        values = np.array([r[m.episode_key] for r in records], dtype=float)
        values = values[np.isfinite(values)]
        if values.size == 0:
            out[m.name] = {"mean": None, "std": None, "min": None, "max": None, "n": 0}
            continue
        out[m.name] = {
            "mean": float(values.mean()),
            "std": float(values.std()),
            "min": float(values.min()),
            "max": float(values.max()),
            "n": int(values.size),
        }
    return out


def _video_env(env: gym.Env, folder: Path, prefix: str) -> gym.Env:
    """Record the first episode of ``env`` (made with ``render_mode="rgb_array"``) to ``folder``."""
    import importlib.util

    from gymnasium.wrappers import RecordVideo

    # Checked first: RecordVideo makes its folder before it finds moviepy missing.
    if importlib.util.find_spec("moviepy") is None:
        raise BaselinesError("--video needs moviepy: pip install 'tpsm-envs[video]'")
    try:
        with warnings.catch_warnings():  # one folder for every seed, each with its own file prefix
            warnings.filterwarnings("ignore", message=".*Overwriting existing videos.*")
            return RecordVideo(
                env, str(folder), episode_trigger=lambda i: i == 0, name_prefix=prefix, disable_logger=True
            )
    except gym.error.DependencyNotInstalled as exc:
        raise BaselinesError(f"--video: {exc}") from None


def _warn_if_not_as_trained(
    spec: str, env_id: str, trained: dict[str, Any], env_kwargs: dict[str, Any] | None, max_episode_steps: int | None
) -> None:
    """Warn where the evaluation's environment settings differ from those the model was
    trained with (its sidecar): another control_dt changes what an action does, another
    disturbance or time limit what an episode is. They are not carried over, so that a
    command means the same environment for every policy."""
    differ = []
    own_kwargs = dict(trained.get("env_kwargs") or {})
    if "env_kwargs" in trained and dict(env_kwargs or {}) != own_kwargs:
        differ.append(f"env_kwargs {own_kwargs} (here {dict(env_kwargs or {})})")
    registered = gym.spec(env_id).max_episode_steps  # what None means, on both sides
    own_steps = trained.get("max_episode_steps") or registered
    if "max_episode_steps" in trained and (max_episode_steps or registered) != own_steps:
        differ.append(f"max_episode_steps {own_steps} (here {max_episode_steps or registered})")
    if differ:
        warnings.warn(f"{spec} was trained with " + " and ".join(differ), stacklevel=3)


def evaluate(
    policy: str | Path | Policy,
    env: str,
    *,
    seeds: Sequence[int] = (0,),
    episodes: int = 1,
    deterministic: bool = True,
    action_mode: str | None = None,
    backend: str = "auto",
    env_kwargs: dict[str, Any] | None = None,
    max_episode_steps: int | None = None,
    video_dir: str | Path | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Evaluate a policy over ``episodes`` episodes for each seed.

    Args:
        policy: ``"analytic"``, ``"random"``, the path of a model ``.zip``, or
            a policy object (anything with ``predict``).
        env: Short name or id (``"planar"``, ``"tpsm_envs/PumaBarCarry-v0"``).
        seeds: Seeds; each starts a fresh environment (reset seed) and seeds
            the policy (:func:`evaluate_policy`).
        episodes: Episodes per seed.
        deterministic: Passed to ``predict``.
        action_mode: None: a model's own (from its sidecar, else its action
            size), a policy object's (its action size), or ``"speed"`` for
            ``"analytic"`` / ``"random"``.
        backend: Engine: ``"auto"``, ``"fast"`` or ``"reference"``.
        env_kwargs: Further environment arguments (e.g. ``disturbance_amplitude``).
        max_episode_steps: Time limit in steps (None: the registered 1000).
            Where either differs from what a trained model was trained with
            (its sidecar), a warning says so.
        video_dir: Record the first episode of every seed there (mp4).
        progress: Show a tqdm progress bar (one tick per episode).

    Returns:
        The result: ``env``, ``policy``, ``policy_type``, ``action_mode``,
        ``seeds``, ``episodes_per_seed``, ``deterministic``, ``backend``,
        ``env_kwargs``, ``max_episode_steps``, ``metrics`` (label and unit
        by name), ``aggregates`` (:func:`aggregate` over all episodes and
        seeds), ``per_seed`` (the aggregates of each seed), ``counts``,
        ``episodes`` (the records), ``wall_time`` [s]; and, for plotting only,
        ``traces`` (not written to JSON).
    """
    from tqdm.auto import tqdm

    env_id = resolve_env_id(env)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise BaselinesError("give at least one seed")
    if episodes < 1:
        raise BaselinesError(f"episodes must be >= 1, got {episodes}")
    if any(s < 0 for s in seeds):
        raise BaselinesError(f"seeds must be >= 0, got {[s for s in seeds if s < 0]}")
    if len(set(seeds)) != len(seeds):  # the same episodes twice would count as twice the evidence
        raise BaselinesError(f"seeds must be distinct, got {seeds}")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise BaselinesError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps}")
    spec: str | None
    loaded: Policy | None
    if isinstance(policy, (str, Path)):
        spec, loaded = str(policy), None
    else:
        spec, loaded = None, policy
    if spec is not None and spec not in ("analytic", "random"):
        model = cast(SB3Policy, load_policy(spec))  # a model file
        trained_on = model.metadata.get("env")
        if trained_on and trained_on != env_id:
            raise BaselinesError(f"{spec} was trained on {trained_on}, not {env_id}")
        _warn_if_not_as_trained(spec, env_id, model.metadata, env_kwargs, max_episode_steps)
        loaded = model
    if action_mode is None:
        space = getattr(loaded, "action_space", None)
        if isinstance(loaded, SB3Policy):
            action_mode = loaded.action_mode(env_id)
        elif space is not None:  # a policy object: the mode of its action size
            action_mode = action_mode_from_dim(env_id, int(space.shape[0]))
        else:
            action_mode = "speed"
    if action_mode not in ACTION_MODES:
        raise BaselinesError(f"unknown action mode {action_mode!r}; choose one of {', '.join(ACTION_MODES)}")
    start = time.perf_counter()
    records: list[dict[str, Any]] = []
    traces = []
    bar = None  # made after the first environment and policy: a bad env_kwargs or policy fails before it

    def tick(record: dict[str, Any]) -> None:
        assert bar is not None  # made before the first episode
        bar.update(1)
        bar.set_postfix(seed=record["seed"], ret=f"{record['return']:.1f}", cost=f"{record['cost']:.1f}")

    if video_dir is not None:  # an earlier evaluation's videos, perhaps of other seeds
        for old in Path(video_dir).glob("*-seed*-episode-*.mp4"):
            old.unlink()
    try:
        for seed in seeds:
            video = video_dir is not None
            e = make_env(
                env_id,
                action_mode=action_mode,
                backend=backend,
                max_episode_steps=max_episode_steps,
                render_mode="rgb_array" if video else None,
                env_kwargs=env_kwargs,
            )
            if video_dir is not None:
                e = _video_env(e, Path(video_dir), f"{env_id.rsplit('/', 1)[-1]}-seed{seed}")
            try:
                if spec in ("analytic", "random"):  # built for this environment's action space
                    loaded = load_policy(spec, e, seed=seed)
                assert loaded is not None  # given, loaded from its file above, or built just now
                if bar is None:  # once the policy is known to fit: a refusal shows no bar
                    check_policy_fits(loaded, e)
                    bar = tqdm(
                        total=len(seeds) * episodes,
                        desc=f"eval {spec or type(policy).__name__}",
                        unit="ep",
                        disable=not progress,
                    )
                recs = evaluate_policy(
                    loaded, e, episodes, seed=seed, deterministic=deterministic, trace_first=True, on_episode=tick
                )
            finally:
                e.close()
            first = recs[0]
            traces.append({"seed": seed, "t": first.pop("trace_t"), "progress": first.pop("trace_progress")})
            records.extend(recs)
    finally:
        if bar is not None:
            bar.close()
    per_seed = {str(s): aggregate([r for r in records if r["seed"] == s]) for s in seeds}
    return {
        "env": env_id,
        "policy": spec if spec is not None else repr(policy),
        "policy_type": _policy_type(loaded),
        "action_mode": action_mode,
        "seeds": seeds,
        "episodes_per_seed": int(episodes),
        "deterministic": bool(deterministic),
        "backend": backend,
        "env_kwargs": dict(env_kwargs or {}),
        "max_episode_steps": max_episode_steps,
        "metrics": {m.name: {"label": m.label, "unit": m.unit, "episode_key": m.episode_key} for m in METRICS},
        "aggregates": aggregate(records),
        "per_seed": per_seed,
        "counts": {
            "episodes": len(records),
            "aborts": int(sum(r["abort"] for r in records)),
            "successes": int(sum(r["success"] for r in records)),
        },
        "episodes": records,
        "wall_time": time.perf_counter() - start,
        "traces": traces,
    }


def _policy_type(policy: Any) -> str:
    """``"analytic"``, ``"random"``, ``"ppo"`` / ``"sac"`` / ``"td3"``, or the class name."""
    from baselines.policies import AnalyticPolicy, RandomPolicy

    if isinstance(policy, SB3Policy):
        return policy.algo
    if isinstance(policy, AnalyticPolicy):
        return "analytic"
    if isinstance(policy, RandomPolicy):
        return "random"
    return type(policy).__name__


def _json_safe(value: Any) -> Any:
    """NaN and inf -> None, NumPy scalars and arrays -> Python (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _cell(agg: dict[str, Any], fmt: str) -> str:
    if agg["mean"] is None:
        return "-"
    return f"{agg['mean']:{fmt}} ± {agg['std']:{fmt}}"


def format_table(result: dict[str, Any]) -> str:
    """The aggregates as an aligned text table (mean ± std over episodes and seeds, and n)."""
    rows = [("metric", "unit", "mean ± std", "n")]
    for m in METRICS:
        agg = result["aggregates"][m.name]
        rows.append((m.label, m.unit, _cell(agg, m.fmt), str(agg["n"])))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = [
        f"{result['policy']} on {result['env']} ({result['action_mode']}): {result['counts']['episodes']} episodes, "
        f"seeds {result['seeds']}"
    ]
    for j, row in enumerate(rows):
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _plot(result: dict[str, Any], path: Path) -> None:
    """Progress against time (first episode of each seed) and every metric per episode."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # Its own Agg canvas, not pyplot: the process's backend (a human-mode window) stays as it is.
    fig = Figure(figsize=(17, 6.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 5)
    ax = axes.flat[0]
    for tr in result.get("traces", []):
        ax.plot(tr["t"], tr["progress"], label=f"seed {tr['seed']}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("s / s_end")
    ax.set_title("path progress (first episode)")
    ax.grid(alpha=0.3)
    if len(result.get("traces", [])) <= 6:
        ax.legend(fontsize=7)
    seeds = result["seeds"]
    for ax, m in zip(axes.flat[1:], METRICS, strict=True):
        for i, s in enumerate(seeds):
            vals = np.array([r[m.episode_key] for r in result["episodes"] if r["seed"] == s], dtype=float)
            jitter = np.linspace(-0.15, 0.15, len(vals)) if len(vals) > 1 else np.zeros(len(vals))
            ax.plot(i + jitter, vals, "o", ms=4, alpha=0.7)
        mean = result["aggregates"][m.name]["mean"]
        if mean is not None:
            ax.axhline(mean, color="k", lw=1, ls="--")
        ax.set_xticks(range(len(seeds)), [str(s) for s in seeds], fontsize=7)
        ax.set_xlabel("seed")
        ax.set_title(m.label + (f" [{m.unit}]" if m.unit and m.unit != "per episode" else ""), fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result['policy']} on {result['env']} ({result['action_mode']})", fontsize=10)
    fig.savefig(path, dpi=90)


def write_results(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """Write ``results.json``, ``results.csv`` (one row per episode) and ``results.png`` to ``out``.

    Returns:
        The three paths by kind (``"json"``, ``"csv"``, ``"plot"``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "results.json", "csv": out / "results.csv", "plot": out / "results.png"}
    data = {k: v for k, v in result.items() if k != "traces"}
    paths["json"].write_text(json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n")
    columns = ["seed", "episode", *(m.episode_key for m in METRICS), "length", "t_end", "progress", "reason"]
    with paths["csv"].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for r in result["episodes"]:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})
    _plot(result, paths["plot"])
    return paths


def build_parser() -> argparse.ArgumentParser:
    """The ``tpsm-eval`` argument parser."""
    p = argparse.ArgumentParser(
        prog="tpsm-eval",
        description="Evaluate a policy (the paper's analytic controller, a random policy or a trained "
        "stable-baselines3 model) on a bar-carrying environment.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {tpsm_envs.__version__}")
    p.add_argument("--env", required=True, help="planar, puma, or a full id such as tpsm_envs/PlanarBarCarry-v0")
    p.add_argument(
        "--policy",
        default="analytic",
        help="analytic | random | PATH.zip (PPO, SAC or TD3) | a tpsm-train run folder (its model.zip)",
    )
    p.add_argument("--episodes", type=int, default=5, help="episodes per seed (default: 5)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds (default: 0)")
    p.add_argument(
        "--out", required=True, help="output folder for results.json, results.csv, results.png (and videos/)"
    )
    p.add_argument(
        "--video",
        action="store_true",
        help="record the first episode of each seed to OUT/videos/ENV-seedN-episode-0.mp4 (needs moviepy)",
    )
    p.add_argument(
        "--action-mode",
        choices=ACTION_MODES,
        default=None,
        help="default: the model's own; speed for analytic and random",
    )
    p.add_argument("--backend", choices=("auto", "fast", "reference"), default="auto", help="engine (default: auto)")
    p.add_argument(
        "--deterministic",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="deterministic actions of a model (default: yes)",
    )
    p.add_argument("--max-episode-steps", type=int, default=None, help="time limit in steps (default: 1000)")
    p.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="environment arguments, e.g. disturbance_amplitude=2.0 (action_mode, max_episode_steps, "
        "backend and render_mode have their own options)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="do not print the table")
    return p


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    out = check_output_dir(args.out)  # before the episodes, not after them
    result = evaluate(
        args.policy,
        args.env,
        seeds=args.seeds,
        episodes=args.episodes,
        deterministic=args.deterministic,
        action_mode=args.action_mode,
        backend=args.backend,
        env_kwargs=parse_assignments(args.env_kwargs, "--env-kwargs"),
        max_episode_steps=args.max_episode_steps,
        video_dir=out / "videos" if args.video else None,
        progress=not args.no_progress,
    )
    paths = write_results(result, out)
    if not args.quiet:
        print(format_table(result))
        print(f"wrote {paths['json']}, {paths['csv']}, {paths['plot']}")
        if args.video:
            videos = sorted((out / "videos").glob("*-seed*-episode-*.mp4"))
            names = ", ".join(v.name for v in videos)
            print(f"wrote {len(videos)} video{'' if len(videos) == 1 else 's'} to {out / 'videos'}: {names}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tpsm-eval``; returns the exit status (2 on a user error, with one line on stderr)."""
    return cli_guard("tpsm-eval", _main, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
