"""What ``tpsm reproduce`` computes and writes, checked piece by piece on short or canned runs.

Pinned (found by a mutation audit: each of these could be changed without a test failing):

* the engine asked for reaches every simulation: the main run, the variants and the sweep;
* ``report.md``: the "matches" column is each check's verdict, "X of Y match" counts the
  passing checks, the active intervals are listed (or "never"), and the variants tables
  are there when variants ran;
* with overrides, the default variant is run again with the paper's parameters (not the
  overridden main run reused); ``variants.*.passed`` and ``sweep.rows[*].passed`` count the
  passing checks;
* the fields of :func:`~tpsm_envs.reproduce.metrics` against direct NumPy expressions on
  hand-edited trajectories (``max_abs_e`` in magnitude, ``s_final`` at the last tick,
  ``peak_amplitude`` the largest, the PUMA's angle error after the sphere including
  gamma, the most inequalities active at once for both scenarios);
* the 3R x-limit event counts either robot's end-effector; the "arms stretched" error is
  at least 0.1 m; "x-limit and bar angle together" needs a tick within 8.7 +- 0.5 s, not a first-last span over it;
* ``metrics.json`` is strict JSON (NaN and inf become null);
* the frame instants are clipped to the run.

The simulations are 0.05 s long (or replaced by fakes), the figures are not drawn.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
from helpers import passing_planar

import tpsm_envs.plots
import tpsm_envs.reproduce as rp
from tpsm_envs import simulate
from tpsm_envs.reproduce import Check, checks, metrics, paper_frame_times

BAND = 0.01
LIMIT = 1.05 * BAND


@pytest.fixture(scope="module")
def short_planar():
    """0.05 s of the 3R run (100 ticks): the path is far from finished."""
    return simulate("planar", duration=0.05, progress=False)


@pytest.fixture(scope="module")
def short_puma():
    """0.05 s of the PUMA run (250 ticks)."""
    return simulate("puma", duration=0.05, progress=False)


@pytest.fixture(scope="module")
def runs(short_planar, short_puma):
    return {"planar": short_planar, "puma": short_puma}


@pytest.fixture
def no_figures(monkeypatch):
    """Figures and frames are not drawn: each "figure" is only its path."""
    monkeypatch.setattr(tpsm_envs.plots, "figure_errors", lambda tr, path, title: path)
    monkeypatch.setattr(tpsm_envs.plots, "figure_compare", lambda trajs, path, title: path)
    for name, (errors, supervisor, frames, _) in list(rp._FIGURES.items()):
        monkeypatch.setitem(rp._FIGURES, name, (errors, supervisor, frames, lambda tr, path, title, frames: path))


def _frames(tr, sc, path, times):
    return path


def _verdicts(results):
    return sum(c.ok for c in results), len(results)


# ------------------------------------------------------------- engine reaches every run
@pytest.fixture
def engines(monkeypatch, runs):
    """Replace the simulation the reproduction module calls by the short run of the same
    scenario; record the engine (and duration) of each call."""
    calls = []

    def fake(sc, duration=None, *, engine="auto", progress=False, command=None):
        calls.append({"scenario": sc.name, "engine": engine, "duration": duration, "progress": progress})
        return runs[sc.name]

    monkeypatch.setattr(rp, "simulate", fake)
    return calls


@pytest.mark.parametrize("engine", ["reference", "fast"])
def test_run_simulates_with_the_engine_asked_for(engines, engine):
    tr, band_limit = rp._run("planar", False, {}, engine, False)
    assert [c["engine"] for c in engines] == [engine]
    assert engines[0]["duration"] == rp.DEFAULT_DURATION["planar"]
    assert band_limit == pytest.approx(1.05 * tr.band)


def test_sweep_simulates_every_value_with_the_engine_asked_for(engines):
    rows = rp.sweep("puma", engine="reference")
    assert len(rows) == len(rp.SWEEPS["puma"][2]) == len(engines)
    assert {c["engine"] for c in engines} == {"reference"}


@pytest.mark.parametrize("engine", ["reference", "fast"])
def test_reproduce_gives_the_engine_to_the_main_run_the_variants_and_the_sweep(tmp_path, engines, no_figures, engine):
    """PUMA with compare: the main run, the Appendix as written (the default variant is the
    main run) and the nine sweep values, all with the engine asked for."""
    rp.reproduce("puma", tmp_path, engine=engine, progress=False, frames=_frames)
    assert len(engines) == 1 + 1 + len(rp.SWEEPS["puma"][2])
    assert {c["engine"] for c in engines} == {engine}


# ------------------------------------------------------------- variants and sweep counts
@pytest.fixture
def canned(monkeypatch, runs):
    """Replace ``_run`` by canned short runs; the overridden main run is marked by its
    reason ("overridden"). Records (literal, overrides, engine) of each call."""
    calls = []

    def fake(name, literal, overrides, engine, progress):
        calls.append((literal, dict(overrides), engine))
        tr = runs[name]
        if overrides and not literal and name == "planar" and "damping" in overrides:
            tr = dataclasses.replace(tr, reason="overridden")
        return tr, LIMIT

    monkeypatch.setattr(rp, "_run", fake)
    return calls


def test_with_overrides_the_default_variant_is_run_again_without_them(tmp_path, canned, no_figures):
    """Found by a mutation audit: reusing the overridden main run (or re-running it with the
    overrides) as "default (predictive switching)" went unnoticed."""
    overrides = {"damping": (1e-3, 0.2)}
    m = rp.reproduce("planar", tmp_path, engine="reference", progress=False, frames=_frames, overrides=overrides)
    assert canned[0] == (False, overrides, "reference")
    assert (False, {}, "reference") in canned[1:]
    assert len(canned) == 1 + len(rp.VARIANTS["planar"])
    assert m["reason"] == "overridden"
    assert m["variants"]["default (predictive switching)"]["reason"] == ""


def test_without_overrides_the_default_variant_is_the_main_run(tmp_path, canned, no_figures):
    rp.reproduce("planar", tmp_path, progress=False, frames=_frames)
    literal_variants = [v for v in rp.VARIANTS["planar"].values() if v[0]]
    assert len(canned) == 1 + len(literal_variants)
    assert all(literal for literal, _, _ in canned[1:])


def test_variants_passed_counts_the_passing_checks(tmp_path, canned, no_figures, short_planar):
    m = rp.reproduce("planar", tmp_path, progress=False, frames=_frames)
    passed, total = _verdicts(checks(metrics(short_planar), LIMIT))
    assert 0 < passed < total - 1  # so that len() or len() - 1 would differ
    for label, v in m["variants"].items():
        assert (v["passed"], v["of"]) == (passed, total), label
    assert set(m["variants"]) == set(rp.VARIANTS["planar"])


def test_sweep_passed_counts_the_passing_checks(canned, short_puma):
    passed, total = _verdicts(results := checks(metrics(short_puma), LIMIT))
    assert 0 < passed < total - 1
    rows = rp.sweep("puma")
    assert [r["value"] for r in rows] == list(rp.SWEEPS["puma"][2])
    for r in rows:
        assert (r["passed"], r["of"]) == (passed, total)
        assert r["failed"] == [c.quantity for c in results if not c.ok]
    assert [c[1] for c in canned] == [{"damping": v} for v in rp.SWEEPS["puma"][2]]


def test_reproduce_records_the_sweep_counts(tmp_path, canned, no_figures, short_puma):
    m = rp.reproduce("puma", tmp_path, progress=False, frames=_frames)
    passed, total = _verdicts(checks(metrics(short_puma), LIMIT))
    assert [(r["passed"], r["of"]) for r in m["sweep"]["rows"]] == [(passed, total)] * len(rp.SWEEPS["puma"][2])


def test_the_written_report_shows_each_verdict_and_the_variants(tmp_path, canned, no_figures):
    """report.md written by reproduce: one "matches" cell per check equal to its verdict, the
    count of passing checks, and the tables of the variants (compare=True) or none."""
    m = rp.reproduce("planar", tmp_path / "a", progress=False, frames=_frames)
    text = (tmp_path / "a" / "report.md").read_text()
    oks = [c["ok"] for c in m["checks"]]
    assert _matches_column(text) == ["yes" if ok else "NO" for ok in oks]
    assert f"\n{sum(oks)} of {len(oks)} match.\n" in text
    assert "## The Appendix as written, beside the default" in text
    for label in rp.VARIANTS["planar"]:
        assert f"| {label} |" in text
    rp.reproduce("planar", tmp_path / "b", progress=False, frames=_frames, compare=False)
    assert "Appendix as written" not in (tmp_path / "b" / "report.md").read_text()


# ------------------------------------------------------------------------ report.md
def _section(text, header):
    """The table lines after ``header`` (up to the first blank line)."""
    lines = text.splitlines()
    start = lines.index(header) + 2  # the header and its --- line
    out = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        out.append(line)
    return out


def _cells(line):
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _matches_column(text):
    return [_cells(row)[3] for row in _section(text, "| quantity | paper | ours | matches | note |")]


def _hand_made():
    """Metrics, checks and two variants written by hand (their verdicts differ)."""
    m = {
        "backend": "fast",
        "ticks": 100,
        "wall_time_s": 0.5,
        "us_per_tick": 5.0,
        "overrides": {},
        "active_intervals": {"x_max": [[1.0, 2.5], [3.0, 4.25]], "y_min": [], "bar_angle": [[7.0, 9.0]]},
        "figures": ["fig4.png"],
    }
    results = [
        Check("alpha", "1", "1", True, "n1"),
        Check("beta", "2", "3", False, "n2"),
        Check("gamma", "4", "4", True),
        Check("delta", "5", "6", False),
    ]
    lit = [Check("alpha", "1", "9", False), Check("beta", "2", "2", True), Check("gamma", "4", "4", True)]
    dflt = [Check("alpha", "1", "1", True), Check("beta", "2", "3", False), Check("gamma", "4", "5", False)]
    variants = {
        "Appendix as written": {
            "metrics": {"t_end": None, "reason": "excursion", "t_safe_stop": 1.5, "t_stall": None},
            "checks": [c.__dict__ for c in lit],
        },
        "default (predictive switching)": {
            "metrics": {"t_end": 9.7, "reason": "", "t_safe_stop": None, "t_stall": 8.0},
            "checks": [c.__dict__ for c in dflt],
        },
    }
    return m, results, variants


def test_report_matches_column_is_each_checks_verdict():
    m, results, variants = _hand_made()
    text = rp._report("planar", m, results, variants)
    rows = _section(text, "| quantity | paper | ours | matches | note |")
    assert [_cells(r) for r in rows] == [
        ["alpha", "1", "1", "yes", "n1"],
        ["beta", "2", "3", "NO", "n2"],
        ["gamma", "4", "4", "yes", ""],
        ["delta", "5", "6", "NO", ""],
    ]


def test_report_counts_the_passing_checks():
    m, results, variants = _hand_made()
    text = rp._report("planar", m, results, variants)
    assert "\n2 of 4 match.\n" in text
    assert "\n1 of 1 match.\n" in rp._report("planar", m, results[:1], {})
    assert "\n0 of 1 match.\n" in rp._report("planar", m, results[1:2], {})


def test_report_lists_the_active_intervals():
    m, results, variants = _hand_made()
    lines = rp._report("planar", m, results, variants).splitlines()
    start = lines.index("## Active intervals (gaps below 0.05 s bridged)")
    assert lines[start + 2 : start + 5] == [
        "- x_max: 1.00-2.50 s, 3.00-4.25 s",
        "- y_min: never",
        "- bar_angle: 7.00-9.00 s",
    ]


def test_report_has_the_variants_tables_when_given():
    """Per check: each variant's value with " (no)" where it fails; per run: path end, safe
    stop, stall and the count of passing checks."""
    m, results, variants = _hand_made()
    text = rp._report("planar", m, results, variants)
    assert "## The Appendix as written, beside the default" in text
    rows = _section(text, "| quantity | paper | Appendix as written | default (predictive switching) |")
    assert [_cells(r) for r in rows] == [
        ["alpha", "1", "9 (no)", "1"],
        ["beta", "2", "2", "3 (no)"],
        ["gamma", "4", "4", "5 (no)"],
    ]
    runs = _section(text, "| run | path end | safe stop | path stalled | checks passed |")
    assert [_cells(r) for r in runs] == [
        ["Appendix as written", "none", "excursion at 1.5 s", "no", "2 of 3"],
        ["default (predictive switching)", "9.7", "none", "from 8 s", "1 of 3"],
    ]


def test_report_without_variants_has_no_variants_tables():
    m, results, _ = _hand_made()
    text = rp._report("planar", m, results, {})
    assert "Appendix as written" not in text and "| run |" not in text


# ------------------------------------------------------------------- metrics fields
def test_max_abs_e_is_the_largest_magnitude_per_component(short_planar):
    e = np.zeros_like(short_planar.e)
    e[3, 0], e[5, 0], e[7, 1], e[9, 2] = -0.7, 0.3, 0.2, -0.05
    m = metrics(dataclasses.replace(short_planar, e=e))
    assert m["max_abs_e"] == pytest.approx(list(np.abs(e).max(axis=0)))
    assert m["max_abs_e"] == pytest.approx([0.7, 0.2, 0.05])


def test_s_final_is_s_at_the_last_tick(short_planar):
    s = np.linspace(0.1, 0.4, len(short_planar))
    assert metrics(dataclasses.replace(short_planar, s=s))["s_final"] == pytest.approx(0.4)


def test_peak_amplitude_is_the_largest_amplitude(short_planar):
    amplitude = np.ones(len(short_planar))
    amplitude[40] = 2.5
    assert metrics(dataclasses.replace(short_planar, amplitude=amplitude))["peak_amplitude"] == 2.5


def test_puma_angle_error_after_the_obstacle_counts_gamma(short_puma):
    """max_abs_e_after_obstacle[1] is over all three angles from frame 11 (9.09 s) on, the
    paper's yaw gamma (e[:, 5]) included; max_abs_e_gamma is over the whole run. The run's
    clock is moved to 9.0-9.2 s so that it passes frame 11."""
    tr = short_puma
    t = np.linspace(9.0, 9.2, len(tr))
    i = int(np.searchsorted(t, rp.FRAME11_T))
    e = np.zeros_like(tr.e)
    e[:i, 5] = 0.9  # before frame 11: not counted after the obstacle
    e[i:, 3] = 0.1
    e[i:, 5] = -0.4
    e[i:, 0] = 0.02
    m = metrics(dataclasses.replace(tr, t=t, e=e))
    assert m["max_abs_e_after_obstacle"] == pytest.approx([0.02, 0.4])
    assert m["max_abs_e_after_obstacle"][1] == pytest.approx(float(np.abs(e[i:, 3:]).max()))
    assert m["max_abs_e_gamma"] == pytest.approx(0.9)


@pytest.mark.parametrize("scenario", ["planar", "puma"])
@pytest.mark.parametrize("count", [1, 2, 4])
def test_max_active_inequalities_counts_the_inequality_rows_at_one_tick(runs, scenario, count):
    """Every equality row active throughout, ``count`` inequality rows at one tick and one
    at another: the most inequalities at once is ``count`` (equalities not counted)."""
    tr = runs[scenario]
    eq = tr.equality
    ineq_rows = np.flatnonzero(~eq)
    active = np.zeros_like(tr.active)
    active[:, eq] = True
    active[10, ineq_rows[:count]] = True
    active[20, ineq_rows[-1]] = True
    m = metrics(dataclasses.replace(tr, active=active))
    assert m["max_active_inequalities"] == int(active[:, ~eq].sum(axis=1).max()) == count
    assert m["max_active_level1"] == int(eq.sum()) + count


# ---------------------------------------------------------------- 3R events and rules
@pytest.mark.parametrize(
    "row, end_effector",
    [("x_max[3]", True), ("x_max[6]", True), ("x_max[2]", False), ("x_max[5]", False)],
)
def test_x_limit_event_is_either_robots_end_effector(short_planar, row, end_effector):
    """Frame 10: the x-limit "active for one end-effector", point 3 (robot 1) or point 6
    (robot 2); another link end's x-row is only ``x_limit_any_link_end``."""
    tr = short_planar
    i = 30
    active = np.zeros_like(tr.active)
    active[i:50, tr.row_names.index(row)] = True
    ev = metrics(dataclasses.replace(tr, active=active))["events"]
    assert ev["x_limit_any_link_end"] == pytest.approx(float(tr.t[i]))
    if end_effector:
        assert ev["x_limit"] == pytest.approx(float(tr.t[i]))
    else:
        assert ev["x_limit"] is None


def _failing(events):
    m = copy.deepcopy(passing_planar())
    m["events"].update(events)
    return {c.quantity for c in checks(m, LIMIT) if not c.ok}


@pytest.mark.parametrize(
    "key, quantity",
    [("error_at_1.0", "tracking error, arms stretched"), ("error_at_3.7", "tracking error, arms stretched again")],
)
def test_arms_stretched_error_is_at_least_10_cm(key, quantity):
    assert _failing({key: 0.1}) == set()
    assert _failing({key: 0.099}) == {quantity}
    assert _failing({key: 0.02}) == {quantity}


@pytest.mark.parametrize("nearest, ok", [(8.2, True), (9.2, True), (8.15, False), (9.25, False), (None, False)])
def test_together_check_needs_a_tick_within_8_7_plus_minus_0_5_s(nearest, ok):
    """Frame 11 (8.7 s +- 0.5 s): the check reads the together-instant nearest 8.7 s, so
    a first-last span over the window (contacts at 7.0 s and 9.6 s) does not pass by itself."""
    events = {
        "x_limit_and_bar_angle": 7.0,
        "x_limit_and_bar_angle_last": 9.6,
        "x_limit_and_bar_angle_nearest_8.7": nearest,
    }
    assert _failing(events) == (set() if ok else {"x-limit and bar angle together"})


def test_together_instant_is_the_one_nearest_8_7_s(short_planar):
    """``x_limit_and_bar_angle_nearest_8.7`` is the tick nearest 8.7 s at which an x-row
    and the bar angle are active together (hand-set rows of a 0.05 s run: ticks 10 and 40,
    and an x-row alone at tick 45, which does not count)."""
    tr = short_planar
    active = np.zeros_like(tr.active)
    x, angle = tr.row_names.index("x_max[2]"), tr.row_names.index("bar_angle")
    active[[10, 40], x] = active[[10, 40], angle] = True
    active[45, x] = True
    ev = metrics(dataclasses.replace(tr, active=active))["events"]
    assert ev["x_limit_and_bar_angle_nearest_8.7"] == pytest.approx(float(tr.t[40]))
    assert ev["x_limit_and_bar_angle"] == pytest.approx(float(tr.t[10]))
    assert ev["x_limit_and_bar_angle_last"] == pytest.approx(float(tr.t[40]))
    assert metrics(tr)["events"]["x_limit_and_bar_angle_nearest_8.7"] is None  # never together in 0.05 s


# ------------------------------------------------------------------ JSON and frames
def test_jsonable_turns_nan_and_inf_into_null():
    """metrics.json is strict JSON: non-finite floats (Python or NumPy) become null."""
    x = {
        "a": float("nan"),
        "b": [np.float64(np.inf), -math.inf, 1.5, np.float32(np.nan)],
        "c": (np.int64(3), np.bool_(True), np.float64(2.0)),
        "d": {"e": np.float64(-np.inf), "f": None, "g": "text"},
    }
    y = rp._jsonable(x)
    assert y == {"a": None, "b": [None, None, 1.5, None], "c": [3, True, 2.0], "d": {"e": None, "f": None, "g": "text"}}
    assert json.loads(json.dumps(y, allow_nan=False)) == y


@pytest.mark.parametrize("scenario", ["planar", "puma"])
def test_frame_times_are_clipped_to_a_run_shorter_than_them(runs, scenario):
    """A 0.05 s run: every one of the twelve instants is within the run, the last its end."""
    tr = runs[scenario]
    times, titles = paper_frame_times(tr)
    assert len(times) == len(titles) == 12
    assert np.all(times <= tr.t[-1])
    assert times[0] == 0.0 and times[-1] == pytest.approx(float(tr.t[-1]))


@pytest.mark.parametrize("name", ["planar", "puma"])
def test_the_committed_reproduction_checks_are_those_the_code_gives_its_metrics(name):
    """docs/reproduction/NAME/metrics.json (the README's and docs/reproduction.md's figures)
    holds the checks that tpsm_envs.reproduce.checks gives its own metrics: a change of a
    check's rule, threshold or wording fails here until the committed run is redone."""
    from pathlib import Path

    from tpsm_envs.scenarios import params_for

    path = Path(__file__).resolve().parents[1] / "docs" / "reproduction" / name / "metrics.json"
    committed = json.loads(path.read_text())
    again = [dataclasses.asdict(c) for c in checks(committed, params_for(name).band_limit)]
    assert again == committed["checks"]


def test_fmt_writes_huge_values_in_exponent_form():
    """A review: a diverged run (``--override Ts=0.5``) printed a 36-digit integer in report.md."""
    from tpsm_envs.reproduce import _fmt

    assert _fmt(1.5e36) == "1.5e+36"
    assert _fmt(-2.0e7) == "-2e+07"
    assert _fmt(123456.7) == "123456.7"
    assert _fmt(0.5) == "0.5" and _fmt(0.004) == "0.004" and _fmt(0.0) == "0" and _fmt(2.125) == "2.125"
