"""What a user who installs the wheel (not a clone) gets.

``pyproject.toml`` lists its packages by hand, because the repository's top-level
``configs/`` ships inside the wheel as the package ``baselines.configs`` (the default
YAML files of ``tpsm-train``). These tests keep that list complete and check the wheel
itself: built from this tree, it must hold every module, the configs and the licence.
"""

from __future__ import annotations

import fnmatch
import re
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
tomllib = pytest.importorskip("tomllib")  # Python >= 3.11


def _setuptools_config() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _source_packages() -> set[str]:
    """Every package (folder with ``__init__.py``) under tpsm_envs/ and baselines/."""
    found = set()
    for top in ("tpsm_envs", "baselines"):
        for init in (ROOT / top).rglob("__init__.py"):
            found.add(".".join(init.parent.relative_to(ROOT).parts))
    return found


def test_pyproject_lists_every_package():
    cfg = _setuptools_config()
    listed, wanted = set(cfg["packages"]), _source_packages() | {"baselines.configs"}
    assert listed == wanted, (
        "pyproject.toml [tool.setuptools] packages is out of date: "
        f"missing {sorted(wanted - listed)}, extra {sorted(listed - wanted)}"
    )
    assert cfg["package-dir"] == {"baselines.configs": "configs"}


def test_every_config_file_is_package_data():
    patterns = _setuptools_config()["package-data"]["baselines.configs"]
    files = [p.name for p in (ROOT / "configs").iterdir() if p.is_file()]
    left_out = [f for f in files if f != "__init__.py" and not any(fnmatch.fnmatch(f, pat) for pat in patterns)]
    assert left_out == [], f"configs/ files the wheel would leave out: {left_out}"
    assert {"ppo.yaml", "sac.yaml", "td3.yaml"} <= set(files)


def test_train_reads_its_configs_from_the_installed_package():
    import baselines
    from baselines.train import CONFIG_DIR

    for algo in ("ppo", "sac", "td3"):
        assert (CONFIG_DIR / f"{algo}.yaml").is_file()
    try:
        import baselines.configs
    except ImportError:
        # A source tree ahead of the install on sys.path (`python -m pytest` in an
        # unpacked sdist): its baselines/ has no configs/, which sits beside it.
        assert Path(baselines.__file__).resolve().parent.parent / "configs" == CONFIG_DIR
    else:
        assert Path(baselines.configs.__file__).resolve().parent == CONFIG_DIR


#: What the build reads: the wheel is built from a copy of these, never in the working
#: tree, whose build/ folder (left by earlier builds) would hide a package left out.
BUILD_INPUTS = ("pyproject.toml", "README.md", "LICENSE", "tpsm_envs", "baselines", "configs")


def test_wheel_holds_modules_configs_and_licence(tmp_path):
    """Build the wheel as pip would (isolated build, setuptools from the index)."""
    src, dist = tmp_path / "src", tmp_path / "dist"
    for name in BUILD_INPUTS:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "--wheel-dir", str(dist), str(src)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "deprecated" not in out.stderr.lower(), out.stderr[-2000:]
    (wheel,) = dist.glob("tpsm_envs-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {str(p.relative_to(ROOT)) for top in ("tpsm_envs", "baselines") for p in (ROOT / top).rglob("*.py")}
    assert expected - names == set(), f"modules missing from the wheel: {sorted(expected - names)}"
    for name in ("__init__.py", "ppo.yaml", "sac.yaml", "td3.yaml"):
        assert f"baselines/configs/{name}" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "tpsm_envs/py.typed" in names
    metadata = next(zipfile.ZipFile(wheel).read(n).decode() for n in names if n.endswith(".dist-info/METADATA"))
    assert "License-Expression: MIT" in metadata


def test_sdist_holds_what_its_tests_need(tmp_path):
    """MANIFEST.in: the sdist can run its own tests (tests/helpers.py, the docs and
    benchmark scripts they read) and has the CI script, but no caches."""
    setuptools = pytest.importorskip("setuptools")
    if tuple(int(x) for x in setuptools.__version__.split(".")[:2]) < (77, 0):
        pytest.skip("pyproject.toml needs setuptools >= 77")
    src, dist = tmp_path / "src", tmp_path / "dist"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            "__pycache__",
            ".git",
            "build",
            "dist",
            "*.egg-info",
            "runs",
            "results",
            ".*cache",
            ".venv*",
            "venv",
            ".hypothesis",
        ),
    )
    out = subprocess.run(
        [sys.executable, "-c", f"from setuptools import build_meta as b; b.build_sdist({str(dist)!r})"],
        cwd=src,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    (sdist,) = dist.glob("tpsm_envs-*.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    for name in (
        "tests/helpers.py",
        "tests/test_docs.py",
        "docs/custom-system.md",
        "docs/multiagent.md",
        "docs/images/planar_bar_carry_v0.png",
        "benchmarks/bench_tick.py",
        "benchmarks/puma_readings.py",
        "configs/ppo.yaml",
        ".ci/run",
        ".ci/oldest.txt",
        ".ci/oldest-rl.txt",
        "CITATION.cff",
        "CHANGELOG.md",
        "tpsm_envs/fast/tick.py",
    ):
        assert name in names, name
    assert not [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".nbi", ".nbc"))]


def test_one_version_and_one_author_order_everywhere():
    """pyproject.toml, ``tpsm_envs.__version__``, CITATION.cff and CHANGELOG.md's newest
    entry give one version, and the paper's authors are named in the order of its title
    page (Gracia, Sala, Garelli) in the citation file, the README and the docstrings."""
    import tpsm_envs

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    cff = (ROOT / "CITATION.cff").read_text()
    (cff_version,) = (line.split(":", 1)[1].strip() for line in cff.splitlines() if line.startswith("version:"))
    assert tpsm_envs.__version__ == version == cff_version
    changelog = (ROOT / "CHANGELOG.md").read_text()
    # "## 0.1.0 (unreleased)" or Keep a Changelog's "## [0.1.0] - date"; an "## [Unreleased]" section is skipped
    releases = [m.group(1) for line in changelog.splitlines() if (m := re.match(r"## \[?(\d[^\]\s]*)", line))]
    assert releases[0] == version, "CHANGELOG.md's newest entry is not pyproject's version"
    families = [line.split(":", 1)[1].strip() for line in cff.splitlines() if "family-names:" in line]
    assert families == ["Gracia", "Sala", "Garelli"]
    readme = (ROOT / "README.md").read_text()
    assert readme.count("Gracia, Sala and Garelli") == 1 and "F. Garelli" in readme
    for path in (
        ROOT / "README.md",
        ROOT / "pyproject.toml",
        *(ROOT / "tpsm_envs").rglob("*.py"),
        *(ROOT / "docs").rglob("*.md"),
    ):
        text = " ".join(path.read_text().split())
        assert "Gracia, Garelli" not in text, path


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            req = Requirement(line)
            (spec,) = req.specifier
            assert spec.operator == "==" and not req.extras and req.marker is None, line
            pins[canonicalize_name(req.name)] = spec.version
    return pins


def test_the_oldest_versions_ci_runs_are_the_lower_bounds_pyproject_gives():
    """.ci/oldest.txt (run by .ci/run on Python 3.10) and .ci/oldest-rl.txt pin every
    dependency of the core, dev and rl sets at its lower bound, so a bound raised or
    lowered in one place and not the other fails here."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]

    def bounds(specs: list[str]) -> dict[str, str]:
        out = {}
        for text in specs:
            req = Requirement(text)
            (spec,) = req.specifier
            assert spec.operator == ">=" and req.marker is None, f"{text}: one lower bound, no marker"
            out[canonicalize_name(req.name)] = spec.version
        return out

    core_dev, rl = bounds([*project["dependencies"], *extras["dev"]]), bounds(extras["rl"])
    assert project["requires-python"] == ">=3.10"
    for pinned, wanted in ((_pins(ROOT / ".ci" / "oldest.txt"), core_dev), (_pins(ROOT / ".ci" / "oldest-rl.txt"), rl)):
        assert set(pinned) == set(wanted)
        for name, version in pinned.items():
            assert Version(version) == Version(wanted[name]), f"{name}: pinned {version}, pyproject >={wanted[name]}"
    assert bounds(extras["video"]) == {"moviepy": core_dev["moviepy"]}
    # .ci/run installs with these pins on Python 3.10 and runs the README's test command there too.
    commands = [line.split("#", 1)[0].strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    commands = [c for c in commands if c]
    # (run_suite: a fresh venv of the given Python, the dev extra with the extra pip arguments,
    # then the README's test command)
    assert 'python -m pip install --quiet "$@" -e ".[dev]"' in commands
    assert 'run_suite "$python310" .venv-oldest "oldest supported versions" -c .ci/oldest.txt' in commands
    # and on Python 3.13 with the newest releases (the main stage runs the development Python)
    assert 'run_suite "$python313" .venv-newest "newest releases"' in commands
    assert '"$python" -m venv "$venv"' in commands
    assert sum(c.endswith("python -m pytest -q") for c in commands) == 2  # the main stage's and run_suite's
    # and lints and type-checks the tree first (mypy with pyproject.toml's setup)
    assert {"ruff check .", "mypy"} <= set(commands)
