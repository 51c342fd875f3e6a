"""The ``tpsm`` command line.

tpsm reproduce planar --out DIR     # Section 7 of the paper
tpsm reproduce puma --out DIR       # Section 8 of the paper
tpsm stress --out FILE.json         # the shield under hostile policies (docs/reliability.md)
tpsm cache [--clear]                # where the compiled kernels are cached; delete them
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

__all__ = ["main"]


def _parse_overrides(items: list[str]) -> dict:
    """``--override KEY=VALUE`` options (VALUE in JSON) as a dict; junk raises ConfigurationError."""
    import json

    from tpsm_envs.errors import ConfigurationError

    overrides = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigurationError("--override", f"must be KEY=VALUE (VALUE in JSON), got {item!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            raise ConfigurationError("--override", f"the value of {key!r} is not JSON: {value!r}") from None
        if isinstance(overrides[key], list):  # JSON has no tuples; the parameter fields take them
            overrides[key] = tuple(overrides[key])
    return overrides


def _reproduce(args: argparse.Namespace) -> int:
    from tpsm_envs._paths import check_output_dir
    from tpsm_envs.reproduce import leftover_outputs, reproduce
    from tpsm_envs.scenarios import make

    overrides = _parse_overrides(args.override)
    names = ["planar", "puma"] if args.scenario == "all" else [args.scenario]
    check_output_dir(args.out, "--out")  # an empty --out, before Path("") reads as "."
    outs = {name: Path(args.out) if len(names) == 1 else Path(args.out) / name for name in names}
    for name in names:  # every scenario's overrides and folder before the first run
        make(name, **overrides)
        check_output_dir(outs[name], "--out")
    status = 0
    for name in names:
        out = outs[name]
        m = reproduce(
            name, out, engine=args.engine, compare=not args.no_compare, progress=not args.quiet, overrides=overrides
        )
        passed = sum(c["ok"] for c in m["checks"])
        t_end = "not reached" if m["t_end"] is None else f"t = {m['t_end']:.3f} s"
        stop = f"; the run ended in a safe stop ({m['reason']})" if m["aborted"] else ""
        print(
            f"{name}: {passed} of {len(m['checks'])} headline results match the paper; path end {t_end}{stop}; "
            f"{m['us_per_tick']:.2f} us/tick with recording ({m['backend']}). Report: {out / 'report.md'}"
        )
        for c in m["checks"]:
            if not c["ok"]:
                print(f"  differs: {c['quantity']}: paper {c['paper']}, ours {c['ours']}")
        stale = leftover_outputs(out, m)
        if stale:
            print(f"  note: {out} also holds {', '.join(stale)} from an earlier run; this run did not write them")
        if args.strict and (m["aborted"] or passed < len(m["checks"])):
            status = 1
    return status


def _cache(args: argparse.Namespace) -> int:
    from tpsm_envs.fast import cache_info, clear_cache

    info = clear_cache() if args.clear else cache_info()
    if info["folder"] is None:
        print("no cache folder: Numba can write none here, so the kernels are compiled in every process")
        return 0
    verb = "deleted" if args.clear else "holds"
    print(f"{info['folder']}: {verb} {info['files']} kernel files, {info['bytes'] / 1e6:.1f} MB")
    return 0


def _stress(args: argparse.Namespace) -> int:
    import json

    from tpsm_envs._paths import check_output_file
    from tpsm_envs.errors import ConfigurationError
    from tpsm_envs.stress import StressConfig, format_report, run_stress

    sizes = {"env_ids": tuple(args.env), "seed": args.seed, "backend": args.backend, "jobs": args.jobs}
    overrides = _parse_overrides(args.override)
    if overrides:
        sizes["scenario_overrides"] = overrides
    if args.episodes is not None:
        sizes["episodes"] = args.episodes
    if args.max_steps is not None:
        sizes["max_steps"] = args.max_steps
    config = StressConfig.small(**sizes) if args.small else StressConfig(**sizes)
    out = check_output_file(args.out)  # before the run, which takes minutes
    report = run_stress(config, progress=not args.quiet, command=args.command_line)
    print(format_report(report))  # first: a write that fails after all still shows the result
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=1) + "\n")
    except OSError as exc:
        raise ConfigurationError("--out", f"cannot write {str(out)!r}: {exc.strerror or exc}") from None
    print(f"Report: {out}")
    return 0 if report["passed"] else 1


def build_parser() -> argparse.ArgumentParser:
    from tpsm_envs import __version__

    parser = argparse.ArgumentParser(
        prog="tpsm", description="Task-priority sliding-mode robot coordination (tpsm-envs)."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser(
        "reproduce", help="run one of the paper's experiments and write figures, metrics.json and report.md"
    )
    rep.add_argument("scenario", choices=["planar", "puma", "all"], help="planar: Section 7; puma: Section 8")
    rep.add_argument(
        "--out", required=True, help="output directory (with 'all': DIR/planar and DIR/puma, one per scenario)"
    )
    rep.add_argument(
        "--engine",
        default="auto",
        choices=["auto", "fast", "reference"],
        help="supervisor implementation (default: auto)",
    )
    rep.add_argument(
        "--no-compare",
        action="store_true",
        help="only the main run: skip the runs of the Appendix read literally, variants.png and the PUMA's "
        "damping sweep",
    )
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.add_argument(
        "--strict",
        action="store_true",
        help="exit with status 1 if a headline result differs from the paper or the run ends in a safe stop "
        "(the files are written either way)",
    )
    rep.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a scenario parameter of the main run, VALUE in JSON (e.g. damping=[0.001,0.2]); repeatable",
    )
    rep.set_defaults(func=_reproduce)
    st = sub.add_parser(
        "stress",
        help="run many episodes with random, bang-bang and adversarial policies and report what the shield did",
    )
    st.add_argument("--env", nargs="+", default=["planar", "puma"], choices=["planar", "puma"], help="environments")
    st.add_argument("--episodes", type=int, default=None, help="episodes per environment (default 3000; --small: 27)")
    st.add_argument(
        "--max-steps", type=int, default=None, help="steps per episode (default 320 planar, 250 puma; --small: 20)"
    )
    st.add_argument("--seed", type=int, default=0, help="seed of the whole run (default 0)")
    st.add_argument("--out", default="stress.json", help="JSON report (default stress.json)")
    st.add_argument("--small", action="store_true", help="CI preset: one 20-step episode per combination")
    st.add_argument("--backend", default="auto", choices=["auto", "fast", "reference"], help="engine (default: auto)")
    st.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    st.add_argument("--quiet", action="store_true", help="no progress bar")
    st.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a scenario field for every environment, VALUE in JSON (e.g. qdot_max=null); repeatable",
    )
    st.set_defaults(func=_stress)
    ca = sub.add_parser(
        "cache",
        help="show where the compiled kernels are cached (pip uninstall leaves them); --clear deletes them",
    )
    ca.add_argument("--clear", action="store_true", help="delete the cached kernels (the next use compiles them)")
    ca.set_defaults(func=_cache)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = "tpsm " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # `tpsm ... | head`: the reader left; no traceback (Python's own advice)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 1
    except Exception as exc:  # a clear message, not a traceback wall
        from tpsm_envs.errors import TpsmError

        if isinstance(exc, TpsmError):
            print(f"tpsm: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
