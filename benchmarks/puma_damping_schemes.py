"""Variable level-2 damping on the PUMA run, against its 15 checks.

Not a speed benchmark: a study behind docs/reproduction.md ("Why max |qdot_B| is
above 2 rad/s"). Section 4.1.1 says the damping "can be a small constant [30] or other
more sophisticated proposals in the literature can also be considered [31, 32]". The
package damps with a constant per level (eq. 14). This runs the Section 8 experiment
with variable schemes at levels 2 and 3 instead (level 1 keeps its constant lambda_1 =
0.001) and scores each run with the report's headline checks
(:func:`tpsm_envs.reproduce.checks`):

* ``smin``: one lambda for the level from the smallest singular value s_min of
  ``A_i N_{i-1}``, ``lambda^2 = lambda_max^2 (1 - (s_min / eps)^2)`` while s_min < eps,
  else 0 (the damping of [31, 32]'s kind). Two readings of s_min: over the directions
  above the rank tolerance (``smin``), or over every singular value of the product
  (``smin-all``: 0 whenever level 1 leaves level 2 fewer than six directions, so the
  damping is then lambda_max);
* ``selective``: each direction damped by its own singular value s, ``lambda^2 =
  lambda_max^2 (1 - (s / eps)^2)`` for s < eps, else 0. Numerical filtering as the
  literature usually gives it damps the smallest singular value's direction only; this
  is its per-direction form.

Only level 2 is affected in this run: levels 1 and 2 have at least twelve rows on the
twelve joints, so nothing is left to level 3 (N2 = 0). The safe stop's brake, which
never acts in these runs, would be solved the same way.

The schemes are not part of the package: this script swaps the reference engine's
``priority_solve`` for :func:`variable_solve` while a run lasts, so it runs on the
NumPy reference engine only, 35-50 s per run on the project's 2-core VM.

Usage::

    python benchmarks/puma_damping_schemes.py                # 67 runs, ~45 min on one core
    python benchmarks/puma_damping_schemes.py --jobs 2       # the same on two cores
    python benchmarks/puma_damping_schemes.py --out rows.json    # the rows and the machine, as JSON

Prints a Markdown table (one row per run), then the rows with max |qdot_B| < 2 rad/s.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import tpsm_envs.supervisor.core as core
from tpsm_envs.reproduce import DEFAULT_DURATION, checks, metrics
from tpsm_envs.scenarios import make
from tpsm_envs.sim import simulate
from tpsm_envs.supervisor.linalg import PrioritySolution

SCHEMES = ("smin", "smin-all", "selective")

#: The runs of the study: (scheme, lambda_max, eps). A coarse grid of each scheme and a
#: finer one of ``smin-all``, the only scheme with runs near every check (rows of 14 of
#: 15 both above and below 2 rad/s).
GRID: tuple[tuple[str, float, float], ...] = (
    *(("smin", lm, e) for lm in (0.1, 0.15, 0.2, 0.3) for e in (0.03, 0.05, 0.07, 0.1)),
    *(
        ("smin-all", lm, e)
        for lm in (0.1, 0.15, 0.18, 0.2, 0.22, 0.25)
        for e in (0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.1)
    ),
    *(("selective", lm, e) for lm in (0.1, 0.2, 0.3) for e in (0.03, 0.05, 0.1)),
)


def variable_solve(
    levels: Sequence[tuple[ArrayLike, ArrayLike]],
    damping: ArrayLike,
    rtol: float,
    scheme: str,
    lambda_max: float,
    eps: float,
) -> PrioritySolution:
    """Eq. (13) as :func:`tpsm_envs.supervisor.priority_solve` solves it, but levels 2
    and below damped by ``scheme`` (level 1 keeps ``damping[0]``). The loop is that
    function's, line for line, but for the damping; the tests check that the two agree
    where the scheme's damping is constant.

    Args:
        levels: ``(A_i, b_i)`` from highest to lowest priority.
        damping: The constant lambda per level; only level 1's is used.
        rtol: The rank tolerance, relative to ``|A_i|_F``.
        scheme: One of :data:`SCHEMES`.
        lambda_max: The largest damping (dimensionless, as lambda in eq. 14).
        eps: The singular value below which the damping acts.

    Returns:
        The :class:`~tpsm_envs.supervisor.linalg.PrioritySolution`.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme: expected one of {SCHEMES}, got {scheme!r}")
    if not (lambda_max >= 0 and eps >= 0):
        raise ValueError(f"lambda_max and eps must be >= 0, got {lambda_max} and {eps}")
    lam1 = float(np.asarray(damping, dtype=float).ravel()[0])
    n = np.asarray(levels[0][0]).shape[1]
    x = np.zeros(n)
    proj = np.eye(n)
    partial = np.empty((len(levels), n))
    ranks = np.zeros(len(levels), dtype=np.int64)
    for i, (a, b) in enumerate(levels):
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        if a.shape[0] > 0:
            u, s, vt = np.linalg.svd(a @ proj, full_matrices=False)
            keep = s > rtol * float(np.sqrt(np.sum(a * a)))
            sk = s[keep]
            if i == 0:
                lam2 = np.full_like(sk, lam1 * lam1)
            elif scheme == "selective":
                lam2 = lambda_max**2 * np.clip(1.0 - (sk / eps) ** 2, 0.0, None) if eps > 0 else np.zeros_like(sk)
            else:
                smin = float(s.min()) if scheme == "smin-all" else float(sk.min(initial=np.inf))
                lam2 = np.full_like(sk, lambda_max**2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0)
            gain = np.zeros_like(s)
            gain[keep] = sk / (sk * sk + lam2)
            x = x + vt.T @ (gain * (u.T @ (b - a @ x)))
            ranks[i] = int(keep.sum())
            vr = vt[keep]
            proj = proj - proj @ vr.T @ vr
        partial[i] = x
    residuals = tuple(np.asarray(a, dtype=float) @ x - np.asarray(b, dtype=float) for a, b in levels)
    return PrioritySolution(x, partial, proj, ranks, residuals)


@contextlib.contextmanager
def damping_scheme(scheme: str, lambda_max: float, eps: float) -> Iterator[None]:
    """Make the reference engine solve eq. (13) with :func:`variable_solve` in the block."""
    original = core.priority_solve

    def solve(levels: Any, damping: Any, rtol: float) -> PrioritySolution:
        return variable_solve(levels, damping, rtol, scheme, lambda_max, eps)

    core.priority_solve = solve  # type: ignore[assignment]  # the same call, looser types
    try:
        yield
    finally:
        core.priority_solve = original


def run(spec: tuple[str, float, float], duration: float | None = None) -> dict[str, Any]:
    """One run of the PUMA experiment under ``spec = (scheme, lambda_max, eps)``."""
    scheme, lambda_max, eps = spec
    sc = make("puma")
    with damping_scheme(scheme, lambda_max, eps):
        tr = simulate(sc, duration=DEFAULT_DURATION["puma"] if duration is None else duration, engine="reference")
    m = metrics(tr)
    results = checks(m, sc.band_limit)
    t, e = np.asarray(tr.t), np.asarray(tr.e)
    late = t >= 9.09  # frame 11 of Fig. 10: "there is no tracking error"
    return {
        "scheme": scheme,
        "lambda_max": lambda_max,
        "eps": eps,
        "max_abs_qdot_A": m["max_abs_qdot"][0],
        "max_abs_qdot_B": m["max_abs_qdot"][1],
        "collision": m["active_intervals"].get("collision", []),
        "bar_tilt": m["active_intervals"].get("bar_tilt", []),
        "late_error_mm": float(np.abs(e[late, :3]).max()) * 1e3 if late.any() else None,
        "late_error_rad": float(np.abs(e[late, 3:]).max()) if late.any() else None,
        "passed": sum(c.ok for c in results),
        "of": len(results),
        "failed": [c.quantity for c in results if not c.ok],
    }


def _span(intervals: list[list[float]]) -> str:
    return f"{intervals[0][0]:.2f}-{intervals[-1][1]:.2f}" if intervals else "never"


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    lines = [
        "| scheme | lambda_max | eps | max qdot A, B [rad/s] | collision [s] | bar tilt [s] "
        "| error from 9.09 s [mm, rad] | checks | failed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        late = "-" if r["late_error_mm"] is None else f"{r['late_error_mm']:.2f}, {r['late_error_rad']:.3f}"
        lines.append(
            f"| {r['scheme']} | {r['lambda_max']:g} | {r['eps']:g} "
            f"| {r['max_abs_qdot_A']:.2f}, {r['max_abs_qdot_B']:.3f} | {_span(r['collision'])} "
            f"| {_span(r['bar_tilt'])} | {late} | {r['passed']} of {r['of']} | {', '.join(r['failed']) or '-'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--out", type=Path, help="write the rows as JSON to this file")
    ap.add_argument("--duration", type=float, help="simulated seconds per run (default: the paper's run)")
    ap.add_argument("--limit", type=int, help="run only the first N rows of the grid")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.limit is not None and args.limit < 1:
        ap.error(f"--limit must be >= 1, got {args.limit}")
    if args.duration is not None and not args.duration > 0:
        ap.error(f"--duration must be > 0 s, got {args.duration}")
    specs = list(GRID[: args.limit] if args.limit else GRID)
    start = time.perf_counter()
    from functools import partial

    from tqdm.auto import tqdm

    job = partial(run, duration=args.duration)
    bar = tqdm(total=len(specs), desc="PUMA damping schemes", unit="run", disable=args.quiet)
    if args.jobs == 1:
        rows = []
        for spec in specs:
            rows.append(job(spec))
            bar.update()
    else:
        from concurrent.futures import ProcessPoolExecutor

        from tpsm_envs.stress import worker_context

        with ProcessPoolExecutor(args.jobs, mp_context=worker_context()) as pool:
            rows = []
            for row in pool.map(job, specs):
                rows.append(row)
                bar.update()
    bar.close()
    print(table(rows))
    under = [r for r in rows if r["max_abs_qdot_B"] < 2.0]
    print(f"\n{len(rows)} runs; the most checks passed: {max(r['passed'] for r in rows)} of {rows[0]['of']}")
    best_under = max((r["passed"] for r in under), default=0)
    print(f"With max |qdot_B| < 2 rad/s: {len(under)}, the most checks among them: {best_under}")
    if under:
        print(table(under))
    if args.out is not None:
        from tpsm_envs.stress import _machine

        report = {
            "machine": _machine(),
            "command": " ".join(
                ["python", "benchmarks/puma_damping_schemes.py", *(sys.argv[1:] if argv is None else argv)]
            ),
            "seconds": round(time.perf_counter() - start, 1),
            "rows": rows,
        }
        args.out.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
