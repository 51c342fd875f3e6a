"""Cost of one supervisor-plus-plant tick: the NumPy reference against the compiled fast path.

Prints one table and writes the same figures to a JSON file::

    /work/venv/bin/python benchmarks/bench_tick.py            # -> benchmarks/results/tick.json
    /work/venv/bin/python benchmarks/bench_tick.py --quick    # fewer repeats

For each scenario (the paper's runs, default parameters):

* reference us/tick: median over ``--repeats`` runs of the first
  ``--ref-ticks`` ticks with :class:`~tpsm_envs.engine.ReferenceEngine`;
* fast us/tick: median over ``--repeats`` runs of the same ticks with
  :class:`~tpsm_envs.fast.FastEngine` (compiled beforehand), and the speed-up;
* fast full run: median wall time of the whole paper run through
  :func:`tpsm_envs.simulate` (recording every tick), and its us/tick.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import tpsm_envs
from tpsm_envs import scenarios
from tpsm_envs.engine import ReferenceEngine
from tpsm_envs.fast import FastEngine

#: Ticks of the reference segment per scenario (~1 s of reference time each).
REF_TICKS = {"planar": 2000, "puma": 1200}


def _per_tick(engine_cls, sc, ticks: int, repeats: int) -> float:
    """Median wall time per tick [us] of ``ticks`` ticks from the start."""
    eng = engine_cls(sc)
    times = []
    for _ in range(repeats):
        eng.reset()
        start = time.perf_counter()
        summary = eng.run(ticks)
        times.append((time.perf_counter() - start) / summary.ticks * 1e6)
    return statistics.median(times)


def bench(name: str, repeats: int, fast_repeats: int) -> dict:
    sc = scenarios.make(name)
    FastEngine(sc).run(10)  # compile (or load the cache) outside the timings
    ref_ticks = REF_TICKS[name]
    ref_us = _per_tick(ReferenceEngine, sc, ref_ticks, repeats)
    fast_us = _per_tick(FastEngine, sc, ref_ticks, fast_repeats)
    walls = []
    for _ in range(fast_repeats):
        tr = tpsm_envs.simulate(sc, engine="fast")
        walls.append(tr.wall_time_s)
    wall = statistics.median(walls)
    return {
        "scenario": name,
        "segment_ticks": ref_ticks,
        "reference_us_per_tick": round(ref_us, 2),
        "fast_us_per_tick": round(fast_us, 3),
        "speedup": round(ref_us / fast_us, 1),
        "full_run_ticks": len(tr),
        "fast_full_run_s": round(wall, 4),
        "fast_full_run_us_per_tick": round(1e6 * wall / len(tr), 3),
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
    rows = [bench(name, args.repeats, args.fast_repeats) for name in ("planar", "puma")]
    head = (
        f"{'scenario':<8} {'reference us/tick':>17} {'fast us/tick':>12} {'speed-up':>9} "
        f"{'full run ticks':>14} {'fast full run s':>15} {'(us/tick)':>9}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['scenario']:<8} {r['reference_us_per_tick']:>17.1f} {r['fast_us_per_tick']:>12.2f} "
            f"{r['speedup']:>8.0f}x {r['full_run_ticks']:>14d} {r['fast_full_run_s']:>15.3f} "
            f"{r['fast_full_run_us_per_tick']:>9.2f}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.processor() or platform.machine(), "python": platform.python_version()}
    args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
