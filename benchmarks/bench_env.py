"""Environment steps per second, each environment at its default settings.

Usage::

    python benchmarks/bench_env.py                 # the available engine ("auto")
    python benchmarks/bench_env.py --backend reference --seconds 3

Runs on one core (the process is pinned to one CPU where the OS allows it and
BLAS threads are limited to one). Prints a table and writes
``benchmarks/results/env.json``. For each environment it times ``env.step`` with
random actions (drawn before the clock starts) and, on the same number of
steps, the bare engine calls of those steps as the environment makes them (the
compiled engine without a StepSummary), so the Python overhead of the
environment per step is reported too. Each measurement is repeated
``--repeats`` times and the median reported; besides wall time it records the
process's CPU time (``time.thread_time``), which excludes the time the process
waits for the core on a shared machine, and the load average before and after.
Targets with the compiled engine (issue 4): >= 10,000 steps/s (planar) and
>= 2,000 steps/s (PUMA).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import tpsm_envs  # noqa: E402
from tpsm_envs._machine import cpu_name, pin_one_core  # noqa: E402
from tpsm_envs.envs import ENV_IDS  # noqa: E402

TARGETS = {"tpsm_envs/PlanarBarCarry-v0": 10_000, "tpsm_envs/PumaBarCarry-v0": 2_000}
RESULTS = Path(__file__).resolve().parent / "results" / "env.json"


def bench(env_id: str, backend: str, seconds: float, max_steps: int, seed: int = 0) -> dict:
    """Time ``env.step`` and the bare engine for one environment.

    Args:
        env_id: Registered id.
        backend: Engine backend.
        seconds: Time budget of the ``env.step`` loop [s].
        max_steps: Most steps timed.
        seed: Seed of the reset and of the actions.

    Returns:
        A JSON-ready dict of the measurements.
    """
    env = gym.make(env_id, backend=backend).unwrapped  # no wrappers: the environment itself
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(max_steps)]
    env.reset(seed=seed)
    env.step(actions[0])  # warm-up (a compiled engine may compile here)
    env.reset(seed=seed)
    steps = 0
    start, cpu_start = time.perf_counter(), time.thread_time()
    deadline = start + seconds
    episodes = 1
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        steps += 1
        if terminated or truncated:
            env.reset()
            episodes += 1
        if steps % 16 == 0 and time.perf_counter() > deadline:
            break
    step_time, step_cpu = time.perf_counter() - start, time.thread_time() - cpu_start
    # The same steps without the environment around the engine.
    env.reset(seed=seed)
    commands = [env._command(a)[0] for a in actions[:steps]]
    eng = env.engine
    ticks = env.ticks_per_step
    # The engine as the environment calls it: the compiled one without a StepSummary
    # (env.step reads its summary row), the reference one through advance.
    advance_only = getattr(eng, "_advance_only", None)
    s_end = env._s_end
    start, cpu_start = time.perf_counter(), time.thread_time()
    for c in commands:
        if advance_only is not None:
            advance_only(ticks, c.speed, c.offset, None, True)
            ended = eng.aborted or eng.s >= s_end
        else:
            summary = eng.advance(ticks, c.speed, c.offset, until_stopped=True)
            ended = summary.finished or summary.aborted
        if ended:
            eng.reset()
    run_time, run_cpu = time.perf_counter() - start, time.thread_time() - cpu_start
    env.close()
    rate = steps / step_time
    return {
        "env_id": env_id,
        "backend": eng.backend,
        "steps": steps,
        "episodes": episodes,
        "ticks_per_step": ticks,
        "seconds": step_time,
        "steps_per_s": rate,
        "us_per_step": 1e6 * step_time / steps,
        "engine_us_per_step": 1e6 * run_time / steps,
        "env_overhead_us_per_step": 1e6 * (step_time - run_time) / steps,
        "us_per_tick": 1e6 * run_time / (steps * ticks),
        "cpu_steps_per_s": steps / step_cpu,
        "cpu_us_per_step": 1e6 * step_cpu / steps,
        "cpu_engine_us_per_step": 1e6 * run_cpu / steps,
        "cpu_env_overhead_us_per_step": 1e6 * (step_cpu - run_cpu) / steps,
        "target_steps_per_s": TARGETS.get(env_id),
        "meets_target": bool(rate >= TARGETS.get(env_id, 0)),
    }


def median_of(runs: list[dict]) -> dict:
    """The median of each measured figure over repeated runs (``runs`` keeps every run's)."""
    row = dict(runs[0])
    for key, value in runs[0].items():
        if isinstance(value, float):
            row[key] = statistics.median(r[key] for r in runs)
    row["meets_target"] = bool(row["steps_per_s"] >= (row["target_steps_per_s"] or 0))
    row["repeats"] = len(runs)
    row["runs"] = [{k: r[k] for k in ("steps", "steps_per_s", "cpu_steps_per_s", "us_per_step")} for r in runs]
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", default="auto", choices=("auto", "fast", "reference"))
    parser.add_argument("--seconds", type=float, default=5.0, help="time budget per environment [s]")
    parser.add_argument("--max-steps", type=int, default=100_000, help="most steps per environment")
    parser.add_argument("--repeats", type=int, default=3, help="runs per environment (the median is reported)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output")
    args = parser.parse_args(argv)
    pinned = pin_one_core()
    load_before = os.getloadavg()
    rows = [
        median_of([bench(env_id, args.backend, args.seconds, args.max_steps) for _ in range(args.repeats)])
        for env_id in ENV_IDS
    ]
    load_after = os.getloadavg()
    head = f"{'environment':32} {'engine':9} {'steps/s':>9} {'target':>7} {'us/step':>9} {'engine us':>10} "
    head += f"{'env us':>7} {'ticks':>6} {'us/tick':>8} {'CPU steps/s':>12} {'CPU env us':>11}"
    print(head)
    for r in rows:
        print(
            f"{r['env_id']:32} {r['backend']:9} {r['steps_per_s']:9.1f} {r['target_steps_per_s']:7d} "
            f"{r['us_per_step']:9.1f} {r['engine_us_per_step']:10.1f} {r['env_overhead_us_per_step']:7.1f} "
            f"{r['ticks_per_step']:6d} {r['us_per_tick']:8.2f} {r['cpu_steps_per_s']:12.1f} "
            f"{r['cpu_env_overhead_us_per_step']:11.1f}"
        )
    print(f"median of {args.repeats} runs; load average (1, 5, 15 min) {load_before} before, {load_after} after")
    out = {
        "results": rows,
        "load_average_before": load_before,
        "load_average_after": load_after,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu": cpu_name(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "gymnasium": gym.__version__,
            "tpsm_envs": tpsm_envs.__version__,
            "pinned": pinned,
        },
        "command": " ".join(["python benchmarks/bench_env.py", *(sys.argv[1:] if argv is None else argv)]),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
