"""The guide docs/custom-system.md runs as written and its quoted figures hold."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "custom-system.md"


@pytest.fixture(scope="module")
def guide():
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 4
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(DOC), "exec"), namespace)  # the blocks assert their own claims too
    return namespace


def test_the_guides_run_matches_its_text(guide):
    tr = guide["tr"]
    assert tr.backend == "reference"
    assert tr.t_end == pytest.approx(6.31, abs=0.01)
    (ceiling,) = tr.active_intervals("ceiling")
    assert ceiling == pytest.approx([0.90, 2.08], abs=0.01)
    assert tr.phi[:, tr.groups["ceiling"]].max() <= 1e-4
    assert tr.sigma[:, tr.groups["ceiling"]].max() == pytest.approx(-4.3e-3, abs=2e-4)
    assert np.abs(tr.e[0]).max() == pytest.approx(0.21, abs=0.005)
    (speed,) = tr.active_intervals("joint_speed")
    assert speed == pytest.approx([0.03, 0.05], abs=0.01)
    assert 3.99 < np.abs(tr.qdot).max() <= 4.0 + tr.band
    (limits,) = tr.active_intervals("joint_limits")
    assert limits == pytest.approx([2.40, 3.11], abs=0.01)
    rows = tr.groups["joint_limits"]
    ever = [name for name, on in zip(tr.row_names[rows], tr.active[:, rows].any(axis=0), strict=True) if on]
    assert ever == ["joint_limits.max[1]"]


def test_the_moving_ceiling_needs_its_time_derivative(guide):
    """With d(sigma)/dt the lowering ceiling holds; without it the tool rides
    K * 10 cm/s = 1 cm higher and crosses the ceiling, as the guide says."""
    worst = guide["worst"]
    assert worst[True] == pytest.approx(-7.5e-3, abs=3e-4)
    assert worst[False] == pytest.approx(2.5e-3, abs=3e-4)
    assert worst[False] - worst[True] == pytest.approx(0.1 * 0.1, rel=0.05)


def test_the_guides_engine_step(guide):
    summary = guide["summary"]
    assert summary.t == pytest.approx(0.5) and summary.max_excess == 0.0
    assert 0.0 < summary.s < 0.25  # the half-speed ceiling: at most 0.5 * 0.5 s
