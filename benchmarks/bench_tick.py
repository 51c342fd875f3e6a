"""Cost of one supervisor-plus-plant tick: the NumPy reference against the compiled fast path.

Prints one table and writes the same figures to a JSON file::

    /work/venv/bin/python benchmarks/bench_tick.py            # -> benchmarks/results/tick.json
    /work/venv/bin/python benchmarks/bench_tick.py --quick    # fewer repeats
    taskset -c 0 /work/venv/bin/python benchmarks/bench_tick.py   # on one core of a shared machine

For each scenario (the paper's runs, default parameters):

* reference us/tick: median over ``--repeats`` runs of the first
  ``--ref-ticks`` ticks with :class:`~tpsm_envs.engine.ReferenceEngine`;
* fast us/tick: median over ``--repeats`` runs of the same ticks with
  :class:`~tpsm_envs.fast.FastEngine` (compiled beforehand), and the speed-up;
* fast whole-run us/tick: median over ``--fast-repeats`` runs of the whole paper
  run with ``FastEngine.run`` (no recording): the figure the targets of issue 3
  (<= 1.2 us 3R, <= 5 us PUMA, the paper's compiled-C figures) are checked on,
  besides the segment;
* fast full run: median wall time of the whole paper run through
  :func:`tpsm_envs.simulate` (recording every tick), and its us/tick.

Each figure is also given in CPU time of the process (``time.thread_time``;
``cpu_*`` keys), which on a shared machine excludes the time spent waiting for
a core, and the JSON records the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import tpsm_envs
from tpsm_envs import scenarios
from tpsm_envs._machine import cpu_name
from tpsm_envs.engine import ReferenceEngine
from tpsm_envs.fast import FastEngine

#: Ticks of the reference segment per scenario (~1 s of reference time each).
REF_TICKS = {"planar": 2000, "puma": 1200}
#: Issue 3's targets [us per tick]: the paper's compiled C-MEX figures (Appendix).
TARGET_US = {"planar": 1.2, "puma": 5.0}
#: More ticks than either whole paper run (12,416 and 50,125): run() stops at the path's end.
WHOLE_RUN = 200_000


def _per_tick(engine_cls, sc, ticks: int, repeats: int) -> tuple[float, float]:
    """Median wall and CPU time per tick [us] of ``ticks`` ticks from the start."""
    eng = engine_cls(sc)
    times, cpu = [], []
    for _ in range(repeats):
        eng.reset()
        start, cpu_start = time.perf_counter(), time.thread_time()
        summary = eng.run(ticks)
        times.append((time.perf_counter() - start) / summary.ticks * 1e6)
        cpu.append((time.thread_time() - cpu_start) / summary.ticks * 1e6)
    return statistics.median(times), statistics.median(cpu)


def bench(name: str, repeats: int, fast_repeats: int) -> dict:
    sc = scenarios.make(name)
    FastEngine(sc).run(10)  # compile (or load the cache) outside the timings
    ref_ticks = REF_TICKS[name]
    ref_us, ref_cpu = _per_tick(ReferenceEngine, sc, ref_ticks, repeats)
    fast_us, fast_cpu = _per_tick(FastEngine, sc, ref_ticks, fast_repeats)
    whole_us, whole_cpu = _per_tick(FastEngine, sc, WHOLE_RUN, fast_repeats)
    walls, cpus = [], []
    for _ in range(fast_repeats):
        cpu_start = time.thread_time()
        tr = tpsm_envs.simulate(sc, engine="fast")
        cpus.append(time.thread_time() - cpu_start)
        walls.append(tr.wall_time_s)
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    return {
        "scenario": name,
        "segment_ticks": ref_ticks,
        "reference_us_per_tick": round(ref_us, 2),
        "fast_us_per_tick": round(fast_us, 3),
        "speedup": round(ref_us / fast_us, 1),
        "fast_whole_run_us_per_tick": round(whole_us, 3),
        "target_us_per_tick": TARGET_US[name],
        "target_met": bool(round(fast_us, 3) <= TARGET_US[name] and round(whole_us, 3) <= TARGET_US[name]),
        "full_run_ticks": len(tr),
        "fast_full_run_s": round(wall, 4),
        "fast_full_run_us_per_tick": round(1e6 * wall / len(tr), 3),
        "cpu_reference_us_per_tick": round(ref_cpu, 2),
        "cpu_fast_us_per_tick": round(fast_cpu, 3),
        "cpu_fast_whole_run_us_per_tick": round(whole_cpu, 3),
        "cpu_speedup": round(ref_cpu / fast_cpu, 1),
        "cpu_fast_full_run_s": round(cpu, 4),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "tick.json")
    parser.add_argument("--repeats", type=int, default=3, help="reference repeats")
    parser.add_argument("--fast-repeats", type=int, default=9, help="fast-path repeats")
    parser.add_argument("--quick", action="store_true", help="1 reference and 3 fast repeats")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.fast_repeats = 1, 3
    load_before = os.getloadavg()
    rows = [bench(name, args.repeats, args.fast_repeats) for name in ("planar", "puma")]
    load_after = os.getloadavg()
    head = (
        f"{'scenario':<8} {'reference us/tick':>17} {'fast us/tick':>12} {'speed-up':>9} "
        f"{'whole run us/tick':>17} {'target':>7} {'full run ticks':>14} {'fast full run s':>15} {'(us/tick)':>9}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['scenario']:<8} {r['reference_us_per_tick']:>17.1f} {r['fast_us_per_tick']:>12.2f} "
            f"{r['speedup']:>8.0f}x {r['fast_whole_run_us_per_tick']:>17.3f} "
            f"{('<= ' if r['target_met'] else '> ') + format(r['target_us_per_tick'], 'g'):>7} "
            f"{r['full_run_ticks']:>14d} {r['fast_full_run_s']:>15.3f} "
            f"{r['fast_full_run_us_per_tick']:>9.2f}"
        )
    for r in rows:
        print(
            f"CPU time, {r['scenario']}: reference {r['cpu_reference_us_per_tick']:.1f} us/tick, "
            f"fast {r['cpu_fast_us_per_tick']:.2f} us/tick ({r['cpu_speedup']:.0f}x), "
            f"whole run {r['cpu_fast_whole_run_us_per_tick']:.3f} us/tick"
        )
    print(f"load average (1, 5, 15 min) {load_before} before, {load_after} after")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "machine": platform.processor() or platform.machine(),
        "cpu": cpu_name(),
        "python": platform.python_version(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "command": " ".join(["python benchmarks/bench_tick.py", *(sys.argv[1:] if argv is None else argv)]),
    }
    args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
