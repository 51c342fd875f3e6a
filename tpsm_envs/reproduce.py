"""Reproduce the paper's experiments: figures, ``metrics.json`` and ``report.md``.

``tpsm reproduce planar --out DIR`` runs Section 7 (two planar 3R robots),
``tpsm reproduce puma --out DIR`` runs Section 8 (two PUMA-762 robots and a
sphere), each with the package's default supervisor, and, for comparison, the
Appendix read literally (:meth:`~tpsm_envs.scenarios.SupervisorParams.literal`).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tpsm_envs import plots
from tpsm_envs._paths import check_output_dir, prepare_output_dir
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios import make
from tpsm_envs.sim import Trajectory, simulate

__all__ = [
    "PAPER_FRAMES",
    "SWEEPS",
    "VARIANTS",
    "Check",
    "checks",
    "leftover_outputs",
    "metrics",
    "paper_frame_times",
    "reproduce",
    "sweep",
]

#: Variants run beside the default: label -> (literal?, overrides).
VARIANTS: dict[str, dict[str, tuple[bool, dict]]] = {
    "planar": {
        "Appendix as written": (True, {}),
        "Appendix + damping (0.001, 0.3)": (True, {"damping": (1e-3, 0.3)}),
        "default (predictive switching)": (False, {}),
    },
    "puma": {
        "Appendix as written": (True, {}),
        "default (predictive switching)": (False, {}),
    },
}

DEFAULT_DURATION = {"planar": 16.0, "puma": 13.0}

#: Time of the PUMA's frame 11 [s] (Section 8.4: "there is no tracking error").
FRAME11_T = 9.09

#: The instants [s] of the paper's twelve frames: Fig. 6a-b (Section 7.4) and
#: Fig. 10a-b (Section 8.4).
PAPER_FRAMES: dict[str, tuple[float, ...]] = {
    "planar": (0.0, 0.35, 0.7, 1.7, 2.3, 3.0, 3.7, 5.45, 6.3, 6.9, 8.7, 9.7),
    "puma": (0.0, 0.91, 1.82, 2.73, 3.64, 4.55, 5.45, 6.36, 7.27, 8.18, 9.09, 10.0),
}

#: The events of the 3R frames 8-12 (Section 7.4), as keys of ``metrics()["events"]``
#: (``None``: the end of the path).
_PLANAR_FRAME_EVENTS = (
    "y_limit_both_end_effectors",
    "error_zero_after_y_limit",
    "x_limit",
    "x_limit_and_bar_angle_last",
    None,
)

#: Sensitivity sweeps run beside the default (``compare=True``): scenario ->
#: (field, label, values). The PUMA's joint speeds depend on the level-2 damping
#: more than on anything else the paper leaves open (docs/reproduction.md, "Why
#: max |qdot_B| is above 2 rad/s"), so its report shows every headline check
#: against lambda_2 from the paper's 0.01 to the 3R task's 0.3, level 1 at 0.001.
SWEEPS: dict[str, tuple[str, str, tuple]] = {
    "puma": ("damping", "lambda_2", tuple((1e-3, lam) for lam in (0.01, 0.03, 0.05, 0.1, 0.15, 0.19, 0.2, 0.25, 0.3))),
}

#: Per scenario: (file, title) of the error figure, of the supervisor figure, the
#: frame-sequence file, and the function drawing the supervisor figure.
_FIGURES = {
    "planar": (
        ("fig4_tracking_error.png", "Fig. 4: tracking error e = v_ref - v (3R)"),
        ("fig5_supervisor.png", "Fig. 5: f_AR, s, joint speeds of robot 1, max phi, active constraints"),
        "fig6_frames.png",
        plots.figure_planar_supervisor,
    ),
    "puma": (
        ("fig8_tracking_error.png", "Fig. 8: tracking error e = v_ref - v (PUMA)"),
        ("fig9_supervisor.png", "Fig. 9: joint speeds, rigid-body errors, max phi, active constraints"),
        "fig10_frames.png",
        plots.figure_puma_supervisor,
    ),
}


def _first(tr: Trajectory, mask: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(tr.t[idx[0]]) if idx.size else None


def _last(tr: Trajectory, mask: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(tr.t[idx[-1]]) if idx.size else None


def _nearest(tr: Trajectory, mask: np.ndarray, t: float) -> float | None:
    """The instant [s] of a tick in ``mask`` nearest ``t`` (the earlier of two as near); None if none."""
    idx = np.flatnonzero(mask)
    return float(tr.t[idx[np.argmin(np.abs(tr.t[idx] - t))]]) if idx.size else None


def _at(tr: Trajectory, t: float) -> int | None:
    """Index of the first tick at or after ``t``; None if the run ended before ``t``."""
    i = int(np.searchsorted(tr.t, t))
    return i if i < len(tr) else None


def _value_at(values: np.ndarray, tr: Trajectory, t: float, live: np.ndarray) -> float | None:
    """``values`` at the first tick at or after ``t``; None if the run had ended, stopped or
    stalled by then (``live``)."""
    i = _at(tr, t)
    return None if i is None or not live[i] else float(values[i])


def _stall_time(tr: Trajectory) -> float | None:
    """When the path stalled until the end of the run [s], or None: a run that neither
    finished its path nor stopped, whose f_AR stayed below 0.5 over at least its last
    second; the stall starts after the last tick at full speed or above half of it."""
    if tr.t_end is not None or len(tr) == 0 or tr.aborted[-1]:
        return None
    moving = np.flatnonzero(tr.f_ar >= 0.5)
    start = 0 if moving.size == 0 else int(moving[-1]) + 1
    if start >= len(tr) or tr.t[-1] - tr.t[start] < 1.0:
        return None
    return float(tr.t[start])


def _live(tr: Trajectory) -> tuple[np.ndarray, float | None, float | None]:
    """The ticks the paper's timeline is judged on: those before a safe stop latched and
    before the path stalled; with the safe stop's and the stall's times [s] (or None)."""
    live = ~tr.aborted
    i_stop = int(np.argmax(tr.aborted)) if tr.aborted.any() else None
    t_stop = None if i_stop is None else float(tr.t[i_stop])
    t_stall = _stall_time(tr)
    if t_stall is not None:
        live = live & (tr.t < t_stall)
    return live, t_stop, t_stall


def _stop_text(reason: str, rows: list[str], t: float | None = None, most: int = 3) -> str:
    """A safe stop in a report's table: ``"none"``, or the reason, the level-1 rows behind it (the
    first ``most`` names, then how many more) and when it latched."""
    if not reason:
        return "none"
    text = reason
    if rows:
        more = f", +{len(rows) - most} more" if len(rows) > most else ""
        text += f" of {', '.join(rows[:most])}{more}"
    return text if t is None else f"{text} at {_fmt(t)} s"


def metrics(tr: Trajectory) -> dict[str, Any]:
    """Headline numbers of a run (the fields of ``metrics.json``).

    Returns:
        A JSON-serialisable dict: ``t_end`` [s] (or None), ``e0``,
        ``max_phi_ineq``, ``max_abs_phi_eq``, ``max_abs_sigma_eq``,
        ``max_sigma_ineq``, ``frac_f_ar_below_1``, ``max_abs_qdot`` (per robot,
        [rad/s]), ``max_active_level1`` (rows, equalities included),
        ``max_active_inequalities``, ``active_intervals`` (group -> list of
        [t_start, t_end]), ``band``, ``ticks``, ``wall_time_s``, ``us_per_tick``,
        ``aborted`` / ``reason`` / ``stop_rows`` (the level-1 rows behind a safe stop),
        ``backend``, ``peak_amplitude`` (the largest level-1 switching amplitude,
        multiples of u_1+: 1 when eq. 27 as written was enough throughout,
        ``Trajectory.amplitude``); for the PUMA task also ``max_abs_e_gamma`` [rad]
        and ``max_abs_e_after_obstacle`` (max abs position [m] and angle [rad]
        error from frame 11, t = 9.09 s, on).
        ``t_safe_stop`` and ``t_stall`` [s] (or None) are when a safe stop latched
        and when the path stalled for good; the paper's timeline (the 3R events
        and ``frac_f_ar_below_1``, None without such ticks) counts only the ticks
        before them.
    """
    eq = tr.equality
    ineq = ~eq
    after_start = _at(tr, 0.1)
    live, t_stop, t_stall = _live(tr)
    out: dict[str, Any] = {
        "scenario": tr.scenario,
        "t_end": tr.t_end,
        "e0": [float(x) for x in (tr.e[0] if tr.e0 is None else tr.e0)],  # v_ref(0) - v(q0)
        "max_phi_ineq": float(tr.phi[:, ineq].max()),
        "max_abs_phi_eq": float(np.abs(tr.phi[:, eq]).max()),
        "max_abs_sigma_eq": float(np.abs(tr.sigma[:, eq]).max()),
        "max_sigma_ineq": float(tr.sigma[:, ineq].max()),
        "frac_f_ar_below_1": float(np.mean(tr.f_ar[live] < 1.0)) if live.any() else None,
        "t_safe_stop": t_stop,
        "t_stall": t_stall,
        "min_f_ar_after_start": None if after_start is None else float(tr.f_ar[after_start:].min()),
        "max_abs_qdot": [float(np.abs(tr.qdot[:, sl]).max()) for sl in tr.joints],
        "max_active_level1": int(tr.active.sum(axis=1).max()),
        "max_active_inequalities": int(tr.active[:, ineq].sum(axis=1).max()),
        "active_intervals": {g: tr.active_intervals(g) for g in tr.groups if not np.all(eq[tr.groups[g]])},
        "max_abs_e": [float(x) for x in np.abs(tr.e).max(axis=0)],
        "band": float(tr.band),
        "s_final": float(tr.s[-1]),
        "ticks": int(tr.ticks),
        "wall_time_s": float(tr.wall_time_s),
        "us_per_tick": float(tr.us_per_tick),
        "aborted": bool(tr.aborted[-1]),
        "reason": tr.reason,
        "stop_rows": list(tr.stop_rows),
        "backend": tr.backend,
        "peak_amplitude": float(tr.amplitude.max()) if len(tr) else 1.0,
    }
    if tr.scenario == "planar":
        out["events"] = _planar_events(tr, live)
    else:
        out["max_abs_e_gamma"] = float(np.abs(tr.e[:, 5]).max())
        # Frame 11 (t = 9.09 s, past the sphere): "there is no tracking error".
        i = _at(tr, FRAME11_T)
        after = None if i is None else tr.e[i:]
        out["max_abs_e_after_obstacle"] = (
            None if after is None else [float(np.abs(after[:, :3]).max()), float(np.abs(after[:, 3:]).max())]
        )
    return out


def _planar_events(tr: Trajectory, live: np.ndarray) -> dict[str, Any]:
    """The events of Section 7.4's frames, as times [s] (None: did not happen on a
    ``live`` tick, before a safe stop or a stall).

    Points 3 and 6 of eqs. (45)-(46) are the end-effectors. Frame 8: the y-limit
    "simultaneously active for both end-effectors"; frame 9: "the tracking error is
    zero again" (|e_xy| <= 1 cm, no y-row active); frame 10: the x-limit "active for
    one end-effector"; frame 11: an x-row and the bar angle "simultaneously active"
    (first and last instant; the paper's frame 11, 8.7 s, is near the end of its
    bar-angle interval, 7-9 s).
    """
    ex = np.linalg.norm(tr.e[:, :2], axis=1)
    ymin, xmax = tr.groups["y_min"], tr.groups["x_max"]
    both_y = tr.active[:, ymin.start + 2] & tr.active[:, ymin.start + 5] & live
    x_ee = (tr.active[:, xmax.start + 2] | tr.active[:, xmax.start + 5]) & live
    x_any = tr.group_active("x_max") & live
    angle = tr.group_active("bar_angle") & live
    ticks_both = np.flatnonzero(both_y)
    i_both = int(ticks_both[0]) if ticks_both.size else None
    t_both = None if i_both is None else float(tr.t[i_both])
    after = np.zeros(len(tr), dtype=bool)
    if i_both is not None:
        after[i_both:] = True
    zero_again = after & (ex <= 0.01) & ~tr.group_active("y_min") & live
    intervals = tr.intervals(angle)
    longest = max(intervals, key=lambda iv: iv[1] - iv[0]) if intervals else None
    return {
        "error_at_0.35": _value_at(ex, tr, 0.35, live),  # None: the run ended, stopped or stalled before
        "error_at_1.0": _value_at(ex, tr, 1.0, live),
        "error_at_2.5": _value_at(ex, tr, 2.5, live),
        "error_at_3.7": _value_at(ex, tr, 3.7, live),
        "y_limit_both_end_effectors": t_both,
        "error_zero_after_y_limit": _first(tr, zero_again),
        "x_limit": _first(tr, x_ee),
        "x_limit_any_link_end": _first(tr, x_any),
        "x_limit_and_bar_angle": _first(tr, x_any & angle),
        "x_limit_and_bar_angle_last": _last(tr, x_any & angle),
        "x_limit_and_bar_angle_nearest_8.7": _nearest(tr, x_any & angle, 8.7),
        "bar_angle_longest_interval": longest,
        "s_at_y_limit_both": None if i_both is None else float(tr.s[i_both]),
    }


def paper_frame_times(tr: Trajectory, m: dict[str, Any] | None = None) -> tuple[np.ndarray, list[str]]:
    """Instants [s] and titles of the twelve frames of Fig. 6a-b / Fig. 10a-b.

    PUMA: the paper's instants (0, 0.91, ..., 10 s). 3R: frames 1-7 at the paper's
    instants (0-3.7 s, where our timeline agrees with the paper's); frames 8-12 at
    our instants of the events the paper's frames 8-12 show (y-limit for both
    end-effectors, error zero again, x-limit for an end-effector, the last instant
    of x-limit with bar angle, end of the path), which come earlier in our run
    (docs/reproduction.md). A frame whose event did not happen repeats the frame
    before it (its title says so; frame 12 of an unfinished path is the run's last
    tick). Instants are clipped to the run and kept in time order.

    Args:
        tr: The run.
        m: Its :func:`metrics` (computed when not given).

    Returns:
        ``(times, titles)``: 12 non-decreasing instants, and one title per frame.
    """
    paper = np.asarray(PAPER_FRAMES[tr.scenario], dtype=float)
    end = float(tr.t[-1])
    times = np.minimum(paper, end)
    notes = [""] * len(paper)
    if tr.scenario == "planar":
        m = metrics(tr) if m is None else m
        for k, key in enumerate(_PLANAR_FRAME_EVENTS, start=7):
            value = m["t_end"] if key is None else m["events"][key]
            if value is not None:
                times[k] = min(value, end)
            elif key is None:
                times[k], notes[k] = end, "path not finished"
            else:
                times[k], notes[k] = times[k - 1], "no such event in this run"
    times = np.maximum.accumulate(times)
    titles = []
    for k, (ours, theirs, note) in enumerate(zip(times, paper, notes, strict=True), start=1):
        extra = [] if abs(ours - theirs) < 0.05 and not note else [f"paper {theirs:g} s", *([note] if note else [])]
        titles.append(f"frame {k}: t = {ours:.2f} s" + (f" ({'; '.join(extra)})" if extra else ""))
    return times, titles


@dataclass(frozen=True)
class Check:
    """One headline claim of the paper compared with a run."""

    quantity: str
    paper: str
    ours: str
    ok: bool
    note: str = ""


def _error_check(quantity: str, paper: str, ev: dict, t: str, large: bool) -> Check:
    """The 3R tracking error ``|e_xy|`` at instant ``t``: at least 0.1 m (``large``) or at
    most 1 cm; fails where the run ended, stopped or stalled before ``t``."""
    x = ev[f"error_at_{t}"]
    label = f"norm e_xy({t})"
    ours = f"{label}: not reached" if x is None else f"{label} = {_fmt(x)} m"
    return Check(quantity, paper, ours, x is not None and (x >= 0.1 if large else x <= 0.01), _LIMITS[large])


_LIMITS = {True: ">= 0.1 m", False: "<= 1 cm"}


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "none"
    if isinstance(x, (list, tuple)):
        return "(" + ", ".join(_fmt(v, digits) for v in x) + ")"
    if isinstance(x, float):
        if x != 0 and not 1e-2 <= abs(x) < 1e6:  # small, and huge (a diverged run), in exponent form
            return f"{x:.{digits}g}"
        return f"{x:.{digits}f}".rstrip("0").rstrip(".") or "0"
    return str(x)


def _unit(x: Any, unit: str) -> str:
    """``_fmt(x)`` with its unit (none after "none")."""
    text = _fmt(x)
    return text if x is None else f"{text} {unit}"


def _interval_check(m: dict, group: str, paper: tuple[float, float], tol: float) -> Check:
    iv = m["active_intervals"].get(group, [])
    ours = [iv[0][0], iv[-1][1]] if iv else None
    ok = ours is not None and abs(ours[0] - paper[0]) <= tol and abs(ours[1] - paper[1]) <= tol
    return Check(
        f"{group} constraints active",
        f"{paper[0]}-{paper[1]} s",
        "none" if ours is None else f"{ours[0]:.2f}-{ours[1]:.2f} s",
        ok,
        f"+-{tol} s",
    )


def checks(m: dict, band_limit: float) -> list[Check]:
    """The paper's headline results (NOTES, "Headline results") against the metrics ``m``."""
    band = m["band"]
    out: list[Check] = []
    common = [
        Check(
            "max phi_1 (inequalities)",
            "<= 0 (within the chattering band)",
            _fmt(m["max_phi_ineq"]),
            m["max_phi_ineq"] <= band_limit,
            f"band Ts*u1+ = {band:g}; passes up to {band_limit / band - 1:.0%} above it",
        ),
        Check("max sigma_1 (inequalities)", "<= 0", _fmt(m["max_sigma_ineq"]), m["max_sigma_ineq"] <= 1e-9, "<= 1e-9"),
        Check("safe stop", "none", _stop_text(m["reason"], m.get("stop_rows", [])), not m["aborted"]),
    ]
    if m["scenario"] == "puma":
        qa, qb = m["max_abs_qdot"]
        e0_max = max(abs(x) for x in m["e0"])
        out += [
            Check("e(0)", "0", _fmt(e0_max), e0_max < 1e-4, "max abs e_i(0) < 1e-4"),
            Check(
                "max abs phi_1,eq",
                f"<= Ts*u1+ = {band:g}",
                _fmt(m["max_abs_phi_eq"], 4),
                m["max_abs_phi_eq"] <= band_limit,
                f"passes up to {band_limit / band - 1:.0%} above the band (the one-step prediction's error)",
            ),
            Check(
                "max abs sigma_1,eq", "~1e-3", _fmt(m["max_abs_sigma_eq"]), m["max_abs_sigma_eq"] <= 1.5e-3, "<= 1.5e-3"
            ),
            *common,
            _interval_check(m, "collision", (1.8, 8.2), 0.15),
            _interval_check(m, "bar_tilt", (4.4, 5.8), 0.15),
            Check(
                "e_gamma (the paper's yaw) stops growing at",
                "0.5 rad",
                _fmt(m["max_abs_e_gamma"]) + " rad",
                abs(m["max_abs_e_gamma"] - 0.5) <= 0.03,
                "+-0.03 rad",
            ),
            Check(
                "path end (full speed)",
                "t = 10 s",
                _unit(m["t_end"], "s"),
                m["t_end"] is not None and abs(m["t_end"] - 10.0) <= 0.15,
                "+-0.15 s",
            ),
            _whole_run(
                m,
                Check(
                    "f_AR",
                    "~1 throughout",
                    _share(m["frac_f_ar_below_1"], "< 1 on "),
                    m["frac_f_ar_below_1"] is not None and m["frac_f_ar_below_1"] <= 0.05,
                    "on at most 5% of ticks (the start ramp is 0.05 s)",
                ),
            ),
            _whole_run(m, Check("max abs qdot_A", "< 4 rad/s", _unit(qa, "rad/s"), qa < 4.0, "< 4 rad/s")),
            _whole_run(m, Check("max abs qdot_B", "< 2 rad/s", _unit(qb, "rad/s"), qb < 2.0, "< 2 rad/s")),
            _three_inequalities_check(m),
            Check(
                "active level-1 rows at once",
                "up to 9",
                str(m["max_active_level1"]),
                m["max_active_level1"] == 9,
                "exactly 9",
            ),
        ]
    else:
        ev = m["events"]
        e0 = m["e0"]
        out += [
            Check(
                "e(0)", "(-0.1, -0.2, 0)", _fmt(e0), np.allclose(e0, (-0.1, -0.2, 0.0), atol=1e-3), "each entry +-1e-3"
            ),
            _error_check("initial error removed by", "t ~ 0.35 s", ev, "0.35", large=False),
            _error_check("tracking error, arms stretched", "t ~ 0.7-1.7 s", ev, "1.0", large=True),
            _error_check("error zero again", "t ~ 2.3-3 s", ev, "2.5", large=False),
            _error_check("tracking error, arms stretched again", "t ~ 3.7 s", ev, "3.7", large=True),
            Check(
                "y-limit, both end-effectors",
                "t ~ 5.45 s",
                _unit(ev["y_limit_both_end_effectors"], "s"),
                _near(ev["y_limit_both_end_effectors"], 5.45, 0.5),
                "+-0.5 s",
            ),
            Check(
                "x-limit, an end-effector",
                "t ~ 6.9 s",
                _unit(ev["x_limit"], "s"),
                _near(ev["x_limit"], 6.9, 0.5),
                f"+-0.5 s; any link end: {_unit(ev['x_limit_any_link_end'], 's')}",
            ),
            _together_check(
                ev["x_limit_and_bar_angle"], ev["x_limit_and_bar_angle_last"], ev["x_limit_and_bar_angle_nearest_8.7"]
            ),
            _bar_angle_check(ev["bar_angle_longest_interval"]),
            Check("path end", "t ~ 9.7 s", _unit(m["t_end"], "s"), _near(m["t_end"], 9.7, 0.5), "+-0.5 s"),
            Check(
                "f_AR < 1",
                "most of the time",
                _share(m["frac_f_ar_below_1"]),
                m["frac_f_ar_below_1"] is not None and m["frac_f_ar_below_1"] > 0.5,
                "on more than 50% of ticks",
            ),
            Check(
                "event order y -> x -> x+angle -> end",
                "as listed",
                _order(ev, m),
                _order(ev, m) == "as listed",
                "x: an end-effector's x-row (frame 10)",
            ),
            *common,
            Check(
                "bar-length error, abs sigma_1,R",
                f"'always zero' (tolerance: Ts*u1+ = {band:g})",
                _fmt(m["max_abs_sigma_eq"]),
                m["max_abs_sigma_eq"] <= band,
                "<= Ts*u1+",
            ),
            Check(
                "max abs phi_1,R",
                f"'always zero' (tolerance: Ts*u1+ = {band:g})",
                _fmt(m["max_abs_phi_eq"], 4),
                m["max_abs_phi_eq"] <= band_limit,
                f"passes up to {band_limit / band - 1:.0%} above the band (the one-step prediction's error)",
            ),
            _three_inequalities_check(m),
            _whole_run(
                m,
                Check(
                    "joint speeds bounded",
                    "bounded",
                    _fmt(max(m["max_abs_qdot"])) + " rad/s",
                    max(m["max_abs_qdot"]) < 30.0,
                    "< 30 rad/s",
                ),
            ),
        ]
    return out


def _whole_run(m: dict, c: Check) -> Check:
    """A bound the paper states over its whole run (joint speeds, f_AR): not met by a run
    that a safe stop cut short, whose few seconds stay below it trivially (a review: a PUMA
    run stopped at 2.05 s "matched" |qdot_B| < 2 rad/s and f_AR ~1)."""
    if not m["aborted"] or not c.ok:
        return c
    ours = f"{c.ours} until the safe stop at {_fmt(m['t_safe_stop'])} s"
    return Check(c.quantity, c.paper, ours, False, f"{c.note}; over the whole run, which the stop cut short")


def _share(frac: float | None, prefix: str = "") -> str:
    """A share of ticks, or that none was there to judge (a stop or stall at the start)."""
    return "no tick before a stop or stall" if frac is None else f"{prefix}{frac:.1%} of ticks"


def _three_inequalities_check(m: dict) -> Check:
    """Both sections: "up to three" active inequality constraints at once."""
    n = m["max_active_inequalities"]
    return Check("active inequalities at once", "up to 3", str(n), n == 3, "exactly 3")


def _together_check(first: float | None, last: float | None, nearest: float | None) -> Check:
    """Frame 11 (8.7 s): an x-row and the bar angle "simultaneously active"; passes
    when ours are active together at some tick within 8.7 +- 0.5 s (``nearest``, the
    instant nearest 8.7 s at which they are). The cell gives the first-last span too."""
    ok = nearest is not None and _near(nearest, 8.7, 0.5)
    if first is None or last is None or nearest is None:
        ours = "never"
    else:
        ours = f"{first:.2f}-{last:.2f} s (first-last instant; nearest 8.7 s: {nearest:.2f} s)"
    return Check("x-limit and bar angle together", "t ~ 8.7 s", ours, ok, "active together within +-0.5 s")


def _bar_angle_check(longest: list[float] | None) -> Check:
    """Section 7.4: "the mandatory angle limitation is hit at the time interval 7-9 s"."""
    ok = longest is not None and _near(longest[0], 7.0, 0.5) and _near(longest[1], 9.0, 0.5)
    ours = "never" if longest is None else f"{longest[0]:.2f}-{longest[1]:.2f} s"
    return Check("bar-angle limit hit", "7-9 s", ours, ok, "its longest active interval, +-0.5 s")


def _near(x: float | None, target: float, tol: float) -> bool:
    return x is not None and abs(x - target) <= tol


def _order(ev: dict, m: dict) -> str:
    seq = [ev["y_limit_both_end_effectors"], ev["x_limit"], ev["x_limit_and_bar_angle"], m["t_end"]]
    if any(x is None for x in seq):
        return "incomplete"
    if all(a < b for a, b in itertools.pairwise(seq)):
        return "as listed"
    labels = ("y", "x", "x+angle", "end")
    return "different: " + " -> ".join(labels[i] for i in np.argsort(seq, kind="stable"))


def _run(name: str, literal: bool, overrides: dict, engine: str, progress: bool) -> tuple[Trajectory, float]:
    sc = make(name, literal=literal, **overrides)
    tr = simulate(sc, duration=DEFAULT_DURATION[name], engine=engine, progress=progress)
    return tr, float(sc.params.band_limit)


def sweep(name: str, *, engine: str = "auto", progress: bool = False) -> list[dict[str, Any]]:
    """Run the sensitivity sweep of :data:`SWEEPS` for one scenario.

    Args:
        name: A scenario with a sweep (``"puma"``).
        engine: ``"auto"``, ``"fast"`` or ``"reference"``.
        progress: Show progress bars.

    Returns:
        One dict per value: ``value``, ``passed`` / ``of`` (headline checks),
        ``failed`` (their names), ``max_abs_qdot`` (per robot, rad/s),
        ``active_intervals`` (first start and last end per inequality group, s)
        and ``t_end``.
    """
    field, _, values = SWEEPS[name]
    rows = []
    for value in values:
        tr, band_limit = _run(name, False, {field: value}, engine, progress)
        m = metrics(tr)
        results = checks(m, band_limit)
        rows.append(
            {
                "value": value,
                "passed": sum(c.ok for c in results),
                "of": len(results),
                "failed": [c.quantity for c in results if not c.ok],
                "max_abs_qdot": m["max_abs_qdot"],
                "active_intervals": {g: [iv[0][0], iv[-1][1]] for g, iv in m["active_intervals"].items() if iv},
                "t_end": m["t_end"],
                "max_abs_e_after_obstacle": m.get("max_abs_e_after_obstacle"),
            }
        )
    return rows


def reproduce(
    name: str,
    out: str | Path,
    *,
    engine: str = "auto",
    compare: bool = True,
    progress: bool = True,
    frames: Callable[..., Any] | None = None,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run one of the paper's experiments and write figures, metrics and a report.

    Args:
        name: ``"planar"`` (Section 7) or ``"puma"`` (Section 8).
        out: Output directory, created (with its parents) once the main run has finished:
            a run that fails or is interrupted leaves no empty folder behind.
        engine: ``"auto"``, ``"fast"`` or ``"reference"``.
        compare: Also run the variants of :data:`VARIANTS` (the Appendix as
            written) and compare them in the report.
        progress: Show progress bars.
        frames: Optional ``frames(trajectory, scenario, path, times) -> Path`` that
            draws the frame sequence (Fig. 6 / Fig. 10) at the instants of
            :func:`paper_frame_times`; it is also given ``titles=`` (one per frame) if it
            takes that keyword. Default: :func:`tpsm_envs.render.draw_frame_sequence`.
        overrides: Scenario parameters for the main run (figures, metrics,
            checks), e.g. ``{"damping": (1e-3, 0.2)}``; ``{"literal": True}``
            starts them from the Appendix as written. The variants and the
            sweep keep their own. Recorded as ``overrides`` in the metrics.

    Returns:
        The metrics dict written to ``DIR/metrics.json``.

    Raises:
        ConfigurationError: Unknown scenario, a bad override (named), or an ``out``
            that cannot be created or written.
    """
    if name not in VARIANTS:
        raise ConfigurationError("scenario", f"unknown scenario {name!r}; known: {sorted(VARIANTS)}")
    overrides = dict(overrides or {})
    literal = overrides.pop("literal", False)  # make() checks it is a bool
    sc = make(name, literal=literal, **overrides)  # bad overrides fail here, before anything is written
    out = check_output_dir(out)  # and an unusable folder here, before the runs
    tr, band_limit = _run(name, bool(literal), overrides, engine, progress)
    if literal:
        overrides = {"literal": True, **overrides}  # as recorded, and as the variants' test below reads it
    out = prepare_output_dir(out)  # created once there is something to write: a run that fails leaves no folder
    m = metrics(tr)
    m["overrides"] = overrides
    results = checks(m, band_limit)
    m["checks"] = [c.__dict__ for c in results]
    figs = []
    errors_png, supervisor_png, frames_png, supervisor_figure = _FIGURES[name]
    figs.append(plots.figure_errors(tr, out / errors_png[0], errors_png[1]))
    frame_t, frame_titles = paper_frame_times(tr, m)
    figs.append(supervisor_figure(tr, out / supervisor_png[0], supervisor_png[1], frames=frame_t))
    frame_path = out / frames_png
    draw = frames
    if draw is None:
        try:
            from tpsm_envs.render import draw_frame_sequence as draw
        except ImportError:  # rendering not available
            draw = None
    if draw is not None:
        titles = {"titles": frame_titles} if _accepts(draw, "titles") else {}
        figs.append(draw(tr, sc, frame_path, frame_t, **titles))
    variants: dict[str, Any] = {}
    if compare:
        trajs = {}
        for label, (literal, changes) in VARIANTS[name].items():
            if not literal and not changes and not overrides:
                vt, vb = tr, band_limit
            else:
                vt, vb = _run(name, literal, changes, engine, progress)
            vm = metrics(vt)
            variants[label] = {
                "metrics": vm,
                "checks": [c.__dict__ for c in checks(vm, vb)],
                "overrides": {"literal": literal, **changes},
            }
            trajs[label] = vt
        figs.append(
            plots.figure_compare(trajs, out / "variants.png", f"{name}: the Appendix as written vs the default")
        )
    m["variants"] = {
        k: {
            "t_end": v["metrics"]["t_end"],
            "reason": v["metrics"]["reason"],
            "stop_rows": v["metrics"]["stop_rows"],
            "passed": sum(c["ok"] for c in v["checks"]),
            "of": len(v["checks"]),
        }
        for k, v in variants.items()
    }
    if compare and name in SWEEPS:
        m["sweep"] = {"field": SWEEPS[name][0], "label": SWEEPS[name][1], "rows": sweep(name, engine=engine)}
    m["figures"] = [p.name for p in figs]
    (out / "metrics.json").write_text(json.dumps(_jsonable(m), indent=2))
    (out / "report.md").write_text(_report(name, m, results, variants))
    return m


def leftover_outputs(out: str | Path, m: dict[str, Any]) -> list[str]:
    """The files of a reproduction in ``out`` that the run of ``m`` did not write.

    A folder used before keeps what the earlier run wrote and this one did not (the
    other scenario's figures, or ``variants.png`` after ``compare=False``); nothing is
    deleted, this says which.

    Args:
        out: The run's output folder.
        m: Its metrics (:func:`reproduce`'s return value).

    Returns:
        The file names, sorted.
    """
    known = {"variants.png", "metrics.json", "report.md"}
    for errors_png, supervisor_png, frames_png, _ in _FIGURES.values():
        known |= {errors_png[0], supervisor_png[0], frames_png}
    written = {*m.get("figures", ()), "metrics.json", "report.md"}
    return sorted(n for n in known - written if (Path(out) / n).exists())


def _accepts(fn: Callable[..., Any], name: str) -> bool:
    """Whether ``fn`` takes the keyword argument ``name`` (or ``**kwargs``)."""
    import inspect

    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == name or p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def _md(text: str) -> str:
    """Escape a table cell for Markdown."""
    return str(text).replace("|", "\\|")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _sweep_lines(sw: dict) -> list[str]:
    rows = sw["rows"]
    groups = list(rows[0]["active_intervals"])
    after = any(r.get("max_abs_e_after_obstacle") for r in rows)
    lines = [
        "",
        f"## Sensitivity: the headline checks against {sw['label']} (field `{sw['field']}`)",
        "",
        f"| {sw['label']} | max abs qdot per robot [rad/s] | "
        + " | ".join(f"{g} active [s]" for g in groups)
        + (f" | max abs e from t = {FRAME11_T} s: position [mm], angle [rad]" if after else "")
        + " | path end [s] | checks passed | differs from the paper |",
        "| --- | --- |" + " --- |" * (len(groups) + after) + " --- | --- | --- |",
    ]
    for r in rows:
        value = r["value"][-1] if isinstance(r["value"], (list, tuple)) else r["value"]
        ivs = [r["active_intervals"].get(g) for g in groups]
        ea = r.get("max_abs_e_after_obstacle")
        lines.append(
            f"| {value:g} | "
            + ", ".join(f"{x:.2f}" for x in r["max_abs_qdot"])
            + " | "
            + " | ".join("never" if iv is None else f"{iv[0]:.2f}-{iv[1]:.2f}" for iv in ivs)
            + ((" | -" if ea is None else f" | {1e3 * ea[0]:.2f}, {ea[1]:.3f}") if after else "")
            + f" | {_fmt(r['t_end'])} | {r['passed']} of {r['of']} | {_md(', '.join(r['failed']) or 'none')} |"
        )
    return lines


def _report(name: str, m: dict, results: list[Check], variants: dict) -> str:
    title = {
        "planar": "Section 7: two planar 3R robots carrying a bar",
        "puma": "Section 8: two PUMA-762 robots carrying a bar past a sphere",
    }[name]
    lines = [
        f"# Reproduction: {title}",
        "",
        f"Engine: `{m['backend']}`; {m['ticks']} ticks in {m['wall_time_s']:.2f} s "
        f"({m['us_per_tick']:.2f} us per tick: supervisor, plant and recording every tick; one run on a "
        "shared machine, see the repository's docs/performance.md for the benchmarks).",
        *(
            [
                f"Overrides of the default parameters: `{m['overrides']}`. They apply to the headline results, "
                "the active intervals and the figures of the run; the variants and the sensitivity sweep run "
                "without them.",
                "",
            ]
            if m.get("overrides")
            else []
        ),
        "Deviations from the literal text of the paper and their reasons: the repository's docs/reproduction.md.",
        "",
        "## Headline results (" + ("with the overrides above" if m.get("overrides") else "default supervisor") + ")",
        "",
        "| quantity | paper | ours | matches | note |",
        "| --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {_md(c.quantity)} | {_md(c.paper)} | {_md(c.ours)} | {'yes' if c.ok else 'NO'} | {_md(c.note)} |"
        for c in results
    ]
    lines += ["", f"{sum(c.ok for c in results)} of {len(results)} match.", ""]
    lines += ["## Active intervals (gaps below 0.05 s bridged)", ""]
    for g, iv in m["active_intervals"].items():
        lines.append(f"- {g}: " + (", ".join(f"{a:.2f}-{b:.2f} s" for a, b in iv) if iv else "never"))
    if variants:
        labels = list(variants)
        lines += [
            "",
            "## The Appendix as written, beside the default",
            "",
            "| quantity | paper | " + " | ".join(labels) + " |",
            "| --- | --- |" + " --- |" * len(labels),
        ]
        rows = [c["quantity"] for c in variants[labels[0]]["checks"]]
        for i, q in enumerate(rows):
            paper = variants[labels[0]]["checks"][i]["paper"]
            cells = []
            for lab in labels:
                c = variants[lab]["checks"][i]
                cells.append(_md(f"{c['ours']}{'' if c['ok'] else ' (no)'}"))
            lines.append(f"| {_md(q)} | {_md(paper)} | " + " | ".join(cells) + " |")
        lines += [
            "",
            (
                "The paper's timeline (the events, the tracking errors at its frame instants, the share of ticks "
                "with f_AR < 1) is judged on the ticks before a safe stop and before the path stalls."
                if name == "planar"
                else "The share of ticks with f_AR < 1 is judged on the ticks before a safe stop and before "
                "the path stalls."
            ),
            "",
            "| run | path end | safe stop | path stalled | checks passed |",
            "| --- | --- | --- | --- | --- |",
        ]
        for lab in labels:
            vm = variants[lab]["metrics"]
            passed = sum(c["ok"] for c in variants[lab]["checks"])
            total = len(variants[lab]["checks"])
            stop = _stop_text(vm["reason"], vm.get("stop_rows", []), vm["t_safe_stop"])
            stall = "no" if vm["t_stall"] is None else f"from {_fmt(vm['t_stall'])} s"
            lines.append(f"| {lab} | {_fmt(vm['t_end'])} | {stop} | {stall} | {passed} of {total} |")
    if "sweep" in m:
        lines += _sweep_lines(m["sweep"])
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in m["figures"]]
    return "\n".join(lines) + "\n"
