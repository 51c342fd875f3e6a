"""The ``tpsm`` options reach the code they name, and the exit status follows the result.

Pinned (found by a mutation audit: each of these could be dropped without a test failing):
``tpsm reproduce`` passes ``--engine``, ``--no-compare`` and ``--quiet`` on as
``engine``, ``compare`` and ``progress`` and prints one ``differs:`` line per failing
check; ``tpsm stress`` builds its :class:`~tpsm_envs.stress.StressConfig` from
``--env``, ``--episodes``, ``--max-steps``, ``--seed``, ``--backend``, ``--jobs``,
``--override`` and ``--small``, passes ``--quiet`` as ``progress=False`` and exits with
1 when the run failed. No experiment runs: the reproduction and the stress run are
replaced by fakes that record what they were given.
"""

from __future__ import annotations

import json

import pytest

import tpsm_envs.reproduce
import tpsm_envs.stress
from tpsm_envs.cli import main
from tpsm_envs.stress import ENV_ALIASES, StressConfig


# --------------------------------------------------------------- tpsm reproduce
def _fake_result(oks):
    """What :func:`tpsm_envs.reproduce.reproduce` returns, as far as the command reads it."""
    return {
        "checks": [
            {"ok": ok, "quantity": f"quantity {i}", "paper": f"paper {i}", "ours": f"ours {i}"}
            for i, ok in enumerate(oks)
        ],
        "t_end": 9.7,
        "aborted": False,
        "reason": "",
        "us_per_tick": 1.0,
        "backend": "fast",
    }


@pytest.fixture
def reproduce_calls(monkeypatch):
    """Replace the reproduction by a fake that records (name, out, kwargs) of each call."""
    calls = []

    def fake(name, out, **kwargs):
        calls.append((name, out, kwargs))
        return _fake_result([True, False, True])

    monkeypatch.setattr(tpsm_envs.reproduce, "reproduce", fake)
    return calls


def test_reproduce_defaults_compare_show_progress_and_pick_the_engine(tmp_path, reproduce_calls):
    """Without options: engine "auto", the variants compared, progress bars on, no overrides."""
    assert main(["reproduce", "planar", "--out", str(tmp_path / "r")]) == 0
    [(name, out, kwargs)] = reproduce_calls
    assert name == "planar" and out == tmp_path / "r"
    assert kwargs == {"engine": "auto", "compare": True, "progress": True, "overrides": {}}


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_reproduce_passes_engine_no_compare_and_quiet_on(tmp_path, reproduce_calls, engine):
    """``--engine E --no-compare --quiet`` -> ``engine=E, compare=False, progress=False``."""
    argv = ["reproduce", "puma", "--out", str(tmp_path), "--engine", engine, "--no-compare", "--quiet"]
    assert main(argv) == 0
    [(name, _, kwargs)] = reproduce_calls
    assert name == "puma"
    assert kwargs["engine"] == engine
    assert kwargs["compare"] is False
    assert kwargs["progress"] is False


@pytest.mark.parametrize(
    "flag, key, value",
    [
        (["--engine", "reference"], "engine", "reference"),
        (["--no-compare"], "compare", False),
        (["--quiet"], "progress", False),
    ],
)
def test_each_reproduce_flag_changes_only_its_own_argument(tmp_path, reproduce_calls, flag, key, value):
    """One option at a time: it sets its own keyword and leaves the others at their defaults."""
    assert main(["reproduce", "planar", "--out", str(tmp_path), *flag]) == 0
    [(_, _, kwargs)] = reproduce_calls
    expected = {"engine": "auto", "compare": True, "progress": True, "overrides": {}, key: value}
    assert kwargs == expected


def test_reproduce_override_reaches_the_reproduction_as_a_tuple(tmp_path, reproduce_calls):
    """``--override damping=[0.001,0.2]`` arrives as ``overrides={"damping": (0.001, 0.2)}``."""
    assert main(["reproduce", "planar", "--quiet", "--out", str(tmp_path), "--override", "damping=[0.001,0.2]"]) == 0
    [(_, _, kwargs)] = reproduce_calls
    assert kwargs["overrides"] == {"damping": (0.001, 0.2)}


def test_reproduce_all_runs_both_scenarios_in_their_own_folders(tmp_path, reproduce_calls):
    assert main(["reproduce", "all", "--quiet", "--engine", "reference", "--out", str(tmp_path)]) == 0
    assert [(name, out) for name, out, _ in reproduce_calls] == [
        ("planar", tmp_path / "planar"),
        ("puma", tmp_path / "puma"),
    ]
    assert all(kw["engine"] == "reference" and kw["progress"] is False for _, _, kw in reproduce_calls)


def test_reproduce_prints_a_differs_line_for_each_failing_check_only(tmp_path, reproduce_calls, capsys):
    """The summary names what differs from the paper, one indented line per failing check."""
    assert main(["reproduce", "planar", "--quiet", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("planar: 2 of 3 headline results match the paper; path end t = 9.700 s;")
    differs = [line for line in lines if "differs" in line]
    assert differs == ["  differs: quantity 1: paper paper 1, ours ours 1"]


def test_reproduce_prints_no_differs_line_when_every_check_matches(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tpsm_envs.reproduce, "reproduce", lambda name, out, **kw: _fake_result([True, True]))
    assert main(["reproduce", "planar", "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 headline results match" in out and "differs" not in out


# ------------------------------------------------------------------ tpsm stress
class _FakeStress:
    """Stands in for :func:`tpsm_envs.stress.run_stress`: records (config, progress, command)
    of each call and reports ``passed``."""

    def __init__(self):
        self.calls = []
        self.passed = True

    def __call__(self, config, progress=True, command=""):
        self.calls.append((config, progress, command))
        return {"passed": self.passed}


@pytest.fixture
def stress(monkeypatch):
    """The fake stress run (passing by default); the report prints as one line."""
    fake = _FakeStress()
    monkeypatch.setattr(tpsm_envs.stress, "run_stress", fake)
    monkeypatch.setattr(tpsm_envs.stress, "format_report", lambda report: "THE REPORT")
    return fake


def test_stress_defaults_are_the_full_run_with_progress(tmp_path, stress):
    """Without options: both environments, 3000 episodes, the per-environment step limits,
    seed 0, backend "auto", one job, no overrides, a progress bar."""
    out = tmp_path / "s.json"
    assert main(["stress", "--out", str(out)]) == 0
    [(config, progress, command)] = stress.calls
    assert config == StressConfig()
    assert config.env_ids == (ENV_ALIASES["planar"], ENV_ALIASES["puma"])
    assert config.episodes == 3000
    assert config.max_steps == {ENV_ALIASES["planar"]: 320, ENV_ALIASES["puma"]: 250}
    assert (config.seed, config.backend, config.jobs, config.scenario_overrides) == (0, "auto", 1, {})
    assert progress is True
    assert command == f"tpsm stress --out {out}"
    assert json.loads(out.read_text()) == {"passed": True}


def test_stress_passes_every_option_into_its_config(tmp_path, stress):
    argv = [
        "stress",
        "--env",
        "puma",
        "--episodes",
        "5",
        "--max-steps",
        "11",
        "--seed",
        "7",
        "--backend",
        "reference",
        "--jobs",
        "3",
        "--override",
        "qdot_max=null",
        "--quiet",
        "--out",
        str(tmp_path / "s.json"),
    ]
    assert main(argv) == 0
    [(config, progress, _)] = stress.calls
    assert config.env_ids == (ENV_ALIASES["puma"],)
    assert config.episodes == 5
    assert config.max_steps == 11
    assert config.seed == 7
    assert config.backend == "reference"
    assert config.jobs == 3
    assert config.scenario_overrides == {"qdot_max": None}
    assert progress is False


@pytest.mark.parametrize(
    "flag, field, value",
    [
        (["--env", "planar"], "env_ids", (ENV_ALIASES["planar"],)),
        (["--episodes", "4"], "episodes", 4),
        (["--max-steps", "9"], "max_steps", 9),
        (["--seed", "12"], "seed", 12),
        (["--backend", "fast"], "backend", "fast"),
        (["--jobs", "2"], "jobs", 2),
    ],
)
def test_each_stress_option_sets_only_its_own_field(tmp_path, stress, flag, field, value):
    """One option at a time over the default config: exactly that field differs."""
    assert main(["stress", "--quiet", "--out", str(tmp_path / "s.json"), *flag]) == 0
    [(config, _, _)] = stress.calls
    default = StressConfig()
    assert getattr(config, field) == value != getattr(default, field)
    others = [f for f in StressConfig.__dataclass_fields__ if f != field]
    assert {f: getattr(config, f) for f in others} == {f: getattr(default, f) for f in others}


def test_stress_small_is_the_ci_preset_only_when_asked(tmp_path, stress):
    """``--small``: :meth:`StressConfig.small` (27 episodes of 20 steps), still with the other
    options; without it the full sizes."""
    out = str(tmp_path / "s.json")
    assert main(["stress", "--quiet", "--small", "--seed", "3", "--out", out]) == 0
    assert main(["stress", "--quiet", "--seed", "3", "--out", out]) == 0
    (small, _, _), (full, _, _) = stress.calls
    assert small == StressConfig.small(seed=3)
    assert (small.episodes, small.max_steps, small.seed) == (27, 20, 3)
    assert full == StressConfig(seed=3)
    assert (full.episodes, full.max_steps) == (3000, {ENV_ALIASES["planar"]: 320, ENV_ALIASES["puma"]: 250})


def test_stress_small_keeps_explicit_sizes(tmp_path, stress):
    """``--small --episodes 2 --max-steps 5``: the explicit sizes win over the preset's."""
    argv = ["stress", "--quiet", "--small", "--episodes", "2", "--max-steps", "5", "--out", str(tmp_path / "s.json")]
    assert main(argv) == 0
    [(config, _, _)] = stress.calls
    assert (config.episodes, config.max_steps) == (2, 5)


@pytest.mark.parametrize("passed, status", [(True, 0), (False, 1)])
def test_stress_exit_status_follows_the_run(tmp_path, stress, capsys, passed, status):
    """A failed stress run exits with 1 (for CI), after the report is printed and written."""
    stress.passed = passed
    out = tmp_path / "s.json"
    assert main(["stress", "--quiet", "--small", "--out", str(out)]) == status
    printed = capsys.readouterr().out.splitlines()
    assert printed == ["THE REPORT", f"Report: {out}"]
    assert out.is_file()
