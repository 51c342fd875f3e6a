"""Every combination of the PUMA readings the paper leaves open, against its 15 checks.

Not a speed benchmark: a study behind docs/reproduction.md ("Why max |qdot_B| is
above 2 rad/s"). Each of the five choices below is a documented reading of the paper
(docs/reproduction.md, "Deviations"); this runs all of their combinations on the
Section 8 experiment and scores each run with the report's headline checks
(:func:`tpsm_envs.reproduce.checks`).

* level-1 damping lambda_1: 0.001 (ours) or 0.01 (Section 7.3 vii);
* level-2/3 damping lambda_2: the paper's 0.01 up to our 0.1;
* level-1 switching: ``predictive`` (ours) or ``current`` (phi(k) > 0, the Appendix);
* eq. (42) counting the equalities by their band, or inequalities only;
* the path starting at rest (f_AR(0) = 0, ours) or at full speed (1).

Usage::

    python benchmarks/puma_readings.py                  # 96 runs, ~2-3 min with the compiled engine
    python benchmarks/puma_readings.py --out grid.json  # also write the rows and the machine as JSON

The committed results are ``benchmarks/results/puma_readings.json``.

Prints a Markdown table (one row per combination), then the best rows.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

from tpsm_envs.reproduce import DEFAULT_DURATION, checks, metrics
from tpsm_envs.scenarios import make
from tpsm_envs.sim import simulate

#: The readings: parameter -> values (the package's default first).
READINGS: dict[str, tuple] = {
    "lambda_1": (0.001, 0.01),
    "lambda_2": (0.1, 0.07, 0.05, 0.03, 0.02, 0.01),
    "switching": ("predictive", "current"),
    "count_equalities": (True, False),
    "f_ar0": (0.0, 1.0),
}


def run(combo: dict, engine: str = "auto") -> dict:
    """One combination of :data:`READINGS`: its speeds and its failed checks."""
    sc = make(
        "puma",
        damping=(combo["lambda_1"], combo["lambda_2"]),
        switching=combo["switching"],
        count_equalities=combo["count_equalities"],
        f_ar0=combo["f_ar0"],
    )
    m = metrics(simulate(sc, duration=DEFAULT_DURATION["puma"], engine=engine))
    results = checks(m, sc.band_limit)
    qa, qb = m["max_abs_qdot"]
    return {
        **combo,
        "max_abs_qdot_A": qa,
        "max_abs_qdot_B": qb,
        "passed": sum(c.ok for c in results),
        "of": len(results),
        "failed": [c.quantity for c in results if not c.ok],
    }


def grid(readings: dict[str, tuple] = READINGS, engine: str = "auto", progress: bool = True) -> list[dict]:
    """All combinations of ``readings``, in the order of :func:`itertools.product`."""
    combos = [dict(zip(readings, values, strict=True)) for values in itertools.product(*readings.values())]
    if progress:
        from tqdm.auto import tqdm

        combos = tqdm(combos, desc="PUMA readings", unit="run")
    return [run(c, engine) for c in combos]


def table(rows: list[dict]) -> str:
    """The rows as a Markdown table."""
    lines = [
        "| lambda_1 | lambda_2 | switching | eq. (42) equalities | f_AR(0) | max qdot A, B [rad/s] | checks | failed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['lambda_1']:g} | {r['lambda_2']:g} | {r['switching']} "
            f"| {'counted' if r['count_equalities'] else 'not'} "
            f"| {r['f_ar0']:g} | {r['max_abs_qdot_A']:.2f}, {r['max_abs_qdot_B']:.3f} | {r['passed']} of {r['of']} "
            f"| {', '.join(r['failed']) or '-'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="auto", choices=("auto", "fast", "reference"))
    ap.add_argument("--out", type=Path, help="write the rows as JSON to this file")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    rows = grid(engine=args.engine, progress=not args.quiet)
    print(table(rows))
    best = max(r["passed"] for r in rows)
    under = [r for r in rows if r["max_abs_qdot_B"] < 2.0]
    print(f"\n{len(rows)} combinations; the most checks passed: {best} of {rows[0]['of']}, by:")
    print(table([r for r in rows if r["passed"] == best]))
    print(
        f"\nWith max |qdot_B| < 2 rad/s: {len(under)}; the most checks among them: "
        f"{max((r['passed'] for r in under), default=0)}"
    )
    if args.out is not None:
        from tpsm_envs.stress import _machine

        report = {
            "machine": _machine(),
            "command": " ".join(["python", "benchmarks/puma_readings.py", *(sys.argv[1:] if argv is None else argv)]),
            "seconds": round(time.perf_counter() - start, 1),
            "rows": rows,
        }
        args.out.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
