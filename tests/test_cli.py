"""The ``tpsm`` command line: its output paths and options are checked before any work.

(``tpsm reproduce`` itself is tested in test_reproduction.py, ``tpsm stress`` in
test_reliability.py, ``tpsm-eval`` / ``tpsm-train`` in test_baselines.py.)
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import tpsm_envs
import tpsm_envs._paths
import tpsm_envs.stress
from tpsm_envs._paths import check_output_dir, check_output_file, prepare_output_dir
from tpsm_envs.cli import main
from tpsm_envs.errors import ConfigurationError


@pytest.fixture
def blocker(tmp_path):
    """A plain file, so that ``blocker / "x"`` can never be created."""
    path = tmp_path / "file"
    path.write_text("")
    return path


@pytest.fixture
def no_run(monkeypatch):
    """Fail the test if a stress episode or run starts."""

    def boom(*args, **kwargs):
        raise AssertionError("the stress run started")

    monkeypatch.setattr(tpsm_envs.stress, "run_episode", boom)
    return boom


# ------------------------------------------------------------------ helpers
def test_check_output_dir_creates_nothing(tmp_path):
    assert check_output_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert not (tmp_path / "a").exists()
    assert check_output_dir(tmp_path) == tmp_path  # an existing folder is fine
    assert check_output_dir("relative/sub").as_posix() == "relative/sub"  # under the working directory
    assert list(tmp_path.iterdir()) == []  # the write probe is removed


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
def test_a_folder_nothing_can_be_made_in_is_refused_before_the_work(no_run, capsys, tmp_path):
    """Found by a fresh-install review: os.access says root may write in /proc, so tpsm stress,
    tpsm-eval and train_multiagent ran to the end and then lost the results (stress: with a raw
    traceback). Writing is now tried first."""
    for path in ("/proc/tpsm-x", "/proc/tpsm-x/y"):
        with pytest.raises(ConfigurationError, match="'/proc' is not writable"):
            check_output_dir(path)
    with pytest.raises(ConfigurationError, match="'/proc' is not writable"):
        check_output_file("/proc/tpsm-x.json")
    assert main(["stress", "--small", "--quiet", "--out", "/proc/tpsm-x.json"]) == 2
    assert capsys.readouterr().err.strip() == "tpsm: error: --out: the folder '/proc' is not writable"


def test_prepare_output_dir_creates_parents(tmp_path):
    out = prepare_output_dir(tmp_path / "a" / "b")
    assert out.is_dir() and out == tmp_path / "a" / "b"
    assert prepare_output_dir(out) == out


def test_output_dir_errors_name_the_option(blocker):
    with pytest.raises(ConfigurationError, match=r"^--out: '.*file' is a file, not a folder$"):
        check_output_dir(blocker)
    with pytest.raises(
        ConfigurationError, match=r"^--runs: cannot create the folder '.*file/x/y': '.*file' is a file$"
    ):
        prepare_output_dir(blocker / "x" / "y", option="--runs")


def test_check_output_file(tmp_path, blocker):
    assert check_output_file(tmp_path / "new" / "report.json") == tmp_path / "new" / "report.json"
    assert not (tmp_path / "new").exists()
    with pytest.raises(ConfigurationError, match=r"is a folder; give a file name, e\.g\. '.*stress\.json'"):
        check_output_file(tmp_path)
    with pytest.raises(ConfigurationError, match=r"cannot create the folder '.*file/sub': '.*file' is a file"):
        check_output_file(blocker / "sub" / "x.json")


def test_output_checks_refuse_read_only_paths(tmp_path, monkeypatch):
    """os.access stands in for a read-only file system (the tests may run as root, who may write anywhere)."""
    (tmp_path / "old.json").write_text("{}")
    monkeypatch.setattr(tpsm_envs._paths.os, "access", lambda path, mode: False)
    with pytest.raises(ConfigurationError, match=r"the folder '.*' is not writable"):
        check_output_dir(tmp_path)
    with pytest.raises(ConfigurationError, match=r"cannot create the folder '.*new': '.*' is not writable"):
        check_output_dir(tmp_path / "new")
    monkeypatch.setattr(tpsm_envs._paths.os, "access", lambda path, mode: os.path.isdir(path))
    with pytest.raises(ConfigurationError, match=r"the file '.*old\.json' is not writable"):
        check_output_file(tmp_path / "old.json")


# ------------------------------------------------------------------ tpsm stress
def test_stress_out_is_checked_before_the_run(tmp_path, no_run, capsys):
    assert main(["stress", "--small", "--env", "planar", "--quiet", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tpsm: error: --out: ") and "is a folder" in err[0]


def test_stress_bad_override_fails_once_before_any_episode(tmp_path, no_run, capsys):
    out = tmp_path / "new" / "s.json"
    assert main(["stress", "--small", "--env", "planar", "--quiet", "--override", "nope=1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and err[0].startswith("tpsm: error:"), err
    assert not out.parent.exists()  # nothing created for a failed command


def test_stress_override_outside_level_1_fails_before_any_episode(tmp_path, no_run, capsys):
    """An override that puts the default start outside level 1: the sphere on the bar."""
    argv = ["stress", "--small", "--env", "puma", "--quiet", "--out", str(tmp_path / "s.json")]
    assert main([*argv, "--override", "obstacle_center=[0.51, 1.11, 0.35]"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tpsm: error:") and "\n" not in err


@pytest.mark.parametrize("from_sys_argv", [False, True])
def test_stress_report_records_the_command_that_made_it(tmp_path, monkeypatch, from_sys_argv):
    """The JSON report names the ``tpsm stress ...`` command as typed (quoted like a shell would),
    from ``main``'s argument or, for the console script, from ``sys.argv``; and the config it ran."""
    import dataclasses
    import json
    import shlex
    import sys

    def fake(spec, config):  # no simulation: the episodes are not what this test is about
        return tpsm_envs.stress.EpisodeResult(spec=dataclasses.asdict(spec), steps=1, ticks=10, truncated=True)

    monkeypatch.setattr(tpsm_envs.stress, "run_episode", fake)
    out = tmp_path / "a dir" / "s.json"  # a space, so the command needs quoting
    argv = ["stress", "--small", "--env", "planar", "--episodes", "3", "--quiet", "--out", str(out)]
    if from_sys_argv:
        monkeypatch.setattr(sys, "argv", ["/venv/bin/tpsm", *argv])
        assert main() == 0
    else:
        assert main(argv) == 0
    report = json.loads(out.read_text())
    assert report["command"] == f"tpsm stress --small --env planar --episodes 3 --quiet --out {shlex.quote(str(out))}"
    assert "'" in report["command"]
    assert report["config"]["episodes"] == 3 and report["config"]["max_steps"] == 20  # --small's
    assert report["config"]["env_ids"] == [tpsm_envs.stress.ENV_ALIASES["planar"]]


# --------------------------------------------------------------- tpsm reproduce
def test_reproduce_unusable_out_is_one_line(blocker, capsys):
    assert main(["reproduce", "planar", "--quiet", "--out", str(blocker / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"tpsm: error: --out: cannot create the folder '{blocker / 'x'}': '{blocker}' is a file"


@pytest.mark.parametrize("error", [RuntimeError("the run failed"), KeyboardInterrupt()])
def test_a_reproduction_that_fails_during_its_run_leaves_no_folder(tmp_path, monkeypatch, error):
    """The folder used to be created before the run (a minute): a run that raised, or Ctrl-C,
    left an empty one. It is created once the main run has finished."""
    import tpsm_envs.reproduce

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(tpsm_envs.reproduce, "_run", fail)
    out = tmp_path / "a" / "b"
    with pytest.raises(type(error)):
        main(["reproduce", "planar", "--quiet", "--out", str(out)])
    assert not (tmp_path / "a").exists()
    with pytest.raises(type(error)):
        tpsm_envs.reproduce.reproduce("puma", out, progress=False)
    assert not (tmp_path / "a").exists()


def test_reproduce_all_checks_both_scenarios_before_the_first_run(tmp_path, monkeypatch, capsys):
    """Found by a review: ``reproduce all`` ran the planar experiment (a minute, files written)
    before it refused an override only the PUMA lacks or an unusable puma folder; and an empty
    --out wrote to the current folder (``all``: to /planar and /puma)."""
    import tpsm_envs.reproduce

    def boom(*args, **kwargs):
        raise AssertionError("a reproduction started")

    monkeypatch.setattr(tpsm_envs.reproduce, "reproduce", boom)
    assert main(["reproduce", "all", "--quiet", "--out", str(tmp_path / "r"), "--override", "x_max=2.3"]) == 2
    assert (
        capsys.readouterr().err.strip().startswith("tpsm: error: x_max: unknown parameter of scenario 'puma'; known:")
    )
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "puma").write_text("")
    assert main(["reproduce", "all", "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == f"tpsm: error: --out: '{tmp_path / 'r' / 'puma'}' is a file, not a folder"
    for scenario in ("planar", "all"):
        assert main(["reproduce", scenario, "--quiet", "--out", ""]) == 2
        assert capsys.readouterr().err.strip() == "tpsm: error: --out: is empty: give a folder (e.g. results)"
    assert not (tmp_path / "r" / "planar").exists()


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"tpsm {tpsm_envs.__version__}"


def test_python_dash_m_tpsm_envs_is_the_tpsm_command(tmp_path):
    """``python -m tpsm_envs`` (where the scripts directory is not on PATH) runs ``tpsm``: its
    version, and its exit status and one-line error on a bad argument."""
    import subprocess
    import sys

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "tpsm_envs", *args], capture_output=True, text=True, timeout=120, cwd=tmp_path
        )

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"tpsm {tpsm_envs.__version__}"
    proc = run("reproduce", "planar", "--quiet", "--out", "")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == "tpsm: error: --out: is empty: give a folder (e.g. results)"


# ------------------------------------------------------- without the rl extra
_HIDE_RL = (
    "import sys\n"
    "for name in ('stable_baselines3', 'torch', 'yaml', 'tensorboard'):\n"
    "    sys.modules[name] = None  # import raises ModuleNotFoundError, as in a core install\n"
)


def _run_without_rl(code: str, tmp_path):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-c", _HIDE_RL + code], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )


def test_eval_of_the_analytic_controller_needs_no_rl_extra(tmp_path):
    """``tpsm-eval --policy analytic`` is part of the core install: no SB3, PyYAML or torch."""
    out = tmp_path / "eval"
    code = (
        "from baselines.evaluate import main\n"
        f"raise SystemExit(main(['--env', 'planar', '--policy', 'analytic', '--episodes', '1', "
        f"'--max-episode-steps', '3', '--out', {str(out)!r}, '--no-progress', '--quiet']))\n"
    )
    proc = _run_without_rl(code, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (out / "results.json").is_file()


@pytest.mark.parametrize(
    "module, prog, args",
    [
        ("baselines.train", "tpsm-train", ["--algo", "ppo", "--env", "planar", "--timesteps", "64"]),
        ("baselines.train_multiagent", "train_multiagent", ["--timesteps", "64"]),
        ("baselines.evaluate", "tpsm-eval", ["--env", "planar", "--policy", "missing_model.zip"]),
    ],
)
def test_commands_that_need_the_rl_extra_say_so_in_one_line(module, prog, args, tmp_path):
    args = [*args, "--out", str(tmp_path / "out")]
    proc = _run_without_rl(f"from {module} import main\nraise SystemExit(main({args!r}))\n", tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: ")
    assert "pip install 'tpsm-envs[rl]'" in lines[0] or "not found" in lines[0]
    assert not (tmp_path / "out").exists()


def test_train_multiagent_argument_errors_and_version_need_no_rl_extra(tmp_path):
    proc = _run_without_rl("from baselines.train_multiagent import main\nmain(['--version'])\n", tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == f"train_multiagent {tpsm_envs.__version__}"
    proc = _run_without_rl("from baselines.train_multiagent import main\nmain(['--episodes', '0'])\n", tmp_path)
    assert proc.returncode == 2 and "--episodes: must be >= 1, got 0" in proc.stderr


def test_benchmark_checks_its_folders_before_any_run(blocker, tmp_path, monkeypatch, capsys):
    from baselines import benchmark

    def boom(*args, **kwargs):
        raise AssertionError("a benchmark command ran")

    monkeypatch.setattr(benchmark, "_run", boom)
    monkeypatch.setattr(benchmark, "_evaluate", boom)
    argv = ["--skip-train", "--only", "planar", "--mode", "speed"]
    assert benchmark.main([*argv, "--out", str(blocker / "x"), "--runs", str(tmp_path / "runs")]) == 2
    assert capsys.readouterr().err.startswith("python -m baselines.benchmark: error: --out: ")
    assert benchmark.main([*argv, "--out", str(tmp_path / "out"), "--runs", str(blocker / "r")]) == 2
    assert capsys.readouterr().err.startswith("python -m baselines.benchmark: error: --runs: ")
    assert benchmark.main(["--tables-only", "--out", str(tmp_path / "none")]) == 2
    assert "nothing to tabulate" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()


def test_stress_records_the_commit_of_its_own_checkout_only(tmp_path, monkeypatch):
    """machine.git_commit is this checkout's HEAD, and "" for a package installed inside
    another repository (a project's .venv): that repository's commit is not ours."""
    import shutil
    import subprocess

    import tpsm_envs.stress as stress

    if shutil.which("git") is None:
        pytest.skip("needs git")
    root = Path(stress.__file__).resolve().parent.parent
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    if head.strip():  # a checkout (not an sdist)
        assert stress._checkout_commit() == head.strip()
    other = tmp_path / "project"
    package = other / ".venv" / "site-packages" / "tpsm_envs"
    package.mkdir(parents=True)
    git = ["git", "-C", str(other), "-c", "user.name=x", "-c", "user.email=x@x"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "theirs"], check=True)
    monkeypatch.setattr(stress, "__file__", str(package / "stress.py"))
    assert stress._checkout_commit() == ""
    # A checkout of ours (its top level holds tpsm_envs/) at a path with a space, and
    # one without commits yet ("HEAD" is not a commit).
    mine = tmp_path / "my checkout"
    (mine / "tpsm_envs").mkdir(parents=True)
    git = ["git", "-C", str(mine), "-c", "user.name=x", "-c", "user.email=x@x"]
    subprocess.run([*git, "init", "-q"], check=True)
    monkeypatch.setattr(stress, "__file__", str(mine / "tpsm_envs" / "stress.py"))
    assert stress._checkout_commit() == ""
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "ours"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert len(head) == 40 and stress._checkout_commit() == head


def test_cache_shows_and_clears_only_the_kernels_files(tmp_path):
    """``tpsm cache`` names the folder of the compiled kernels and what they take;
    ``--clear`` deletes the kernels' index and object files and their digest, nothing
    else cached there, and compiles nothing (a fresh NUMBA_CACHE_DIR, fake files)."""
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}

    def tpsm(*args):
        cmd = [sys.executable, "-m", "tpsm_envs.cli", "cache", *args]
        return subprocess.run(cmd, capture_output=True, text=True, check=True, env=env).stdout.strip()

    folder, sep, rest = tpsm().partition(": ")
    assert sep and Path(folder).is_relative_to(tmp_path / "numba"), folder
    assert rest == "holds 0 kernel files, 0.0 MB"
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)  # Numba may have made it already
    kernels = [folder / "tick.run-721.py311.nbi", folder / "linalg.solve-2.py311.1.nbc", folder / "tpsm_kernels.sha256"]
    others = [folder / "user_code.f-3.py311.nbi", folder / "notes.txt"]
    for f in kernels + others:
        f.write_bytes(b"x" * 400_000)
    assert tpsm() == f"{folder}: holds 3 kernel files, 1.2 MB"
    assert tpsm("--clear") == f"{folder}: deleted 3 kernel files, 1.2 MB"
    assert not any(f.exists() for f in kernels) and all(f.exists() for f in others)
    assert tpsm() == f"{folder}: holds 0 kernel files, 0.0 MB"
    assert tpsm("--clear") == f"{folder}: deleted 0 kernel files, 0.0 MB"


@pytest.mark.parametrize(
    "checks, aborted, strict_status",
    [([True, True], False, 0), ([True, False], False, 1), ([True, True], True, 1)],
)
def test_reproduce_strict_exits_1_when_a_headline_result_differs_or_the_run_stopped(
    tmp_path, monkeypatch, capsys, checks, aborted, strict_status
):
    """Without --strict the exit status is 0 once the files are written; with it, a differing
    headline number or a safe stop gives 1 (for a CI job). The summary names a safe stop."""
    import tpsm_envs.reproduce

    def fake(name, out, **kwargs):
        return {
            "checks": [{"ok": ok, "quantity": f"q{i}", "paper": "p", "ours": "o"} for i, ok in enumerate(checks)],
            "t_end": None if aborted else 6.2,
            "aborted": aborted,
            "reason": "level1_infeasible" if aborted else "",
            "us_per_tick": 1.0,
            "backend": "fast",
        }

    monkeypatch.setattr(tpsm_envs.reproduce, "reproduce", fake)
    argv = ["reproduce", "planar", "--quiet", "--out", str(tmp_path / "r")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert ("the run ended in a safe stop (level1_infeasible)" in out) == aborted
    assert main([*argv, "--strict"]) == strict_status
    assert main(["reproduce", "all", "--quiet", "--strict", "--out", str(tmp_path / "r")]) == strict_status


def test_stress_shows_its_report_when_the_write_fails_after_the_run(blocker, monkeypatch, capsys):
    """A write that fails after the run (the folder vanished, a full disk) is one line, after
    the report has been printed; it was a raw traceback and the result was lost."""
    monkeypatch.setattr(tpsm_envs._paths, "check_output_file", lambda path, option="--out": Path(path))
    monkeypatch.setattr(tpsm_envs.stress, "run_stress", lambda config, progress, command: {"passed": True})
    monkeypatch.setattr(tpsm_envs.stress, "format_report", lambda report: "THE REPORT")
    assert main(["stress", "--small", "--quiet", "--out", str(blocker / "x.json")]) == 2
    captured = capsys.readouterr()
    assert captured.out.strip() == "THE REPORT"
    assert captured.err.strip().startswith(f"tpsm: error: --out: cannot write '{blocker / 'x.json'}': ")


# ------------------------------------------- from a review of the reproduce / stress CLIs
def test_reproduce_override_literal_runs_the_appendix_as_the_main_run(tmp_path, capsys):
    """A review: ``--override literal=true`` passed make()'s check and then crashed with
    ``TypeError: make() got multiple values for keyword argument 'literal'``. It now makes
    the Appendix as written the main run (the planar one stops: 2 of 19, as its variant)."""
    import json

    out = tmp_path / "lit"
    argv = ["reproduce", "planar", "--quiet", "--no-compare", "--out", str(out)]
    assert main([*argv, "--override", "literal=true"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["overrides"] == {"literal": True}
    assert m["reason"] == "excursion" and sum(c["ok"] for c in m["checks"]) == 2
    report = (out / "report.md").read_text()
    assert "## Headline results (with the overrides above)" in report
    assert "the variants and the sensitivity sweep run without them" in report
    assert capsys.readouterr().out.startswith("planar: 2 of 19 headline results match the paper")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ('name="puma"', "tpsm: error: name: unknown parameter of scenario 'planar'; known: "),
        ('literal="yes"', "tpsm: error: literal: must be True or False, got 'yes'"),
    ],
)
def test_reproduce_name_or_a_non_bool_literal_override_is_one_line(tmp_path, capsys, override, message):
    """A review: ``--override name=...`` gave a TypeError traceback (make's positional ``name``)."""
    out = tmp_path / "x"
    assert main(["reproduce", "planar", "--quiet", "--out", str(out), "--override", override]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and "\n" not in err
    assert not out.exists()


def test_scenario_overrides_name_is_an_unknown_parameter():
    """The environments' ``scenario_overrides`` reach the same make(): a TypeError there too."""
    import gymnasium as gym

    with pytest.raises(ConfigurationError, match="name: unknown parameter of scenario 'planar'"):
        gym.make("tpsm_envs/PlanarBarCarry-v0", scenario_overrides={"name": "puma"})
    with pytest.raises(ConfigurationError, match="name: unknown parameter of scenario 'puma'"):
        tpsm_envs.scenarios.params_for("puma", name="planar")


def test_reproduce_notes_files_an_earlier_run_left(tmp_path, capsys):
    """A review: a PUMA reproduction into a planar folder left Figs. 4-6 and variants.png beside
    its own, unmentioned. Nothing is deleted; the summary says which files this run did not write."""
    from tpsm_envs.reproduce import leftover_outputs

    for name in ("fig4_tracking_error.png", "variants.png", "notes.txt", "metrics.json"):
        (tmp_path / name).write_text("")
    m = {"figures": ["fig8_tracking_error.png", "fig9_supervisor.png", "fig10_frames.png", "variants.png"]}
    assert leftover_outputs(tmp_path, m) == ["fig4_tracking_error.png"]  # not the user's own notes.txt
    assert leftover_outputs(tmp_path, {"figures": ["fig8_tracking_error.png"]}) == [
        "fig4_tracking_error.png",
        "variants.png",
    ]
    out = tmp_path / "run"
    assert main(["reproduce", "planar", "--quiet", "--no-compare", "--out", str(out)]) == 0
    assert "also holds" not in capsys.readouterr().out  # a fresh folder
    (out / "fig8_tracking_error.png").write_text("")
    assert main(["reproduce", "planar", "--quiet", "--no-compare", "--out", str(out)]) == 0
    note = capsys.readouterr().out.splitlines()[-1]
    assert note == f"  note: {out} also holds fig8_tracking_error.png from an earlier run; this run did not write them"


def test_stress_lists_each_environment_once(capsys, no_run):
    """A review: ``--env planar planar`` ran the planar episodes twice and doubled every row."""
    assert main(["stress", "--small", "--quiet", "--env", "planar", "planar"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "tpsm: error: env: lists 'tpsm_envs/PlanarBarCarry-v0' twice (by its id or its alias); give each once"
    with pytest.raises(ConfigurationError, match="twice"):
        tpsm_envs.stress.StressConfig(env_ids=("puma", "tpsm_envs/PumaBarCarry-v0"))


def test_stress_empty_out_is_called_empty(capsys, no_run):
    """A review: ``--out ''`` was reported as "'.' is a folder" (Path('') is '.')."""
    assert main(["stress", "--small", "--quiet", "--out", ""]) == 2
    assert capsys.readouterr().err.strip() == "tpsm: error: --out: is empty: give a file name (e.g. stress.json)"
    with pytest.raises(ConfigurationError, match="is empty"):
        check_output_file("  ")


def test_a_reader_that_leaves_early_gets_no_traceback(tmp_path):
    """``tpsm reproduce ... | head -2`` ended in a BrokenPipeError traceback (found while
    checking the README's commands); it now exits quietly with status 1."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "tpsm_envs", "stress", "--small", "--env", "planar", "--quiet"]
    proc = subprocess.Popen([*argv, "--out", str(tmp_path / "s.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the report is printed
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert proc.wait(timeout=600) == 1
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
