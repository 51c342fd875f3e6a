"""The driver behind ``docs/results.md``: train every agent, evaluate every policy, tabulate.

::

    nice -n 10 python -m baselines.benchmark                 # everything (about 2 h on one core)
    python -m baselines.benchmark --dry-run                  # print the commands only
    python -m baselines.benchmark --only planar              # train and evaluate the planar agents
    python -m baselines.benchmark --skip-train --only puma   # evaluate the existing PUMA models
    python -m baselines.benchmark --only puma --mode reference  # the PUMA reference-mode agents only
    python -m baselines.benchmark --tables-only              # rebuild tables.md / summary.json

Every step is a ``tpsm-train`` / ``tpsm-eval`` command (printed, and recorded
in ``docs/results/benchmark.json``), run one at a time. A training whose run
folder already holds ``model.zip`` is not repeated, so an interrupted
benchmark resumes where it stopped; with ``--skip-train`` a run that was
never trained is left out of the evaluation (and said so). Every command's
record carries the git commit and the uncommitted changes of the package at
the time it ran, since a long benchmark can span commits.

Training (:data:`TRAIN`): PPO and SAC on both environments in ``"speed"`` and
in ``"reference"`` mode, and SAC in ``"speed"`` mode once more with a longer
budget (``-60k``), seeds :data:`SEEDS`, with the random
disturbance of :data:`DISTURBANCE` (so that episodes differ); the budgets are
in :data:`TRAIN`. Evaluation (:data:`CONDITIONS`): every trained model, the
analytic controller and the random policy, on the same episodes, under the
disturbance (``disturbed``) and in the paper's setting (``nominal``: no
disturbance, the start of the paper; deterministic, so one episode per seed).
Outputs: ``docs/results/CONDITION/ENV-MODE-POLICY/results.{json,csv}`` (analytic, random)
and ``docs/results/CONDITION/ALGO-ENV-MODE[-60k]-sSEED[-best]/results.{json,csv}`` (agents),
``docs/results/train/RUN/{run.json,evaluations.json}``,
``docs/results/tables.md``, ``docs/results/headline.md`` (:func:`headline`)
and ``docs/results/summary.json``; models and
logs stay in ``--runs`` (default ``runs/benchmark``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.common import BaselinesError, cli_guard
from baselines.evaluate import METRICS
from baselines.train import EVALUATIONS
from tpsm_envs._paths import check_output_dir

__all__ = ["CONDITIONS", "DISTURBANCE", "SEEDS", "TRAIN", "headline", "main", "tabulate"]

#: Training seeds of every agent.
SEEDS = (0, 1, 2)
#: Amplitude of the random sinusoidal joint-acceleration disturbance d_c of training and of
#: the ``disturbed`` evaluation [rad/s^2] (eq. 5; frequencies 0.2-2 Hz, random phases).
DISTURBANCE = 2.0


@dataclass(frozen=True)
class TrainSpec:
    """One trained agent (for each seed)."""

    algo: str
    env: str
    mode: str
    timesteps: int
    #: Suffix of the run names, to tell a second budget of the same agent apart.
    tag: str = ""

    def run_name(self, seed: int) -> str:
        return f"{self.algo}-{self.env}-{self.mode.replace('+', '-')}{self.tag}-s{seed}"


#: The agents and their budgets [timesteps], in the order they are trained (about 1 h 45 min on one core).
TRAIN: tuple[TrainSpec, ...] = (
    TrainSpec("ppo", "planar", "speed", 150_000),
    TrainSpec("sac", "planar", "speed", 25_000),
    TrainSpec("ppo", "puma", "speed", 100_000),
    TrainSpec("sac", "puma", "speed", 25_000),
    TrainSpec("ppo", "planar", "reference", 150_000),
    TrainSpec("ppo", "puma", "reference", 100_000),
    TrainSpec("sac", "planar", "reference", 25_000),
    TrainSpec("sac", "puma", "reference", 25_000),
    # A longer budget for SAC in speed mode, where 25k steps leave it short of the analytic speed.
    TrainSpec("sac", "planar", "speed", 60_000, tag="-60k"),
    TrainSpec("sac", "puma", "speed", 60_000, tag="-60k"),
)

#: Evaluation conditions: environment arguments, seeds, episodes per seed.
CONDITIONS: dict[str, dict[str, Any]] = {
    "disturbed": {"env_kwargs": {"disturbance_amplitude": DISTURBANCE}, "seeds": (1000, 1001, 1002), "episodes": 5},
    "nominal": {"env_kwargs": {}, "seeds": (0, 1, 2), "episodes": 1},
}

#: The metrics in the tables, by name (see :data:`baselines.evaluate.METRICS`).
TABLE_METRICS = (
    "return",
    "cost",
    "violations",
    "aborts",
    "success_rate",
    "time_to_finish",
    "intervention_rate",
    "rms_tracking_error",
)


def _run(cmd: list[str], log: list[dict[str, Any]], dry_run: bool) -> None:
    """Run one command (or print it), recording it and its wall time."""
    text = shlex.join(cmd)
    print(f"$ {text}", flush=True)
    if dry_run:
        return
    start = time.perf_counter()
    proc = subprocess.run(cmd, check=False)
    log.append(
        {
            "command": text,
            "wall_time_s": round(time.perf_counter() - start, 1),
            "returncode": proc.returncode,
            **_git_state(),
        }
    )
    if proc.returncode != 0:
        raise SystemExit(f"benchmark: command failed ({proc.returncode}): {text}")


def _cli(module: str) -> list[str]:
    return [sys.executable, "-m", module]


def _eval_cmd(policy: str, env: str, mode: str, condition: str, out: Path) -> list[str]:
    cond = CONDITIONS[condition]
    cmd = [*_cli("baselines.evaluate"), "--env", env, "--policy", policy, "--action-mode", mode]
    cmd += ["--seeds", *map(str, cond["seeds"]), "--episodes", str(cond["episodes"]), "--out", str(out)]
    if cond["env_kwargs"]:
        cmd += ["--env-kwargs", *(f"{k}={v}" for k, v in cond["env_kwargs"].items())]
    return [*cmd, "--no-progress"]


def _evaluate(
    policy: str, env: str, mode: str, cond: str, dst: Path, copy_to: Path, log: list, args: argparse.Namespace
) -> None:
    """One ``tpsm-eval`` run into ``dst`` (skipped when done before, unless ``--force-eval``), copied to the docs."""
    if (dst / "results.json").is_file() and not args.force_eval:
        print(f"# {dst} exists, not re-evaluated", flush=True)
    else:
        _run(_eval_cmd(policy, env, mode, cond, dst), log, args.dry_run)
    if not args.dry_run:
        _copy_results(dst, copy_to)


def _copy_results(src: Path, dst: Path) -> None:
    """``results.json`` (re-written compactly, to keep the committed results small) and ``results.csv``."""
    dst.mkdir(parents=True, exist_ok=True)
    _copy_json(src / "results.json", dst / "results.json")
    shutil.copy2(src / "results.csv", dst / "results.csv")


def _copy_json(src: Path, dst: Path) -> None:
    dst.write_text(json.dumps(json.loads(src.read_text()), separators=(",", ":")) + "\n")


def tabulate(results: Path) -> tuple[str, dict[str, Any]]:
    """The markdown tables of every condition and environment from ``results/CONDITION/*/results.json``.

    A row pools the episodes of all its seeds (mean ± std over episodes and
    seeds); for trained agents the seeds are the training seeds, each model
    evaluated on the same episodes as the analytic controller.

    Returns:
        ``(markdown, summary)``; ``summary[condition][env][row]`` has the
        pooled mean, std and, for agents, the std of the per-seed means.
    """
    from baselines.evaluate import aggregate

    labels = {m.name: m for m in METRICS}
    md: list[str] = []
    summary: dict[str, Any] = {}
    for cond in CONDITIONS:
        folder = results / cond
        if not folder.is_dir():
            continue
        groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
        for path in sorted(folder.glob("*/results.json")):
            data = json.loads(path.read_text())
            env = data["env"].rsplit("/", 1)[-1]
            groups.setdefault((env, data["action_mode"], _row_label(data, results)), []).append(data)
        order = {"analytic": 0, "random": 1, "PPO": 2, "SAC": 3, "TD3": 4}
        for env in sorted({k[0] for k in groups}):
            header = ["policy", "action mode", "seeds x episodes"]
            header += [labels[m].label + (f" [{labels[m].unit}]" if labels[m].unit else "") for m in TABLE_METRICS]
            md += [f"### {env}, {cond}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            rows = sorted(
                (k for k in groups if k[0] == env),
                key=lambda k: (k[1] != "speed", k[1], order.get(k[2].split()[0], 9), k[2]),
            )
            for key in rows:
                runs = groups[key]
                episodes = [
                    {**r, "time_to_finish": np.nan if r["time_to_finish"] is None else r["time_to_finish"]}
                    for d in runs
                    for r in d["episodes"]
                ]
                agg = aggregate(episodes)
                if key[2] not in (
                    "analytic",
                    "random",
                ):  # a trained agent: one run per training seed, each on the same episodes
                    size = f"{len(runs)} x {len(episodes) // len(runs)}"
                else:  # analytic or random: one run over the evaluation seeds
                    size = f"{len(runs[0]['seeds'])} x {runs[0]['episodes_per_seed']}"
                cells = [key[2], key[1], size]
                for m in TABLE_METRICS:
                    a = agg[m]
                    fmt = labels[m].fmt
                    cells.append("-" if a["mean"] is None else f"{a['mean']:{fmt}} ± {a['std']:{fmt}}")
                md.append("| " + " | ".join(cells) + " |")
                seed_means = [d["aggregates"]["return"]["mean"] for d in runs] if len(runs) > 1 else None
                summary.setdefault(cond, {}).setdefault(env, {})[f"{key[2]}/{key[1]}"] = {
                    "aggregates": agg,
                    "seed_return_means": seed_means,
                    "episodes": len(episodes),
                }
            md.append("")
    budget = _budget_table(results / "train")
    if budget:
        md = [*budget, "", *md]
    return "\n".join(md), summary


#: The columns of :func:`headline`: metric name, column label.
HEADLINE_METRICS = (
    ("return", "return"),
    ("cost", "cost"),
    ("intervention_rate", "intervention rate"),
    ("time_to_finish", "time to finish [s]"),
    ("violations", "violations [steps]"),
    ("success_rate", "success"),
)


def headline(summary: dict[str, Any], condition: str = "disturbed") -> str:
    """A compact markdown table of one condition: every environment, the final models only.

    Rows: the analytic controller, the random policy and each agent, by
    action mode; cells ``mean ± std`` over seeds x episodes as in
    :func:`tabulate`, plus the range of the agents' per-seed mean returns.
    """
    cols = ["environment", "policy", "action mode", *(label for _, label in HEADLINE_METRICS), "per-seed mean return"]
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    fmts = {m.name: m.fmt for m in METRICS}
    for env, rows in sorted(summary.get(condition, {}).items()):
        for key, row in rows.items():
            policy, mode = key.rsplit("/", 1)
            if policy.endswith("(best)"):
                continue
            cells = [env.split("BarCarry")[0], policy, mode]
            for name, _ in HEADLINE_METRICS:
                a = row["aggregates"][name]
                cells.append("-" if a["mean"] is None else f"{a['mean']:{fmts[name]}} ± {a['std']:{fmts[name]}}")
            seeds = row.get("seed_return_means")
            cells.append(f"{min(seeds):.2f} to {max(seeds):.2f}" if seeds else "")
            md.append("| " + " | ".join(cells) + " |")
    return "\n".join(md)


def _row_label(data: dict[str, Any], results: Path) -> str:
    """``analytic``, ``random``, or ``ALGO BUDGET`` (e.g. ``PPO 150k``), `` (best)`` for a best model."""
    if data["policy_type"] in ("analytic", "random"):
        return data["policy_type"]
    model = Path(data["policy"])
    run = results / "train" / model.parent.name / "run.json"
    budget = f" {json.loads(run.read_text())['total_timesteps'] // 1000}k" if run.is_file() else ""
    return data["policy_type"].upper() + budget + (" (best)" if model.name == "best_model.zip" else "")


def _budget_table(folder: Path) -> list[str]:
    """Markdown rows of the training budget: timesteps, wall time and date per run, from each ``run.json``.

    One row per algorithm, environment, action mode and budget (``total_timesteps``).
    """
    groups: dict[tuple[str, str, str, int], list[dict[str, Any]]] = {}
    for path in sorted(folder.glob("*/run.json")):
        run = json.loads(path.read_text())
        key = (run["algo"], run["env"].rsplit("/", 1)[-1], run["action_mode"], int(run["total_timesteps"]))
        groups.setdefault(key, []).append(run)
    if not groups:
        return []
    rows = [
        "### Training budget",
        "",
        "| algorithm | environment | action mode | seeds | timesteps per run | wall time per run [s] | steps/s "
        "| finished (UTC) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    total = 0.0
    for (algo, env, mode, _), runs in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][2], kv[0][0], kv[0][3])):
        wall = np.array([r["wall_time_s"] for r in runs])
        steps = np.array([r["num_timesteps"] for r in runs])
        total += float(wall.sum())
        done = sorted(str(r.get("finished", "")) for r in runs)
        when = f"{done[0][:16].replace('T', ' ')} to {done[-1][11:16]}" if done[0] else "-"
        rows.append(
            f"| {algo.upper()} | {env} | {mode} | {len(runs)} | {int(steps.mean()):,} | "
            f"{wall.mean():.0f} (min {wall.min():.0f}, max {wall.max():.0f}) | {np.mean(steps / wall):.0f} | {when} |"
        )
    rows += ["", f"Total training wall time: {total / 60:.0f} min on one core."]
    return rows


def _machine() -> dict[str, Any]:
    from tpsm_envs._machine import cpu_name

    return {"cpu": cpu_name(), "cores": os.cpu_count(), "python": platform.python_version(), **_git_state()}


#: The folders whose uncommitted changes :func:`_git_state` reports (they change what is measured).
GIT_PATHS = ("tpsm_envs", "baselines", "configs")


def _git_state() -> dict[str, Any]:
    """``{"git_commit": HEAD, "git_dirty": [changed files of GIT_PATHS]}`` ("" and [] outside a repository)."""

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], capture_output=True, text=True, check=False).stdout
        except OSError:
            return ""

    dirty = [line[3:] for line in git("status", "--porcelain", "--", *GIT_PATHS).splitlines() if line[3:]]
    return {"git_commit": git("rev-parse", "HEAD").strip(), "git_dirty": dirty}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); a bad argument is one line and exit status 2."""
    return cli_guard("python -m baselines.benchmark", _main, argv)


def _main(argv: Sequence[str] | None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m baselines.benchmark", description=__doc__.splitlines()[0].replace("``", "")
    )
    import tpsm_envs

    p.add_argument("--version", action="version", version=f"%(prog)s {tpsm_envs.__version__}")
    p.add_argument("--runs", default="runs/benchmark", help="folder of the models and logs (default: runs/benchmark)")
    p.add_argument("--out", default="docs/results", help="folder of the committed results (default: docs/results)")
    p.add_argument("--only", choices=("planar", "puma"), default=None, help="one environment only")
    p.add_argument(
        "--mode",
        choices=("speed", "reference", "speed+reference"),
        default=None,
        help="one action mode only (agents and the analytic/random rows of that mode)",
    )
    p.add_argument("--skip-train", action="store_true", help="evaluate the existing models only")
    p.add_argument("--force-eval", action="store_true", help="re-run evaluations that exist already")
    p.add_argument("--tables-only", action="store_true", help="only rebuild tables.md and summary.json")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = p.parse_args(argv)
    runs, out = Path(args.runs), Path(args.out)
    if args.tables_only:
        if not out.is_dir():
            raise BaselinesError(f"--out: {str(out)!r} is not a folder of results, so there is nothing to tabulate")
    elif not args.dry_run:  # before the first training or evaluation, not after them
        check_output_dir(out, "--out")
        check_output_dir(runs, "--runs")
    log: list[dict[str, Any]] = []
    envs = [args.only] if args.only else ["planar", "puma"]
    started = time.perf_counter()
    if not args.tables_only:
        specs = [s for s in TRAIN if s.env in envs and (args.mode is None or s.mode == args.mode)]
        if not args.skip_train:
            for spec in specs:
                for seed in SEEDS:
                    run_dir = runs / "train" / spec.run_name(seed)
                    if (run_dir / "model.zip").is_file():
                        print(f"# {run_dir} exists, not retrained", flush=True)
                        continue
                    cmd = [*_cli("baselines.train"), "--algo", spec.algo, "--env", spec.env]
                    cmd += ["--action-mode", spec.mode, "--seed", str(seed), "--timesteps", str(spec.timesteps)]
                    cmd += ["--set", f"env_kwargs.disturbance_amplitude={DISTURBANCE}"]
                    _run([*cmd, "--out", str(run_dir), "--no-progress"], log, args.dry_run)
        for cond in CONDITIONS:
            for env in envs:
                modes = [args.mode] if args.mode else sorted({s.mode for s in specs if s.env == env} | {"speed"})
                for mode in modes:
                    tag = mode.replace("+", "-")
                    for policy in ("analytic", "random"):
                        name = f"{env}-{tag}-{policy}"
                        _evaluate(policy, env, mode, cond, runs / "eval" / cond / name, out / cond / name, log, args)
                for spec in (s for s in specs if s.env == env):
                    for seed in SEEDS:
                        run = runs / "train" / spec.run_name(seed)
                        if not (run / "model.zip").is_file() and args.skip_train and not args.dry_run:
                            print(f"# {run} has no model.zip (not trained), not evaluated", flush=True)
                            continue
                        for model, name in (
                            (run / "model.zip", run.name),
                            (run / "best_model.zip", f"{run.name}-best"),
                        ):
                            dst = runs / "eval" / cond / name
                            _evaluate(str(model), env, spec.mode, cond, dst, out / cond / name, log, args)
                        if not args.dry_run:
                            train_dst = out / "train" / run.name
                            train_dst.mkdir(parents=True, exist_ok=True)
                            shutil.copy2(run / "run.json", train_dst / "run.json")
                            _copy_json(run / EVALUATIONS, train_dst / Path(EVALUATIONS).name)
    if args.dry_run:
        return 0
    markdown, summary = tabulate(out)
    (out / "tables.md").write_text(markdown + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    (out / "headline.md").write_text(
        "\n\n".join(f"### {cond}\n\n{headline(summary, cond)}" for cond in CONDITIONS if cond in summary) + "\n"
    )
    record_path = out / "benchmark.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {"invocations": []}
    record.update(
        {
            "seeds": list(SEEDS),
            "disturbance_amplitude": DISTURBANCE,
            "train": [s.__dict__ for s in TRAIN],
            "conditions": {k: {**v, "seeds": list(v["seeds"])} for k, v in CONDITIONS.items()},
            "machine": _machine(),
        }
    )
    record["invocations"].append(
        {
            "argv": list(sys.argv[1:] if argv is None else argv),
            "wall_time_s": round(time.perf_counter() - started, 1),
            "commands": log,
        }
    )
    record_path.write_text(json.dumps(record, indent=1) + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
