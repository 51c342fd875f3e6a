"""The benchmark scripts run and write the JSON the docs quote (no timing is asserted).

Speed targets are checked by running the benchmarks (docs/performance.md), never by a
timed test; this only keeps the scripts from rotting.
"""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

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
