"""The guide docs/custom-system.md runs as written and its quoted figures hold;
the links of README.md and docs/ resolve (README's as absolute URLs, for PyPI)."""

from __future__ import annotations

import json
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


# ---------------------------------------------------------------- links
ROOT = DOC.parents[1]
#: Where the README's links point: PyPI renders the README without the repository
#: around it, so its links are absolute (pages as blob URLs, images as raw files).
REPO = "https://github.com/tpsm-envs/tpsm-envs"
BLOB, RAW = f"{REPO}/blob/main/", "https://raw.githubusercontent.com/tpsm-envs/tpsm-envs/main/"
_LINK = re.compile(r"(!?)\[[^\]]*\]\(([^)\s]+)\)")


def _links(md: Path) -> list[tuple[bool, str]]:
    """``(is_image, target)`` of every inline Markdown link outside code blocks."""
    text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)
    return [(bang == "!", target) for bang, target in _LINK.findall(text)]


def _anchors(md: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown file (lower case, punctuation dropped, spaces as hyphens)."""
    seen: dict[str, int] = {}
    for heading in re.findall(r"^#+\s+(.+?)\s*$", re.sub(r"```.*?```", "", md.read_text(), flags=re.S), flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        seen[slug] = seen.get(slug, -1) + 1
        if seen[slug]:
            seen[f"{slug}-{seen[slug]}"] = 0
    return set(seen)


def _check_target(md: Path, path: str, anchor: str) -> str | None:
    """Why a link to ``path#anchor`` (relative to the repository) is broken, or None."""
    target = ROOT / path if path else md
    if not target.exists():
        return f"{md.name}: {path} does not exist"
    if anchor and target.suffix == ".md" and anchor not in _anchors(target):
        return f"{md.name}: {path or md.name} has no heading #{anchor}"
    return None


def test_readme_links_are_absolute_and_name_files_of_this_tree():
    readme = ROOT / "README.md"
    broken = []
    for is_image, target in _links(readme):
        if target.startswith("#"):
            broken.append(_check_target(readme, "", target[1:]))
            continue
        assert target.startswith(("https://", "http://")), f"README link {target!r} is relative: broken on PyPI"
        prefix = RAW if is_image else BLOB
        if target.startswith((BLOB, RAW)):
            assert target.startswith(prefix), f"README {'image' if is_image else 'link'} {target!r}: use {prefix}"
            path, _, anchor = target[len(prefix) :].partition("#")
            broken.append(_check_target(readme, path, anchor))
    assert [b for b in broken if b] == []
    urls = tomllib_loads((ROOT / "pyproject.toml").read_text())["project"]["urls"]
    assert all(url.startswith(REPO) for url in urls.values()), urls


def test_docs_links_resolve():
    broken = []
    pages = sorted((ROOT / "docs").rglob("*.md"))
    assert len(pages) >= 8
    for md in pages:
        for _, target in _links(md):
            if re.match(r"^[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            rel = (md.parent / path).resolve().relative_to(ROOT.resolve()).as_posix() if path else ""
            broken.append(_check_target(md, rel, anchor))
    assert [b for b in broken if b] == []


def tomllib_loads(text: str) -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads(text)


RESULTS = DOC.parent / "results"


def _episodes(run: str) -> list[dict]:
    return json.loads((RESULTS / "disturbed" / run / "results.json").read_text())["episodes"]


def test_results_pages_training_time_is_the_sum_of_the_runs():
    """docs/results.md's total training time is the runs' wall_time_s summed, as tables.md
    (it said 74 min, adding the planar benchmark's evaluations to the PUMA training)."""
    seconds = {"planar": 0.0, "puma": 0.0}
    for run in (RESULTS / "train").glob("*/run.json"):
        seconds["planar" if "-planar-" in run.parent.name else "puma"] += json.loads(run.read_text())["wall_time_s"]
    total = round(sum(seconds.values()) / 60)
    text = (DOC.parent / "results.md").read_text()
    assert f"Total training wall time: {total} min on one core" in text
    assert f"Total training wall time: {total} min on one core." in (RESULTS / "tables.md").read_text()
    assert f"{round(seconds['planar'] / 60)} min of training" in text
    assert f"joint-speed limits, {round(seconds['puma'] / 60)} min, on one core" in text


def test_ppo_speed_mode_slows_only_the_disturbed_planar_episodes_the_pages_say():
    """README and docs/results.md: PPO's speed-mode episodes finish with the analytic ones but
    for 11 of 45 disturbed planar episodes, which end up to 6.257 s against 6.208 s."""
    for env in ("planar", "puma"):
        analytic = [e["time_to_finish"] for e in _episodes(f"{env}-speed-analytic")]
        ppo = [e["time_to_finish"] for s in range(3) for e in _episodes(f"ppo-{env}-speed-s{s}")]
        later = [p for i, p in enumerate(ppo) if p > analytic[i % len(analytic)] + 1e-9]
        earlier = [p for i, p in enumerate(ppo) if p < analytic[i % len(analytic)] - 1e-9]
        assert not earlier
        if env == "puma":
            assert not later
        else:
            assert len(ppo) == 45 and len(later) == 11 and max(later) == pytest.approx(6.257, abs=5e-4)
            assert max(analytic) == min(analytic) == pytest.approx(6.208, abs=5e-4)
    readme = (DOC.parents[1] / "README.md").read_text()
    for text in (readme, (DOC.parent / "results.md").read_text()):
        assert "11 of its 45 disturbed planar episodes" in " ".join(text.split())
        assert "up to 6.257 s against 6.208 s" in " ".join(text.split())


def test_reproduction_pages_lambda_2_table_is_the_committed_sweep():
    """docs/reproduction.md's lambda_2 table is the sweep of docs/reproduction/puma (a review: it
    showed 7 of the sweep's 9 values while saying it is the sweep report.md prints)."""
    root = Path(__file__).resolve().parents[1]
    sweep = json.loads((root / "docs" / "reproduction" / "puma" / "metrics.json").read_text())["sweep"]["rows"]
    doc = (root / "docs" / "reproduction.md").read_text()
    start = doc.index("| lambda_2 | max \\|qdot_A\\|")
    table = doc[start:].split("\n\n", 1)[0].splitlines()[3:]  # after the header, its rule and the paper row
    rows = [[cell.strip().strip("*") for cell in line.strip("|").split("|")] for line in table]
    assert len(rows) == len(sweep)
    for cells, r in zip(rows, sweep):
        assert float(cells[0].split()[0].strip("*")) == r["value"][-1]
        assert cells[1].replace("*", "") == ", ".join(f"{x:.2f}" for x in r["max_abs_qdot"])
        ivs = r["active_intervals"]
        assert [cells[2], cells[3]] == [f"{ivs[g][0]:.2f}-{ivs[g][1]:.2f}" for g in ("collision", "bar_tilt")]
        ea = r["max_abs_e_after_obstacle"]
        assert cells[4].replace("*", "") == f"{1e3 * ea[0]:.2f}, {ea[1]:.3f}"
        assert cells[5] == f"{r['passed']} of {r['of']}"


def test_envs_pages_render_table_is_the_committed_benchmark():
    """docs/envs.md's frame times are the run of benchmarks/results/render.json (outside the
    brackets), and that run found the kept-decoration frames identical to whole draws."""
    root = Path(__file__).resolve().parents[1]
    data = json.loads((root / "benchmarks" / "results" / "render.json").read_text())
    doc = (root / "docs" / "envs.md").read_text()
    for r in data["results"]:
        assert r["identical"] is True
        name = r["env_id"].split("/")[1]
        line = next(row for row in doc.splitlines() if row.startswith(f"| {name} |"))
        cells = [c.split(" (")[0].strip() for c in line.strip("|").split("|")]
        assert cells[1:6] == [
            f"{r['blit_ms_per_frame']:.2f}",
            f"{r['full_ms_per_frame']:.2f}",
            f"{r['speedup']:.1f}",
            f"{r['step_ms']:.3f}",
            f"{r['blit_frame_in_steps']:.0f} / {r['full_frame_in_steps']:.0f}",
        ]
