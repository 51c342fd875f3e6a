"""The Trajectory's derived quantities and simulate's default duration (tpsm_envs/sim.py).

From a mutation audit (2026-12-24): ``us_per_tick``'s scale, ``row_intervals``' column,
the gap that ``intervals`` bridges (its default ``min_gap`` and its rounding to ticks) and
the default duration of ``simulate`` were pinned by no test. Each test here fails on
such a change.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import tpsm_envs
from tpsm_envs import scenarios
from tpsm_envs.supervisor import Command


@pytest.fixture(scope="module")
def short():
    """0.3 s of the paper's 3R run (600 ticks of 0.5 ms)."""
    return tpsm_envs.simulate("planar", duration=0.3)


def test_us_per_tick_is_wall_time_over_ticks_in_microseconds(short):
    tr = dataclasses.replace(short, wall_time_s=0.06)
    assert len(tr) == 600
    assert tr.us_per_tick == pytest.approx(100.0)  # 0.06 s / 600 ticks


def test_row_intervals_read_the_rows_own_column(short):
    """Row j's intervals come from column j of ``active`` (not its neighbour's)."""
    j = short.row_names.index("x_max[3]")
    active = np.zeros_like(short.active)
    active[100:200, j] = True
    tr = dataclasses.replace(short, active=active)
    assert tr.row_intervals("x_max[3]") == [[pytest.approx(tr.t[100]), pytest.approx(tr.t[199])]]
    for neighbour in (short.row_names[j - 1], short.row_names[j + 1]):
        assert tr.row_intervals(neighbour) == []
    assert tr.row_intervals("x_max[3]") == tr.intervals(active[:, j])


@pytest.mark.parametrize(
    ("gap_ticks", "pieces"),
    [(80, 1), (100, 1), (101, 2), (120, 2)],  # 0.04, 0.05, 0.0505, 0.06 s between two active ticks
)
def test_intervals_bridge_gaps_up_to_min_gap_by_default(short, gap_ticks, pieces):
    """The default ``min_gap`` is 0.05 s = 100 ticks of the 3R run: a gap of 100 ticks between
    two active ticks is bridged, one of 101 is not."""
    mask = np.zeros(len(short), dtype=bool)
    mask[[50, 50 + gap_ticks]] = True
    got = short.intervals(mask)
    assert len(got) == pieces
    assert got[0][0] == pytest.approx(short.t[50]) and got[-1][1] == pytest.approx(short.t[50 + gap_ticks])
    assert len(short.intervals(mask, min_gap=0.2)) == 1


def test_simulate_runs_twice_the_full_speed_path_time_by_default():
    """At a third of full speed the 3R path cannot end within the default duration,
    2 s_end / sdot_max: the run stops after exactly that many ticks."""
    sc = scenarios.make("planar")
    cfg = sc.supervisor.config
    expected = int(np.ceil(2.0 * sc.s_end / cfg.sdot_max / sc.sample_time - 1e-9))
    tr = tpsm_envs.simulate(sc, command=Command(speed=1.0 / 3.0))
    assert tr.t_end is None and not tr.aborted[-1]
    assert len(tr) == expected


def test_the_progress_bar_writes_its_final_line_once(capsys):
    """simulate(progress=True) ends its bar on the ticks run and the reason (here the path's end),
    written once: a refresh before close() had written the final line twice into logs."""
    from tpsm_envs import scenarios, simulate

    simulate(scenarios.make("planar"), progress=True)
    lines = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines() if line.strip()]
    final = [line for line in lines if "path finished" in line]
    assert len(final) == 1 and "12416/12416" in final[0]
    assert lines[-1] == final[0]
