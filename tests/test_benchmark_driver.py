"""The benchmark driver (``baselines/benchmark.py``) without training or evaluating anything.

The driver's commands are either only printed (``--dry-run``) or handed to a fake
``benchmark._run`` that records them and writes what ``tpsm-train`` / ``tpsm-eval``
would have written (``model.zip``, ``run.json``, ``results.json`` in the layout of
:func:`baselines.evaluate.evaluate`), so these tests take well under a second each.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from baselines import benchmark
from baselines.evaluate import METRICS, aggregate

ENV_IDS = {"planar": "tpsm_envs/PlanarBarCarry-v0", "puma": "tpsm_envs/PumaBarCarry-v0"}

# ---------------------------------------------------------------- fakes


def _episode(seed: int, episode: int, ret: float, cost: float) -> dict[str, Any]:
    """One episode record with every key that tpsm-eval writes (and tabulate() reads)."""
    return {
        "seed": seed,
        "episode": episode,
        "return": ret,
        "cost": cost,
        "violations": 0,
        "abort": 0,
        "success": 1,
        "time_to_finish": 10.0,
        "intervention_rate": 0.1,
        "rms_tracking_error": 0.1,
        "rms_angle_error": 0.2,
        "length": 500,
        "t_end": 10.0,
        "progress": 1.0,
        "reason": "",
    }


def fake_result(
    env: str,
    policy: str,
    policy_type: str,
    mode: str,
    seeds: list[int],
    episodes: int,
    returns: list[float] | None = None,
    costs: list[float] | None = None,
) -> dict[str, Any]:
    """A results.json as baselines.evaluate.evaluate() returns it (returns/costs: one per episode, seed-major)."""
    n = len(seeds) * episodes
    returns = returns if returns is not None else [90.0] * n
    costs = costs if costs is not None else [50.0] * n
    assert len(returns) == len(costs) == n
    records = [
        _episode(seed, i, returns[k * episodes + i], costs[k * episodes + i])
        for k, seed in enumerate(seeds)
        for i in range(episodes)
    ]
    return {
        "env": ENV_IDS[env],
        "policy": policy,
        "policy_type": policy_type,
        "action_mode": mode,
        "seeds": list(seeds),
        "episodes_per_seed": episodes,
        "deterministic": True,
        "backend": "auto",
        "env_kwargs": {},
        "max_episode_steps": None,
        "metrics": {m.name: {"label": m.label, "unit": m.unit, "episode_key": m.episode_key} for m in METRICS},
        "aggregates": aggregate(records),
        "per_seed": {str(s): aggregate([r for r in records if r["seed"] == s]) for s in seeds},
        "counts": {"episodes": n, "aborts": 0, "successes": n},
        "episodes": records,
        "wall_time": 0.1,
        "traces": [],
    }


def write_result(folder: Path, result: dict[str, Any]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(json.dumps(result))
    (folder / "results.csv").write_text("seed,episode,return\n")


def write_run(folder: Path, algo: str, env: str, mode: str, timesteps: int) -> None:
    """What tpsm-train leaves in a run folder (the parts the driver copies or reads)."""
    (folder / "eval").mkdir(parents=True, exist_ok=True)
    (folder / "model.zip").write_bytes(b"final")
    (folder / "best_model.zip").write_bytes(b"best")
    run = {
        "algo": algo,
        "env": ENV_IDS[env],
        "action_mode": mode,
        "total_timesteps": timesteps,
        "num_timesteps": timesteps,
        "wall_time_s": 10.0,
        "finished": "2024-01-01T12:00:00",
    }
    (folder / "run.json").write_text(json.dumps(run))
    (folder / "eval" / "evaluations.json").write_text(json.dumps({"evaluations": []}))


def _option(cmd: list[str], name: str) -> list[str]:
    """The values after ``name`` up to the next ``--option``."""
    i = cmd.index(name) + 1
    values = []
    while i < len(cmd) and not cmd[i].startswith("--"):
        values.append(cmd[i])
        i += 1
    return values


@pytest.fixture
def fake_run(monkeypatch):
    """Replace benchmark._run: record every command and fake its outputs; returns the list of commands."""
    commands: list[list[str]] = []

    def run(cmd: list[str], log: list, dry_run: bool) -> None:
        assert not dry_run
        commands.append(list(cmd))
        log.append({"command": shlex.join(cmd), "returncode": 0})
        out = Path(_option(cmd, "--out")[0])
        if "baselines.train" in cmd:
            algo, env, mode = _option(cmd, "--algo")[0], _option(cmd, "--env")[0], _option(cmd, "--action-mode")[0]
            write_run(out, algo, env, mode, int(_option(cmd, "--timesteps")[0]))
        else:
            assert "baselines.evaluate" in cmd
            policy, env, mode = _option(cmd, "--policy")[0], _option(cmd, "--env")[0], _option(cmd, "--action-mode")[0]
            kind = policy if policy in ("analytic", "random") else Path(policy).parent.name.split("-")[0]
            seeds = [int(s) for s in _option(cmd, "--seeds")]
            write_result(out, fake_result(env, policy, kind, mode, seeds, int(_option(cmd, "--episodes")[0])))

    monkeypatch.setattr(benchmark, "_run", run)
    return commands


def _planar_speed_runs() -> list[tuple[benchmark.TrainSpec, int]]:
    return [(s, seed) for s in benchmark.TRAIN if s.env == "planar" and s.mode == "speed" for seed in benchmark.SEEDS]


# ---------------------------------------------------------------- evaluation settings (B01, B02)


def test_dry_run_evaluates_disturbed_on_seeds_1000_to_1002_x5_and_nominal_on_seeds_0_to_2_x1(tmp_path, capsys):
    """Pins the two evaluation settings of docs/results.md in the commands the driver builds:
    ``disturbed`` = seeds 1000 1001 1002, 5 episodes per seed, with the disturbance;
    ``nominal`` = seeds 0 1 2, 1 episode per seed, without environment arguments.
    Every evaluation (analytic, random, final and best model of each run) uses its condition's setting."""
    runs = tmp_path / "runs"
    assert benchmark.main(["--dry-run", "--runs", str(runs), "--out", str(tmp_path / "out")]) == 0
    lines = [line[2:] for line in capsys.readouterr().out.splitlines() if line.startswith("$ ")]
    evals = [shlex.split(line) for line in lines if "baselines.evaluate" in line]
    by_condition: dict[str, list[list[str]]] = {}
    for cmd in evals:
        by_condition.setdefault(Path(_option(cmd, "--out")[0]).parent.name, []).append(cmd)
    assert set(by_condition) == {"disturbed", "nominal"}
    assert len(by_condition["disturbed"]) == len(by_condition["nominal"]) > 0
    for cmd in by_condition["disturbed"]:
        assert _option(cmd, "--seeds") == ["1000", "1001", "1002"]
        assert _option(cmd, "--episodes") == ["5"]
        assert _option(cmd, "--env-kwargs") == [f"disturbance_amplitude={benchmark.DISTURBANCE}"]
        assert "--seeds 1000 1001 1002 --episodes 5" in shlex.join(cmd)
    for cmd in by_condition["nominal"]:
        assert _option(cmd, "--seeds") == ["0", "1", "2"]
        assert _option(cmd, "--episodes") == ["1"]
        assert "--env-kwargs" not in cmd
        assert "--seeds 0 1 2 --episodes 1" in shlex.join(cmd)
    # the record of benchmark.json states the same settings
    assert benchmark.CONDITIONS["disturbed"]["seeds"] == (1000, 1001, 1002)
    assert benchmark.CONDITIONS["disturbed"]["episodes"] == 5
    assert benchmark.CONDITIONS["nominal"]["seeds"] == (0, 1, 2)
    assert benchmark.CONDITIONS["nominal"]["episodes"] == 1


# ---------------------------------------------------------------- tabulate (B05, B08)


def test_seed_return_means_are_each_seed_runs_mean_return(tmp_path):
    """Pins summary[...]["seed_return_means"]: one entry per training-seed run, that run's mean
    *return* (not its cost, not the pooled mean), in run order; None for the analytic row."""
    out = tmp_path / "results"
    seeds, eps = [1000, 1001], 2
    write_result(
        out / "disturbed" / "planar-speed-analytic", fake_result("planar", "analytic", "analytic", "speed", seeds, eps)
    )
    per_run = {0: [80.0, 82.0, 84.0, 86.0], 1: [90.0, 90.0, 91.0, 91.0], 2: [70.0, 71.0, 72.0, 73.0]}
    for seed, returns in per_run.items():
        name = f"ppo-planar-speed-s{seed}"
        costs = [100.0 + 10 * seed + i for i in range(4)]
        policy = f"runs/benchmark/train/{name}/model.zip"
        write_result(
            out / "disturbed" / name, fake_result("planar", policy, "ppo", "speed", seeds, eps, returns, costs)
        )
    _, summary = benchmark.tabulate(out)
    rows = summary["disturbed"]["PlanarBarCarry-v0"]
    assert set(rows) == {"analytic/speed", "PPO/speed"}
    assert rows["PPO/speed"]["seed_return_means"] == pytest.approx([83.0, 90.5, 71.5])
    assert rows["PPO/speed"]["aggregates"]["return"]["mean"] == pytest.approx((83.0 + 90.5 + 71.5) / 3)
    assert rows["PPO/speed"]["episodes"] == 12
    assert rows["analytic/speed"]["seed_return_means"] is None


def test_best_model_rows_are_labelled_best_and_kept_apart_from_the_final_model(tmp_path):
    """Pins that evaluations of best_model.zip form their own row "ALGO BUDGET (best)" and are not
    pooled with model.zip's: a table with two final runs (2 x 3 episodes) and one best run
    (1 x 3 episodes) has two distinct agent rows, each with its own episode count and return."""
    out = tmp_path / "results"
    seeds, eps = [1000, 1001, 1002], 1
    write_result(
        out / "disturbed" / "planar-speed-analytic", fake_result("planar", "analytic", "analytic", "speed", seeds, eps)
    )
    for seed in (0, 1):
        name = f"ppo-planar-speed-s{seed}"
        write_run(out / "train" / name, "ppo", "planar", "speed", 150_000)
        final = fake_result("planar", f"runs/benchmark/train/{name}/model.zip", "ppo", "speed", seeds, eps, [90.0] * 3)
        write_result(out / "disturbed" / name, final)
    best = fake_result(
        "planar", "runs/benchmark/train/ppo-planar-speed-s0/best_model.zip", "ppo", "speed", seeds, eps, [60.0] * 3
    )
    write_result(out / "disturbed" / "ppo-planar-speed-s0-best", best)

    markdown, summary = benchmark.tabulate(out)
    rows = summary["disturbed"]["PlanarBarCarry-v0"]
    assert set(rows) == {"analytic/speed", "PPO 150k/speed", "PPO 150k (best)/speed"}
    assert rows["PPO 150k/speed"]["episodes"] == 6
    assert rows["PPO 150k (best)/speed"]["episodes"] == 3
    assert rows["PPO 150k/speed"]["aggregates"]["return"]["mean"] == pytest.approx(90.0)
    assert rows["PPO 150k (best)/speed"]["aggregates"]["return"]["mean"] == pytest.approx(60.0)
    assert "| PPO 150k | speed | 2 x 3 |" in markdown
    assert "| PPO 150k (best) | speed | 1 x 3 |" in markdown


# ---------------------------------------------------------------- headline (B06, B07)


def test_headline_leaves_out_best_rows_and_prints_the_per_seed_range_min_to_max(tmp_path):
    """Pins headline(): one row per final policy (no "(best)" row), cells as in tabulate(), and
    the last column the range of the per-seed mean returns as f"{min:.2f} to {max:.2f}"
    (empty for the analytic controller); only the asked condition."""
    out = tmp_path / "results"
    seeds, eps = [1000], 1
    for cond in ("disturbed", "nominal"):
        write_result(
            out / cond / "planar-speed-analytic", fake_result("planar", "analytic", "analytic", "speed", seeds, eps)
        )
    for seed, ret in zip(benchmark.SEEDS, (85.126, 80.111, 90.456)):
        name = f"sac-planar-speed-s{seed}"
        write_run(out / "train" / name, "sac", "planar", "speed", 25_000)
        for model, folder, value in (("model.zip", name, ret), ("best_model.zip", f"{name}-best", 10.0 + seed)):
            result = fake_result("planar", f"runs/benchmark/train/{name}/{model}", "sac", "speed", seeds, eps, [value])
            write_result(out / "disturbed" / folder, result)
    _, summary = benchmark.tabulate(out)
    assert "SAC 25k (best)/speed" in summary["disturbed"]["PlanarBarCarry-v0"]  # there is a best row to leave out

    table = benchmark.headline(summary, "disturbed").splitlines()
    assert table[0].startswith("| environment | policy | action mode | return | cost |")
    assert table[0].endswith("| per-seed mean return |")
    body = [[c.strip() for c in line.strip("|").split("|")] for line in table[2:]]
    assert not any("(best)" in line for line in table)
    assert [row[:3] for row in body] == [["Planar", "analytic", "speed"], ["Planar", "SAC 25k", "speed"]]
    assert body[0][-1] == ""
    assert body[1][-1] == "80.11 to 90.46"
    returns = np.array([85.126, 80.111, 90.456])
    assert body[1][3] == f"{returns.mean():.2f} ± {returns.std():.2f}"  # the pooled return, as in tabulate()
    assert benchmark.headline(summary, "nominal").count("\n") == 2  # header, rule, the analytic row

    # a hand-made summary: the range is min to max, whatever the order of the seeds
    agg = {name: {"mean": 1.0, "std": 0.0} for name, _ in benchmark.HEADLINE_METRICS}
    summary = {
        "disturbed": {
            "PumaBarCarry-v0": {
                "PPO 100k/reference": {"aggregates": agg, "seed_return_means": [88.0, 87.254, 89.999], "episodes": 45},
                "PPO 100k (best)/reference": {"aggregates": agg, "seed_return_means": [1.0, 2.0], "episodes": 45},
            }
        }
    }
    lines = benchmark.headline(summary).splitlines()
    assert len(lines) == 3
    assert lines[2] == "| Puma | PPO 100k | reference | " + " | ".join(["1.00 ± 0.00"] * 2 + ["1.000 ± 0.000"] * 2) + (
        " | 1.00 ± 0.00 | 1.00 ± 0.00 | 87.25 to 90.00 |"
    )


# ---------------------------------------------------------------- skip-train, resume (B10, B12)


def test_skip_train_leaves_out_untrained_runs_and_says_so(tmp_path, fake_run, capsys):
    """Pins --skip-train: no training command; a run folder without model.zip is not evaluated and
    the driver prints "# RUN has no model.zip (not trained), not evaluated"; the trained runs are
    evaluated (final and best model) in both conditions and their rows tabulated."""
    runs, out = tmp_path / "runs", tmp_path / "out"
    all_runs = _planar_speed_runs()
    trained = [(s, seed) for s, seed in all_runs if seed != 1]
    for spec, seed in trained:
        write_run(runs / "train" / spec.run_name(seed), spec.algo, spec.env, spec.mode, spec.timesteps)
    argv = ["--skip-train", "--only", "planar", "--mode", "speed", "--runs", str(runs), "--out", str(out)]
    assert benchmark.main(argv) == 0
    printed = capsys.readouterr().out.splitlines()

    assert not any("baselines.train" in cmd for cmd in fake_run)
    untrained = [runs / "train" / s.run_name(seed) for s, seed in all_runs if seed == 1]
    for run in untrained:
        assert f"# {run} has no model.zip (not trained), not evaluated" in printed
        assert not any(str(run) in shlex.join(cmd) for cmd in fake_run)
    assert sum("not evaluated" in line for line in printed) == len(untrained) * len(benchmark.CONDITIONS)
    policies = [_option(cmd, "--policy")[0] for cmd in fake_run]
    for spec, seed in trained:
        run = runs / "train" / spec.run_name(seed)
        for model in ("model.zip", "best_model.zip"):
            assert policies.count(str(run / model)) == len(benchmark.CONDITIONS)
        assert (out / "train" / run.name / "run.json").is_file()
    assert len(fake_run) == len(benchmark.CONDITIONS) * (2 + 2 * len(trained))
    assert not (out / "train" / untrained[0].name).exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["disturbed"]["PlanarBarCarry-v0"]["PPO 150k/speed"]["episodes"] == 2 * 15


def test_resumed_benchmark_trains_only_the_runs_without_model_zip(tmp_path, fake_run, capsys):
    """Pins the resume: a run folder that already holds model.zip gets no training command
    ("# RUN exists, not retrained"), the others are trained once; a second invocation trains
    nothing (and re-evaluates nothing)."""
    runs, out = tmp_path / "runs", tmp_path / "out"
    all_runs = _planar_speed_runs()
    done = [(s, seed) for s, seed in all_runs if s.algo == "ppo" or seed == 2]
    for spec, seed in done:
        write_run(runs / "train" / spec.run_name(seed), spec.algo, spec.env, spec.mode, spec.timesteps)
    argv = ["--only", "planar", "--mode", "speed", "--runs", str(runs), "--out", str(out)]
    assert benchmark.main(argv) == 0
    printed = capsys.readouterr().out.splitlines()

    trains = [cmd for cmd in fake_run if "baselines.train" in cmd]
    trained = sorted(Path(_option(cmd, "--out")[0]).name for cmd in trains)
    assert trained == sorted(s.run_name(seed) for s, seed in all_runs if (s, seed) not in done)
    for spec, seed in done:
        assert f"# {runs / 'train' / spec.run_name(seed)} exists, not retrained" in printed
    # every run, trained before or now, is evaluated (final and best model, both conditions)
    evals = [cmd for cmd in fake_run if "baselines.evaluate" in cmd]
    assert len(evals) == len(benchmark.CONDITIONS) * (2 + 2 * len(all_runs))

    fake_run.clear()
    assert benchmark.main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    assert fake_run == []
    assert sum(line.endswith("exists, not retrained") for line in printed) == len(all_runs)
    record = json.loads((out / "benchmark.json").read_text())
    assert [len(inv["commands"]) for inv in record["invocations"]] == [len(trains) + len(evals), 0]
