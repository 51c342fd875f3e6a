"""The ``tpsm`` command line.

tpsm reproduce planar --out DIR     # Section 7 of the paper
tpsm reproduce puma --out DIR       # Section 8 of the paper
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def _reproduce(args: argparse.Namespace) -> int:
    from tpsm_envs.reproduce import reproduce

    names = ["planar", "puma"] if args.scenario == "all" else [args.scenario]
    for name in names:
        out = args.out if len(names) == 1 else f"{args.out}/{name}"
        m = reproduce(name, out, engine=args.engine, compare=not args.no_compare, progress=not args.quiet)
        passed = sum(c["ok"] for c in m["checks"])
        print(
            f"{name}: {passed} of {len(m['checks'])} headline results match the paper; path end t = {m['t_end']} s; "
            f"{m['us_per_tick']:.2f} us/tick ({m['backend']}). Report: {out}/report.md"
        )
        for c in m["checks"]:
            if not c["ok"]:
                print(f"  differs: {c['quantity']}: paper {c['paper']}, ours {c['ours']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tpsm", description="Task-priority sliding-mode robot coordination (tpsm-envs)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser(
        "reproduce", help="run one of the paper's experiments and write figures, metrics.json and report.md"
    )
    rep.add_argument("scenario", choices=["planar", "puma", "all"], help="planar: Section 7; puma: Section 8")
    rep.add_argument("--out", required=True, help="output directory")
    rep.add_argument(
        "--engine",
        default="auto",
        choices=["auto", "fast", "reference"],
        help="supervisor implementation (default: auto)",
    )
    rep.add_argument("--no-compare", action="store_true", help="skip the runs of the Appendix read literally")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.set_defaults(func=_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as exc:  # a clear message, not a traceback wall
        from tpsm_envs.errors import TpsmError

        if isinstance(exc, TpsmError):
            print(f"tpsm: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
