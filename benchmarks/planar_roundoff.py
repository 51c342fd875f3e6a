"""The paper's 3R run from starts moved by round-off: how often level 1 leaves its band.

Not a speed benchmark: a study behind docs/reproduction.md ("The 3R run follows
round-off"). The 3R run's last phase (the x-limit and the bar angle, t ~ 4.7-5.7 s)
is chaotic: a start moved by 1e-7 rad can take another path there, and on some of
those paths the joints move fast enough that the rigid bar's drift passes u1+
(eq. 20). This runs ``--draws`` such starts (q(0) of Section 7.3 viii plus a uniform
draw in +-1e-7 rad per joint) with the compiled batch engine, in four settings:

* the paper's scenario, or with PlanarBarCarry-v0's joint-speed limits (``qdot_max``);
* eq. (27) as written (``max_amplitude=1``) or the default amplitude ceiling.

and reports, per setting: safe stops by reason, runs that finish the path, the
path-end times, how far level 1 left its toleranced band (in bands) and the joint
speeds.

Usage::

    python benchmarks/planar_roundoff.py                    # 2,000 draws per setting, ~2 min
    python benchmarks/planar_roundoff.py --draws 200 --out results.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from tpsm_envs import scenarios
from tpsm_envs.envs.planar_bar_carry_v0 import PlanarBarCarryEnv
from tpsm_envs.fast.engine import BatchEngine

#: Largest start perturbation per joint [rad].
SPREAD = 1e-7
#: Copies per batch call.
BATCH = 200
#: Ticks of a run: the paper run ends at 6.208 s (12,416 ticks); 6.4 s leaves room.
TICKS = 12_800
#: Path-end times are read tick by tick from this tick on (6.1 s).
FINE_FROM = 12_200


def settings(default_amplitude: float) -> dict[str, dict]:
    """The four settings: name -> scenario overrides."""
    limits = PlanarBarCarryEnv.default_qdot_max
    return {
        "paper, eq. (27) as written": {"max_amplitude": 1.0},
        f"paper, amplitude ceiling {default_amplitude:g} u1+ (default)": {},
        "env joint-speed limits, eq. (27) as written": {"max_amplitude": 1.0, "qdot_max": limits},
        f"env joint-speed limits, ceiling {default_amplitude:g} u1+ (default)": {"qdot_max": limits},
    }


def run_setting(starts: list[tuple[float, ...]], overrides: dict) -> dict:
    """Every start in one setting: the per-run results, as lists."""
    band = scenarios.params_for("planar").band
    out = {"reason": [], "excess_bands": [], "t_end": [], "max_abs_qdot": []}
    for i in range(0, len(starts), BATCH):
        chunk = starts[i : i + BATCH]
        eng = BatchEngine([scenarios.make("planar", q0=q0, **overrides) for q0 in chunk])
        s_end = eng.scenarios[0].supervisor.tracking.path.s_end
        first = eng.run(FINE_FROM)
        excess, qdot = np.asarray(first.max_excess), np.asarray(first.max_abs_qdot)
        t_end = np.full(len(chunk), np.nan)
        for _ in range(TICKS - FINE_FROM):
            step = eng.run(1)
            excess = np.maximum(excess, step.max_excess)
            qdot = np.maximum(qdot, step.max_abs_qdot)
            done = np.isnan(t_end) & (np.asarray(step.s) >= s_end)
            t_end[done] = np.asarray(step.t)[done]
        out["reason"] += [str(r) for r in step.reason]
        out["excess_bands"] += (excess / band).tolist()
        out["t_end"] += [None if np.isnan(t) else float(t) for t in t_end]
        out["max_abs_qdot"] += qdot.tolist()
    return out


def summarise(res: dict) -> dict:
    """Counts and ranges of one setting."""
    ex = np.array(res["excess_bands"])
    ends = np.array([t for t in res["t_end"] if t is not None])
    return {
        "draws": ex.size,
        "safe_stops": dict(Counter(r for r in res["reason"] if r)),
        "finished": int(ends.size),
        "t_end_range": [float(ends.min()), float(ends.max())] if ends.size else None,
        "beyond_band": {f"> {k} bands": int(np.sum(ex > k)) for k in (0, 1, 3)},
        "max_excess_bands": float(ex.max()),
        "max_abs_qdot_percentiles": {p: float(np.percentile(res["max_abs_qdot"], int(p))) for p in ("50", "99", "100")},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=2000, help="starts per setting (default 2000)")
    p.add_argument("--seed", type=int, default=11, help="seed of the start draws (default 11)")
    p.add_argument("--out", type=Path, default=None, help="also write the summary as JSON")
    args = p.parse_args(argv)
    if args.draws < 1:
        p.error("--draws must be >= 1")
    q0 = np.array(scenarios.params_for("planar").q0)
    rng = np.random.default_rng(args.seed)
    starts = [tuple(q0 + rng.uniform(-SPREAD, SPREAD, q0.size)) for _ in range(args.draws)]
    amplitude = scenarios.params_for("planar").max_amplitude
    summary = {"draws": args.draws, "seed": args.seed, "spread_rad": SPREAD, "settings": {}}
    started = time.perf_counter()
    print(f"{args.draws} starts of the paper's 3R run, each joint moved by up to {SPREAD:g} rad", flush=True)
    for name, overrides in settings(amplitude).items():
        s = summarise(run_setting(starts, overrides))
        summary["settings"][name] = s
        ends = s["t_end_range"]
        print(
            f"- {name}: safe stops {s['safe_stops'] or 'none'}; finished {s['finished']} of {s['draws']}"
            f" (path end {ends[0]:.3f}-{ends[1]:.3f} s); beyond the band: {s['beyond_band']}, worst"
            f" {s['max_excess_bands']:.3g} bands; max |qdot| median / p99 / max"
            f" {' / '.join(f'{v:.2f}' for v in s['max_abs_qdot_percentiles'].values())} rad/s",
            flush=True,
        )
    summary["wall_time_s"] = round(time.perf_counter() - started, 1)
    if args.out:
        args.out.write_text(json.dumps(summary, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
