"""The benchmark scripts run and write the JSON the docs quote (no timing is asserted).

Speed targets are checked by running the benchmarks (docs/performance.md), never by a
timed test; this only keeps the scripts from rotting.
"""

from __future__ import annotations

import itertools
import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _run(script: str, args: list[str], monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", [str(BENCH / script), *args])
    try:
        runpy.run_path(str(BENCH / script), run_name="__main__")
    except SystemExit as exc:  # a script's main() may end in sys.exit(status)
        assert exc.code in (0, None), f"{script} exited with {exc.code}"


def test_bench_tick_writes_every_figure(tmp_path, monkeypatch, capsys):
    out = tmp_path / "tick.json"
    _run("bench_tick.py", ["--quick", "--out", str(out)], monkeypatch)
    rows = {r["scenario"]: r for r in json.loads(out.read_text())["results"]}
    assert set(rows) == {"planar", "puma"}
    for name, ticks in (("planar", 12416), ("puma", 50125)):  # the whole paper runs
        r = rows[name]
        assert r["full_run_ticks"] == ticks
        for key in ("reference_us_per_tick", "fast_us_per_tick", "fast_whole_run_us_per_tick", "fast_full_run_s"):
            assert r[key] > 0.0, key
        assert r["speedup"] == pytest.approx(r["reference_us_per_tick"] / r["fast_us_per_tick"], rel=0.01)
        assert r["target_us_per_tick"] == {"planar": 1.2, "puma": 5.0}[name]
        target = r["target_us_per_tick"]
        assert r["target_met"] == (r["fast_us_per_tick"] <= target and r["fast_whole_run_us_per_tick"] <= target)
    table = capsys.readouterr().out
    assert "whole run us/tick" in table and "written" in table


def test_bench_env_writes_every_figure(tmp_path, monkeypatch, capsys):
    out = tmp_path / "env.json"
    _run("bench_env.py", ["--seconds", "0.3", "--repeats", "1", "--out", str(out)], monkeypatch)
    data = json.loads(out.read_text())
    assert "results" in data and len(data["results"]) == 2
    assert "steps/s" in capsys.readouterr().out


def test_bench_render_compares_kept_and_whole_draws(tmp_path, monkeypatch, capsys):
    out = tmp_path / "render.json"
    _run(
        "bench_render.py",
        ["--frames", "3", "--repeats", "1", "--width", "160", "--height", "120", "--out", str(out)],
        monkeypatch,
    )
    rows = json.loads(out.read_text())["results"]
    assert [r["env_id"] for r in rows] == ["tpsm_envs/PlanarBarCarry-v0", "tpsm_envs/PumaBarCarry-v0"]
    for r in rows:
        assert r["identical"] is True and r["frames"] == 3 and (r["width"], r["height"]) == (160, 120)
        assert r["speedup"] == pytest.approx(r["full_ms_per_frame"] / r["blit_ms_per_frame"])
        assert r["blit_frame_in_steps"] == pytest.approx(r["blit_ms_per_frame"] / r["step_ms"])
    assert "identical" in capsys.readouterr().out


def test_puma_readings_grid_scores_each_combination():
    """The study behind docs/reproduction.md: the default is 14 of 15 (qdot_B), and the
    paper's damping with the Appendix's switching keeps qdot_B near 2 rad/s but breaks
    level 1's band and the timeline (two of the 96 rows)."""
    mod = runpy.run_path(str(BENCH / "puma_readings.py"))
    readings = {
        "lambda_1": (0.001,),
        "lambda_2": (0.1, 0.01),
        "switching": ("predictive", "current"),
        "count_equalities": (True,),
        "f_ar0": (0.0,),
    }
    rows = mod["grid"](readings, progress=False)
    assert [(r["lambda_2"], r["switching"]) for r in rows] == [
        (0.1, "predictive"),
        (0.1, "current"),
        (0.01, "predictive"),
        (0.01, "current"),
    ]
    default = rows[0]
    assert (default["passed"], default["of"], default["failed"]) == (14, 15, ["max abs qdot_B"])
    assert default["max_abs_qdot_B"] == pytest.approx(2.125, abs=0.005)
    appendix_switching = rows[3]
    # 1.998 rad/s here; 1.998-2.028 with q(0) moved by up to 1e-7 rad (the Appendix's
    # switching follows round-off, docs/reproduction.md), so the bound is loose.
    assert 1.99 < appendix_switching["max_abs_qdot_B"] < 2.05
    assert "max phi_1 (inequalities)" in appendix_switching["failed"]
    assert "path end (full speed)" in appendix_switching["failed"]
    # The committed grid (benchmarks/results/puma_readings.json) is the same code's: its
    # predictive rows agree with this run. With q(0) moved by up to 1e-7 rad (8 draws),
    # max |qdot_B| spread over 2.124-2.125 at lambda_2 = 0.1 and 2.979-3.012 at 0.01,
    # which peaks at the bar-tilt release, hence the tolerances.
    committed = json.loads((BENCH / "results" / "puma_readings.json").read_text())["rows"]
    for r, tol in zip(rows[::2], (5e-3, 0.05), strict=True):
        (c,) = [c for c in committed if all(c[k] == r[k] for k in readings)]
        assert c["passed"] == r["passed"] and c["max_abs_qdot_B"] == pytest.approx(r["max_abs_qdot_B"], abs=tol)
    text = mod["table"](rows)
    qa, qb = default["max_abs_qdot_A"], default["max_abs_qdot_B"]
    assert text.count("\n") == len(rows) + 1
    assert f"| 0.001 | 0.1 | predictive | counted | 0 | {qa:.2f}, {qb:.3f} | 14 of 15 | max abs qdot_B |" in text


def test_planar_roundoff_study_reports_every_setting(tmp_path, monkeypatch, capsys):
    """benchmarks/planar_roundoff.py (docs/reproduction.md, the 3R round-off table) on 3 draws:
    four settings, each with its counts; the default settings finish every draw."""
    out = tmp_path / "roundoff.json"
    _run("planar_roundoff.py", ["--draws", "3", "--out", str(out)], monkeypatch)
    data = json.loads(out.read_text())
    assert data["draws"] == 3 and len(data["settings"]) == 4
    for name, s in data["settings"].items():
        assert s["draws"] == 3 and set(s["beyond_band"]) == {"> 0 bands", "> 1 bands", "> 3 bands"}
        if "default" in name:
            assert s["safe_stops"] == {} and s["finished"] == 3
            assert 6.2 < s["t_end_range"][0] <= s["t_end_range"][1] < 6.3
    assert "starts of the paper's 3R run" in capsys.readouterr().out


def _random_levels(rng, n=6, rows=(2, 3, 6)):
    return [(rng.standard_normal((m, n)), rng.standard_normal(m)) for m in rows]


def _schemes_module():
    return runpy.run_path(str(BENCH / "puma_damping_schemes.py"))


@pytest.mark.parametrize("scheme", ["smin", "smin-all", "selective"])
def test_damping_schemes_reduce_to_the_constant_damping_at_their_limits(scheme):
    """benchmarks/puma_damping_schemes.py swaps eq. (13)'s solve for a variable damping:
    with eps far above every singular value it damps by lambda_max everywhere, with
    eps = 0 not at all. Level 1 keeps its own lambda in both."""
    from tpsm_envs.supervisor import priority_solve

    solve = _schemes_module()["variable_solve"]
    rng = np.random.default_rng(7)
    for _ in range(20):
        levels = _random_levels(rng)
        x = solve(levels, (0.001, 0.01, 0.01), 1e-8, scheme, 0.3, 1e9).x
        assert np.allclose(x, priority_solve(levels, (0.001, 0.3, 0.3), 1e-8).x, rtol=1e-9, atol=1e-12)
        x = solve(levels, (0.001, 0.01, 0.01), 1e-8, scheme, 0.3, 0.0).x
        assert np.allclose(x, priority_solve(levels, (0.001, 0.0, 0.0), 1e-8).x, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="scheme"):
        solve(levels, (0.001,), 1e-8, "nakamura", 0.3, 1.0)
    with pytest.raises(ValueError, match="eps"):
        solve(levels, (0.001,), 1e-8, scheme, 0.3, -1.0)


def test_damping_schemes_between_their_limits():
    """Each scheme's damping where eps lies among the singular values, against a solve
    built by hand: the s_min schemes are priority_solve with the lambda their formula
    gives; the selective one damps each direction by its own singular value."""
    from tpsm_envs.supervisor import priority_solve

    solve = _schemes_module()["variable_solve"]
    rng = np.random.default_rng(3)
    lam_max = 0.3
    # Level 1 empty, so level 2 is solved on A_2 itself.
    a2, b2 = rng.standard_normal((4, 6)), rng.standard_normal(4)
    levels = [(np.zeros((0, 6)), np.zeros(0)), (a2, b2)]
    u, s, vt = np.linalg.svd(a2, full_matrices=False)
    eps = float(np.sqrt(s[-1] * s[-2]))  # between the two smallest singular values
    lam2 = lam_max**2 * (1 - (s[-1] / eps) ** 2)
    for scheme in ("smin", "smin-all"):
        x = solve(levels, (0.001, 0.0), 1e-8, scheme, lam_max, eps).x
        assert np.allclose(x, priority_solve(levels, (0.001, np.sqrt(lam2)), 1e-8).x, rtol=1e-10, atol=1e-12)
    lam2_each = np.where(s < eps, lam_max**2 * (1 - (s / eps) ** 2), 0.0)
    expected = vt.T @ (s / (s * s + lam2_each) * (u.T @ b2))
    assert np.allclose(solve(levels, (0.001, 0.0), 1e-8, "selective", lam_max, eps).x, expected, rtol=1e-10)
    assert not np.allclose(expected, priority_solve(levels, (0.001, np.sqrt(lam2)), 1e-8).x)
    # Level 1 of 2 rows leaves level 2 (6 rows) four directions: the other two singular
    # values of A_2 N_1 are round-off, which only smin-all counts as s_min.
    levels = _random_levels(rng)[:2]
    levels[1] = (rng.standard_normal((6, 6)), rng.standard_normal(6))
    sol1 = priority_solve(levels[:1], 0.001, 1e-8)
    kept = np.linalg.svd(levels[1][0] @ sol1.projector, compute_uv=False)[:4]
    eps = 0.5 * float(kept[-1])  # below every kept singular value, above the round-off
    undamped = priority_solve(levels, (0.001, 0.0), 1e-8).x
    assert np.allclose(solve(levels, (0.001,), 1e-8, "smin", lam_max, eps).x, undamped, rtol=1e-10)
    full = priority_solve(levels, (0.001, lam_max), 1e-8).x
    assert np.allclose(solve(levels, (0.001,), 1e-8, "smin-all", lam_max, eps).x, full, rtol=1e-10)
    assert not np.allclose(undamped, full)


def test_damping_schemes_study_runs_and_restores_the_engine(tmp_path, monkeypatch, capsys):
    """Two short rows of the study through its command line; while a scheme is on the
    reference engine solves with it (the run differs from the package's); afterwards
    the engine solves with the package's priority_solve again, also after an error."""
    import tpsm_envs.supervisor.core as core
    from tpsm_envs.scenarios import make
    from tpsm_envs.sim import simulate

    original = core.priority_solve
    out = tmp_path / "rows.json"
    _run("puma_damping_schemes.py", ["--limit", "2", "--duration", "0.2", "--quiet", "--out", str(out)], monkeypatch)
    report = json.loads(out.read_text())
    assert {"machine", "command", "seconds", "rows"} <= set(report)
    assert {"git_commit", "python", "numpy", "cpu"} <= set(report["machine"])
    rows = report["rows"]
    assert [(r["scheme"], r["lambda_max"], r["eps"]) for r in rows] == [("smin", 0.1, 0.03), ("smin", 0.1, 0.05)]
    for r in rows:
        assert r["of"] == 15 and r["passed"] + len(r["failed"]) == 15
        assert 0.0 < r["max_abs_qdot_B"] < 1.0  # the free motion of the first 0.2 s
    assert "| smin | 0.1 | 0.03 |" in capsys.readouterr().out
    assert core.priority_solve is original

    mod = _schemes_module()
    default = simulate(make("puma"), duration=0.05, engine="reference")
    with mod["damping_scheme"]("smin", 0.3, 1.0):
        damped = simulate(make("puma"), duration=0.05, engine="reference")
    assert not np.allclose(np.asarray(damped.qdot), np.asarray(default.qdot))  # the engine used the scheme
    assert core.priority_solve is original
    with pytest.raises(RuntimeError), mod["damping_scheme"]("smin", 0.1, 0.05):
        assert core.priority_solve is not original
        raise RuntimeError
    assert core.priority_solve is original
    for bad in (["--limit", "0"], ["--duration", "0"], ["--jobs", "0"]):
        with pytest.raises(SystemExit) as exc:
            mod["main"](bad)
        assert exc.value.code == 2, bad


def _committed_damping():
    return json.loads((BENCH / "results" / "puma_damping.json").read_text())


def test_committed_damping_study_holds_the_figures_the_docs_quote():
    """benchmarks/results/puma_damping.json, which docs/reproduction.md quotes: one row per
    run of the grid; none passes all fifteen checks; each run with max |qdot_B| < 2 rad/s
    misses an active-interval check; and the counts and ranges the page gives."""
    mod = _schemes_module()
    rows = _committed_damping()["rows"]
    assert [(r["scheme"], r["lambda_max"], r["eps"]) for r in rows] == [tuple(g) for g in mod["GRID"]]
    assert max(r["passed"] for r in rows) == 14
    under = [r for r in rows if r["max_abs_qdot_B"] < 2.0]
    assert len(under) == 35 and sum(r["passed"] == 14 for r in under) == 7
    assert [sum(r["scheme"] == k for r in rows) for k in mod["SCHEMES"]] == [16, 42, 9]
    intervals = {"collision constraints active", "bar_tilt constraints active"}
    for r in under:
        assert intervals & set(r["failed"]), r
    fourteen = [r for r in under if r["passed"] == 14]
    assert {r["scheme"] for r in fourteen} == {"smin-all"}
    tilt_met = [r for r in under if "bar_tilt constraints active" not in r["failed"]]
    assert len(tilt_met) == 6 and all(r in fourteen for r in tilt_met)
    assert {r["lambda_max"] for r in tilt_met} <= {0.18, 0.2, 0.22, 0.25}
    (closest,) = [r for r in fourteen if r not in tilt_met]
    assert (closest["lambda_max"], closest["eps"]) == (0.1, 0.04)
    assert round(closest["max_abs_qdot_B"], 3) == 1.983 and round(closest["late_error_rad"], 3) == 0.024
    assert round(closest["bar_tilt"][0][0], 2) == 4.65 and round(closest["collision"][-1][1], 2) == 8.22
    ends = [r["collision"][-1][1] for r in tilt_met]
    assert 7.82 < min(ends) and max(ends) < 8.0
    late = [r["late_error_rad"] for r in tilt_met]
    assert 0.11 < min(late) and max(late) < 0.29
    coll_met = [r for r in under if "collision constraints active" not in r["failed"]]
    onsets = sorted(r["bar_tilt"][0][0] for r in coll_met if r["bar_tilt"])
    assert len(coll_met) == 6 and len(onsets) == 2 and 4.6 < onsets[0] < 4.7 and 4.9 < onsets[1] < 5.0
    selective = [r["max_abs_qdot_B"] for r in rows if r["scheme"] == "selective"]
    assert 2.4 < min(selective) and max(selective) < 6.4


def test_committed_readings_grid_holds_the_figures_the_docs_quote():
    """benchmarks/results/puma_readings.json, which docs/reproduction.md quotes ("Nor does
    any combination of them"): every combination once; 14 of 15 at best, only with
    lambda = (0.001, 0.1) and predictive switching, missing qdot_B alone; the two runs
    under 2 rad/s (the paper's lambda_2, the Appendix's switching, the path from rest)
    pass 9; every predictive run keeps robot B at 2.085 rad/s or more."""
    mod = runpy.run_path(str(BENCH / "puma_readings.py"))
    rows = json.loads((BENCH / "results" / "puma_readings.json").read_text())["rows"]
    keys = list(mod["READINGS"])
    assert [tuple(r[k] for k in keys) for r in rows] == list(itertools.product(*mod["READINGS"].values()))
    most = max(r["passed"] for r in rows)
    best = [r for r in rows if r["passed"] == most]
    assert {r["passed"] for r in best} == {14} and len(best) == 4
    assert {(r["lambda_1"], r["lambda_2"], r["switching"]) for r in best} == {(0.001, 0.1, "predictive")}
    assert all(r["failed"] == ["max abs qdot_B"] and round(r["max_abs_qdot_B"], 3) == 2.125 for r in best)
    under = [r for r in rows if r["max_abs_qdot_B"] < 2.0]
    assert {(r["lambda_1"], r["lambda_2"], r["switching"], r["f_ar0"]) for r in under} == {
        (0.001, 0.01, "current", 0.0)
    }
    assert len(under) == 2 and all(r["passed"] == 9 and round(r["max_abs_qdot_B"], 3) == 1.998 for r in under)
    assert round(min(r["max_abs_qdot_B"] for r in rows if r["switching"] == "predictive"), 3) == 2.085
    variants, span, checks_ = _summary_row(_qdot_b_section(), "the five open readings")[1:4]
    qb = [r["max_abs_qdot_B"] for r in rows]
    assert (variants, span) == (str(len(rows)), f"{min(qb):.3f}-{max(qb):.2f}")
    assert checks_.startswith(f"{most} of 15")


def _qdot_b_section() -> str:
    text = (BENCH.parent / "docs" / "reproduction.md").read_text()
    return text.split("### Why max |qdot_B| is above 2 rad/s", 1)[1].split("\n## ", 1)[0]


def _summary_row(section: str, start: str) -> list[str]:
    (line,) = [ln for ln in section.splitlines() if ln.startswith(f"| {start}")]
    return [c.strip() for c in line.strip("|").split("|")]


def test_qdot_b_summary_tables_damping_rows_agree_with_the_sweep_and_the_study():
    """docs/reproduction.md opens "Why max |qdot_B| ..." with a table of what was varied.
    Its constant-damping row sums up the lambda_2 sweep further down the same section,
    its variable-damping row the committed benchmarks/results/puma_damping.json (the
    96-combination row: the next test; the other rows quote one-off experiments)."""
    section = _qdot_b_section()
    sweep = [
        _summary_row(section, lam)
        for lam in ("0.01 (the paper", "0.05 |", "**0.1 (default)**", "0.15 |", "0.19 |", "0.2 |", "0.3 |")
    ]
    qb = [float(r[1].split(",")[1].strip(" *")) for r in sweep]
    variants, span, best = _summary_row(section, "constant lambda_2")[1:4]
    assert variants == str(len(sweep)) and span == f"{min(qb):.2f}-{max(qb):.2f}"
    most = max(int(r[5].split()[0]) for r in sweep)
    assert best.startswith(f"{most} of 15"), (best, [r[5] for r in sweep])
    rows = _committed_damping()["rows"]
    qb = [r["max_abs_qdot_B"] for r in rows]
    variants, span, best = _summary_row(section, "variable level-2 damping")[1:4]
    assert variants == str(len(rows)) and span == f"{min(qb):.2f}-{max(qb):.2f}"
    assert best == f"{max(r['passed'] for r in rows)} of 15"


@pytest.mark.slow
def test_closest_variable_damping_run_still_misses_the_bar_tilt_onset():
    """The run docs/reproduction.md singles out (s_min over every singular value,
    lambda_max = 0.1, eps = 0.04), rerun on the reference engine (~50 s): robot B stays
    under 2 rad/s, the collision interval is the paper's, but the bar-tilt constraint
    becomes active later than the paper's 4.4 s allows (+-0.15 s)."""
    row = _schemes_module()["run"](("smin-all", 0.1, 0.04))
    assert row["failed"] == ["bar_tilt constraints active"]
    assert row["max_abs_qdot_B"] < 2.0
    assert row["bar_tilt"][0][0] > 4.55
    assert abs(row["collision"][-1][1] - 8.2) <= 0.15
