"""The baselines (issue 6): policies, the evaluation CLI, SB3 training with resume, user errors.

Runs are tiny so the file stays within a few minutes even on the reference
engine: a short agent period (``control_dt = 0.002`` s: 4 supervisor ticks per
step for the planar task, 10 for PUMA), short time limits, a few thousand
training steps at most. The backend is ``"auto"``: the compiled engine when it
is available.
"""

from __future__ import annotations

import csv
import gc
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from packaging.version import Version

pytest.importorskip("stable_baselines3")


import stable_baselines3
from helpers import FAST_ENV, small_env

from baselines.common import BaselinesError, make_env, parse_assignments, resolve_env_id
from baselines.evaluate import METRICS, evaluate_policy
from baselines.evaluate import main as eval_main
from baselines.policies import AnalyticPolicy, RandomPolicy, SB3Policy, detect_algorithm, load_policy
from baselines.train import load_config, train

pytestmark = pytest.mark.rl

ENVS = ("planar", "puma")
MODES = ("speed", "reference", "speed+reference")
K = {"planar": 3, "puma": 6}  # size of the coordination vector
FAST = FAST_ENV
#: The fields issue 6 asks of results.json (aggregates), by name.
FIELDS = (
    "return",
    "cost",
    "violations",
    "aborts",
    "success_rate",
    "time_to_finish",
    "intervention_rate",
    "rms_tracking_error",
)
#: A tiny PPO run (planar: 4 ticks a step, 50 steps an episode).
TINY_PPO = {
    "n_envs": 2,
    "n_steps": 256,
    "batch_size": 128,
    "n_epochs": 2,
    "max_episode_steps": 50,
    "eval_episodes": 1,
    "env_kwargs": FAST,
}


def run_cli(module: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``python -m module args`` as a user would."""
    return subprocess.run(
        [sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=600, cwd=Path(__file__).parent
    )


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    """PPO on planar for 2048 steps, checkpoints every 512, evaluations every 1024."""
    out = tmp_path_factory.mktemp("ppo_planar")
    train(
        "ppo",
        "planar",
        overrides={**TINY_PPO, "total_timesteps": 2048, "checkpoint_freq": 512, "eval_freq": 1024},
        out=out,
        progress=False,
    )
    return out


@pytest.fixture(scope="module")
def models(ppo_run, tmp_path_factory) -> dict[str, Path]:
    """A saved .zip for each environment (PUMA: a 256-step PPO run)."""
    out = tmp_path_factory.mktemp("ppo_puma")
    overrides = {**TINY_PPO, "n_envs": 1, "total_timesteps": 256, "checkpoint_freq": 0, "eval_freq": 0}
    overrides["max_episode_steps"] = 20
    train("ppo", "puma", overrides=overrides, out=out, progress=False)
    return {"planar": ppo_run / "model.zip", "puma": out / "model.zip"}


# ------------------------------------------------------------------ policies
@pytest.mark.parametrize("name", ENVS)
@pytest.mark.parametrize("mode", MODES)
def test_analytic_policy_is_the_neutral_action(name, mode):
    """Speed entry +1 (when the mode has one), zero offsets; single and batched observations."""
    env = small_env(name, mode)
    policy = AnalyticPolicy.from_env(env)
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs)
    expected = np.zeros(env.action_space.shape, dtype=np.float32)
    if mode != "reference":
        expected[0] = 1.0
    assert action.shape == ({"speed": 1, "reference": K[name], "speed+reference": K[name] + 1}[mode],)
    np.testing.assert_array_equal(action, expected)
    assert state is None
    batch, _ = policy.predict(np.stack([obs] * 3), state=None, episode_start=np.ones(3, bool), deterministic=False)
    np.testing.assert_array_equal(batch, np.tile(expected, (3, 1)))
    assert env.action_space.contains(action)
    env.close()


def test_analytic_policy_same_run_in_every_action_mode():
    """The neutral action is the paper's controller whatever the action mode: identical trajectories."""
    finals = []
    for mode in MODES:
        env = small_env("planar", mode, steps=15)
        records = evaluate_policy(AnalyticPolicy.from_env(env), env, 1, seed=0)
        finals.append((records[0]["t_end"], records[0]["progress"], records[0]["rms_tracking_error"]))
        env.close()
    assert finals[0] == finals[1] == finals[2]
    assert finals[0][1] > 0  # it moved along the path


def test_analytic_policy_rejects_inconsistent_construction():
    env = small_env("planar", "reference")
    with pytest.raises(BaselinesError, match="action mode"):
        AnalyticPolicy(env.action_space, "fast-forward")
    with pytest.raises(BaselinesError, match="one action entry"):
        AnalyticPolicy(env.action_space, "speed")
    with pytest.raises(BaselinesError, match="dimensions"):
        AnalyticPolicy.from_env(env).predict(np.zeros((2, 2, 41)))


def test_random_policy_is_seeded_and_in_bounds():
    env = small_env("puma", "speed+reference")
    obs, _ = env.reset(seed=0)
    a = RandomPolicy.from_env(env, seed=3)
    b = RandomPolicy.from_env(env, seed=3)
    acts_a = np.array([a.predict(obs)[0] for _ in range(20)])
    acts_b = np.array([b.predict(obs)[0] for _ in range(20)])
    np.testing.assert_array_equal(acts_a, acts_b)
    assert acts_a.shape == (20, 7) and np.all(np.abs(acts_a) <= 1.0)
    assert acts_a.std(axis=0).min() > 0.1  # actually random
    batch, _ = a.predict(np.stack([obs] * 4))
    assert batch.shape == (4, 7) and batch.dtype == np.float32
    a.set_seed(3)
    np.testing.assert_array_equal(a.predict(obs)[0], acts_b[0])


def test_load_policy_by_name_and_file(models, tmp_path):
    env = small_env("planar")
    assert isinstance(load_policy("analytic", env), AnalyticPolicy)
    assert isinstance(load_policy("random", env, seed=1), RandomPolicy)
    model = load_policy(models["planar"], env)
    assert isinstance(model, SB3Policy) and model.algo == "ppo"
    assert model.metadata["env"] == resolve_env_id("planar") and model.action_mode("planar") == "speed"
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,)
    assert model.predict(np.stack([obs] * 2))[0].shape == (2, 1)
    # Detection from the zip alone, without the sidecar.
    bare = tmp_path / "bare.zip"
    bare.write_bytes(models["planar"].read_bytes())
    assert detect_algorithm(bare) == "ppo"
    with pytest.raises(BaselinesError, match="unknown policy 'greedy'"):
        load_policy("greedy", env)
    with pytest.raises(BaselinesError, match="model file not found"):
        load_policy(tmp_path / "missing.zip", env)
    # A run folder of tpsm-train stands for its model.zip (it was "model file not found").
    run = load_policy(models["planar"].parent, env)
    assert run.path == models["planar"] and run.algo == "ppo"
    np.testing.assert_array_equal(run.predict(obs, deterministic=True)[0], action)
    with pytest.raises(BaselinesError, match=r"is a folder without a model\.zip; give the model file"):
        load_policy(tmp_path, env)
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(BaselinesError, match="not a stable-baselines3 model"):
        load_policy(tmp_path / "junk.zip", env)
    with pytest.raises(BaselinesError, match="action_mode 'reference'"):
        load_policy(models["planar"], small_env("planar", "reference"))


# --------------------------------------------------------------- evaluation
@pytest.mark.filterwarnings("ignore:.*was trained with:UserWarning")  # short test episodes, on purpose
@pytest.mark.parametrize("name", ENVS)
@pytest.mark.parametrize("kind", ["analytic", "random", "zip"])
def test_eval_cli_every_policy_type_both_envs(name, kind, models, tmp_path):
    """tpsm-eval writes results.json (issue 6 fields, per episode and aggregated), results.csv, results.png."""
    policy = str(models[name]) if kind == "zip" else kind
    out = tmp_path / "eval"
    rc = eval_main(
        [
            *["--env", name, "--policy", policy, "--episodes", "2", "--seeds", "0", "1", "--out", str(out)],
            *["--max-episode-steps", "8", "--env-kwargs", "control_dt=0.002", "--no-progress", "--quiet"],
        ]
    )
    assert rc == 0
    data = json.loads((out / "results.json").read_text())
    assert data["env"] == resolve_env_id(name) and data["action_mode"] == "speed"
    assert data["policy_type"] == {"zip": "ppo"}.get(kind, kind)
    assert data["seeds"] == [0, 1] and data["counts"]["episodes"] == 4 and len(data["episodes"]) == 4
    for field in FIELDS:
        agg = data["aggregates"][field]
        assert set(agg) >= {"mean", "std", "n"}, field
    episode_keys = {m.episode_key for m in METRICS}
    for record in data["episodes"]:
        assert episode_keys <= set(record)
        assert record["length"] == 8 and record["success"] == 0 and record["time_to_finish"] is None
    assert data["aggregates"]["time_to_finish"]["n"] == 0  # no episode finished the path in 8 steps
    assert data["aggregates"]["violations"]["mean"] == 0.0 and data["aggregates"]["aborts"]["mean"] == 0.0
    assert set(data["per_seed"]) == {"0", "1"}
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 4 and {"seed", "episode", "return", "cost", "violations"} <= set(rows[0])
    assert (out / "results.png").stat().st_size > 10_000


def test_eval_metrics_of_a_finished_path():
    """On the paper's run (analytic, planar, full path) the metrics say what the paper says."""
    env = make_env("planar", action_mode="speed")
    (rec,) = evaluate_policy(AnalyticPolicy.from_env(env), env, 1, seed=0)
    assert rec["success"] == 1 and rec["abort"] == 0 and rec["violations"] == 0
    t_end = rec["time_to_finish"]
    # s_end = 2 pi - 0.1 at sdot_max = 1 /s, plus the start from rest (f_AR rises from 0).
    assert 2 * np.pi - 0.1 <= t_end < 2 * np.pi - 0.1 + 0.2
    assert 0 < rec["intervention_rate"] < 1 and rec["rms_tracking_error"] > 0
    # The reward (default weights) summed over the episode, from the metrics alone: progress 100
    # for the whole path, time -t_end, intervention -rate * t_end (tick-weighted), tracking
    # -10 * mean(e^T W_2 e) * t_end with W_2 = diag(1, 1, 0.1) (step-sampled, hence approx).
    tracking = 10 * (rec["rms_tracking_error"] ** 2 + 0.1 * rec["rms_angle_error"] ** 2) * t_end
    expected = 100 - t_end - rec["intervention_rate"] * t_end - tracking
    assert rec["return"] == pytest.approx(expected, abs=0.02 * tracking)
    env.close()


def test_eval_stochastic_random_is_reproducible(tmp_path):
    args = ["--env", "planar", "--policy", "random", "--seeds", "5", "--episodes", "2"]
    args += ["--max-episode-steps", "6", "--env-kwargs", "control_dt=0.002", "--no-progress", "--quiet"]
    for sub in ("a", "b"):
        assert eval_main([*args, "--out", str(tmp_path / sub)]) == 0
    a, b = (json.loads((tmp_path / s / "results.json").read_text())["episodes"] for s in ("a", "b"))
    assert [r["return"] for r in a] == [r["return"] for r in b]


def test_eval_video_and_module_entry(tmp_path):
    """``python -m baselines.evaluate`` prints the table; --video records the first episode of each seed."""
    out = tmp_path / "video"
    proc = run_cli(
        "baselines.evaluate",
        *["--env", "tpsm_envs/PlanarBarCarry-v0", "--policy", "analytic", "--episodes", "2", "--seeds", "0"],
        *["--max-episode-steps", "5", "--env-kwargs", "control_dt=0.02", "--out", str(out), "--video"],
    )
    assert proc.returncode == 0, proc.stderr
    for label in ("return", "cost", "violations beyond band", "aborts", "success rate", "time to finish"):
        assert label in proc.stdout
    assert "shield intervention rate" in proc.stdout and "RMS tracking error" in proc.stdout
    videos = sorted((out / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000  # the first episode only
    assert f"wrote 1 video to {out / 'videos'}: PlanarBarCarry-v0-seed0-episode-0.mp4" in proc.stdout
    import imageio_ffmpeg  # moviepy's writer

    meta = next(imageio_ffmpeg.read_frames(str(videos[0])))
    assert meta["fps"] == pytest.approx(50.0)  # the environment's 1 / control_dt: real time
    # Into the same folder with another seed: the earlier seed's video goes (results.json lists one seed).
    args = ["--env", "planar", "--episodes", "1", "--seeds", "3", "--max-episode-steps", "5", "--out", str(out)]
    assert eval_main([*args, "--video", "--no-progress", "--quiet"]) == 0
    assert [v.name for v in (out / "videos").glob("*.mp4")] == ["PlanarBarCarry-v0-seed3-episode-0.mp4"]


def test_eval_video_without_moviepy_is_one_line_and_makes_no_folder(tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "moviepy" else real(name, *a))
    out = tmp_path / "video"
    argv = ["--env", "planar", "--policy", "analytic", "--episodes", "1", "--max-episode-steps", "3"]
    assert eval_main([*argv, "--out", str(out), "--video", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "tpsm-eval: error: --video needs moviepy: pip install 'tpsm-envs[video]'"
    assert not out.exists()


@pytest.mark.parametrize("yaml_installed", [True, False])
def test_parse_assignments_reads_numbers_lists_and_flags(yaml_installed, monkeypatch):
    """``--env-kwargs`` / ``--set`` values: YAML, or without PyYAML (a core install) JSON plus the
    numbers JSON does not spell (``.04`` and ``2.`` were refused as strings by the number checks)."""
    if not yaml_installed:
        monkeypatch.setitem(sys.modules, "yaml", None)  # import yaml raises ImportError
    items = ["a=.04", "b=2.", "c=3e-4", "d=[64, 64]", "e=true", "f=null", "g=speed", "h=", "i.j=1"]
    got = parse_assignments(items)
    want = {"a": 0.04, "b": 2.0, "c": 3e-4, "d": [64, 64], "e": True, "f": None, "g": "speed", "h": None, "i.j": 1}
    assert got == want
    assert type(got["i.j"]) is int and type(got["a"]) is float
    with pytest.raises(BaselinesError, match="must look like KEY=VALUE"):
        parse_assignments(["novalue"])


@pytest.mark.parametrize("key", ["action_mode", "max_episode_steps", "backend", "render_mode"])
def test_env_kwargs_must_not_repeat_an_own_argument(key, tmp_path, capsys):
    """``--env-kwargs action_mode=...`` was overridden by --action-mode's default and
    ``max_episode_steps=...`` was applied but recorded as null: both are refused, naming the key."""
    value = {"action_mode": "reference", "max_episode_steps": 5, "backend": "fast", "render_mode": "rgb_array"}[key]
    with pytest.raises(BaselinesError, match=rf"^env_kwargs must not set {key}: it has its own option \("):
        make_env("planar", env_kwargs={key: value})
    out = tmp_path / "eval"
    argv = ["--env", "planar", "--policy", "analytic", "--episodes", "1", "--env-kwargs", f"{key}={value}"]
    assert eval_main([*argv, "--out", str(out), "--no-progress", "--quiet"]) == 2
    assert f"env_kwargs must not set {key}" in capsys.readouterr().err
    assert not (out / "results.json").exists()


# ----------------------------------------------------------------- training
@pytest.mark.filterwarnings("ignore:.*was trained with:UserWarning")  # short test episodes, on purpose
def test_training_end_to_end(ppo_run, tmp_path):
    """train -> checkpoints, Monitor cost, TensorBoard, evaluation vs analytic -> resume -> evaluate the model."""
    run = json.loads((ppo_run / "run.json").read_text())
    assert run["algo"] == "ppo" and run["num_timesteps"] == 2048 and run["action_mode"] == "speed"
    ckpts = sorted(p.name for p in (ppo_run / "checkpoints").glob("*.zip"))
    assert "model_1024_steps.zip" in ckpts and "model_2048_steps.zip" in ckpts
    monitor = (ppo_run / "monitor" / "0.monitor.csv").read_text().splitlines()
    assert monitor[1].split(",") == ["r", "l", "t", "episode_cost", "episode_violations", "is_success"]
    assert len(monitor) > 2
    assert list((ppo_run / "tb").glob("PPO_1/events.out.tfevents.*"))
    evals = json.loads((ppo_run / "eval" / "evaluations.json").read_text())
    assert evals["analytic"]["return"]["mean"] is not None
    assert [h["timesteps"] for h in evals["history"]] == [1024, 2048]
    assert (ppo_run / "best_model.zip").is_file()
    # The last evaluation is of the saved final model: 2048 is the last step of a
    # rollout, and PPO's last update comes after it (an evaluation there would
    # score the model before that update).
    from stable_baselines3 import PPO

    final = PPO.load(ppo_run / "model.zip", device="cpu")
    env = make_env("planar", action_mode="speed", max_episode_steps=50, env_kwargs=FAST)
    again = evaluate_policy(final, env, 1, seed=evals["seed"], deterministic=True)
    assert again[0]["return"] == pytest.approx(evals["history"][-1]["model"]["return"]["mean"], rel=1e-9)
    assert run["final_eval"]["return"] == pytest.approx(again[0]["return"], rel=1e-9)

    # Resume from the 1024-step checkpoint to 3072 steps in all: the count goes on from 1024,
    # and what the run made after 1024 is set aside (a review: a best_model.zip from the
    # abandoned branch was left, and reported a return no evaluation of the run had).
    before = {name: (ppo_run / name).read_bytes() for name in ("model.zip", "checkpoints/model_2048_steps.zip")}
    rc = subprocess.run(
        [
            *[sys.executable, "-m", "baselines.train"],
            *["--resume", str(ppo_run / "checkpoints" / "model_1024_steps.zip")],
            *["--timesteps", "3072", "--no-progress"],
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert rc.returncode == 0, rc.stderr
    # Rollouts of 256 steps x 2 envs, 2 epochs each. The count goes on from the checkpoint's: SB3
    # saves it at step 1024, after the second rollout is collected and before it is trained on
    # (1 rollout trained, 2 updates), and the resumed run trains 4 more (1024 -> 3072): 10.
    assert "3072 timesteps (n_updates 10) in" in rc.stdout and "learning_starts" not in rc.stderr
    run = json.loads((ppo_run / "run.json").read_text())
    assert run["resumed_at_timesteps"] == 1024 and run["num_timesteps"] == 3072 and run["n_updates"] == 10
    assert (ppo_run / "checkpoints" / "model_3072_steps.zip").is_file()
    assert not list((ppo_run / "tb").glob("PPO_2"))  # the same TensorBoard run continues
    evals = json.loads((ppo_run / "eval" / "evaluations.json").read_text())
    assert [h["timesteps"] for h in evals["history"]] == [1024, 2048, 3072]
    from stable_baselines3 import PPO

    assert PPO.load(ppo_run / "model.zip", device="cpu").num_timesteps == 3072
    aside = ppo_run / "discarded" / "after_1024_steps"
    assert "does not continue" in rc.stderr and str(aside) in rc.stderr
    assert sorted(p.name for p in (aside / "checkpoints").iterdir()) == ["model_1536_steps.zip", "model_2048_steps.zip"]
    assert {name: (aside / name).read_bytes() for name in before} == before
    branch = json.loads((aside / "eval" / "evaluations.json").read_text())
    assert [(h["timesteps"], h["final"]) for h in branch["history"]] == [(1024, False), (2048, True)]
    assert [h["final"] for h in evals["history"]] == [False, False, True]
    # best_model.zip is the model of the run's best evaluation, and scores it again.
    returns = {h["timesteps"]: h["model"]["return"]["mean"] for h in evals["history"]}
    best_at = evals["best_model_timesteps"]
    assert returns[best_at] == max(returns.values())
    for path in (ppo_run / "best_model.zip", ppo_run / "eval" / "best" / f"model_{best_at}_steps.zip"):
        best = PPO.load(path, device="cpu")
        assert best.num_timesteps == best_at
        again = evaluate_policy(best, env, 1, seed=evals["seed"], deterministic=True)
        assert again[0]["return"] == pytest.approx(returns[best_at], rel=1e-9)

    out = tmp_path / "eval"
    args = ["--env", "planar", "--policy", str(ppo_run / "model.zip"), "--episodes", "1", "--seeds", "0"]
    assert eval_main([*args, "--max-episode-steps", "5", "--out", str(out), "--no-progress", "--quiet"]) == 0
    assert json.loads((out / "results.json").read_text())["policy_type"] == "ppo"


def _zip(path: Path, text: str, year: int = 2026) -> None:
    """A stand-in for a stable-baselines3 model file: a zip with one member (dated ``year``)."""
    import zipfile

    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(zipfile.ZipInfo("data", date_time=(year, 1, 1, 0, 0, 0)), text)


def _unzip(path: Path) -> str:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return z.read("data").decode()


def _fake_run(folder: Path, entries: list[tuple], best_at, made: int, copies: bool = True) -> None:
    """A run folder's files as :class:`baselines.train.Rewind` reads them (no training).

    ``entries``: (timesteps, return[, final]); a checkpoint at each timesteps; with
    ``copies`` the eval/best/ copy of each best so far; ``best_at="absent"``: an
    evaluations.json from before best_model_timesteps."""
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "eval" / "best").mkdir(parents=True)
    history, best = [], -np.inf
    for n, r, *final in entries:
        _zip(folder / "checkpoints" / f"model_{n}_steps.zip", f"ckpt {n}")
        history.append({"timesteps": n, "model": {"return": {"mean": r}}, "final": bool(final and final[0])})
        if r > best and copies:
            best = r
            _zip(folder / "eval" / "best" / f"model_{n}_steps.zip", f"best {n}")
    data = {"history": history, **({} if best_at == "absent" else {"best_model_timesteps": best_at})}
    (folder / "eval" / "evaluations.json").write_text(json.dumps(data))
    _zip(folder / "best_model.zip", f"best {best_at}")
    _zip(folder / "model.zip", "final")
    (folder / "run.json").write_text(json.dumps({"num_timesteps": made}))
    (folder / "config.yaml").write_text("seed: 0\n")


@pytest.mark.parametrize(
    ("returns", "best_at", "copies", "expect_best_at", "best_bytes"),
    [
        ((5.0, 1.0, 2.0), 100, True, 100, "best 100"),  # the best is before the resume point: it stays
        ((1.0, 4.0, 9.0), 300, True, 200, "best 200"),  # after it: the copy of the best kept one
        ((5.0, 1.0, 2.0), "absent", False, 100, "best absent"),  # a folder from before eval/best/: kept
        ((1.0, 4.0, 9.0), "absent", False, None, None),  # ... or set aside, for the next evaluation to write
    ],
)
def test_a_rewound_resume_sets_the_later_branch_aside(tmp_path, returns, best_at, copies, expect_best_at, best_bytes):
    from baselines.train import Rewind

    _fake_run(tmp_path, list(zip((100, 200, 300), returns, strict=True)), best_at, made=300, copies=copies)
    (tmp_path / "config.yaml").write_text("seed: 0\nlearning_rate: 0.0\n")  # as the resumed run rewrites it
    plan = Rewind.plan(tmp_path, 200, config_text="seed: 0\n")
    assert (tmp_path / "checkpoints" / "model_300_steps.zip").is_file()  # plan() touches nothing
    assert [h["timesteps"] for h in plan.kept] == [100, 200] and plan.best_at == expect_best_at
    assert plan.apply()
    aside = tmp_path / "discarded" / "after_200_steps"
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "model_100_steps.zip",
        "model_200_steps.zip",
    ]
    assert _unzip(aside / "checkpoints" / "model_300_steps.zip") == "ckpt 300"
    for name in ("model.zip", "run.json"):  # the branch's final model and its record
        assert (aside / name).is_file() and not (tmp_path / name).exists()
    assert (aside / "config.yaml").read_text() == "seed: 0\n"  # the branch's settings, to resume it with
    if copies:  # and the copies of its kept ancestors' best models (a checkpoint there resumes as a run)
        assert _unzip(aside / "eval" / "best" / "model_100_steps.zip") == "best 100"
    branch = json.loads((aside / "eval" / "evaluations.json").read_text())
    assert [h["timesteps"] for h in branch["history"]] == [100, 200, 300]
    if best_bytes is None:
        assert not (tmp_path / "best_model.zip").exists()
    else:
        assert _unzip(tmp_path / "best_model.zip") == best_bytes
    assert (aside / "best_model.zip").is_file() == (best_bytes != f"best {best_at}")
    assert (aside / "eval" / "best" / "model_300_steps.zip").is_file() == (copies and returns[2] == 9.0)


def test_a_resume_from_the_last_checkpoint_drops_the_final_evaluation(tmp_path):
    """From a review: the final evaluation at T scored model.zip, the model after the last
    update, which model_T_steps.zip is not; a resume from that checkpoint keeps neither
    that evaluation nor its best-model copy, and the best becomes the copy at 100."""
    from baselines.train import Rewind

    _fake_run(tmp_path, [(100, 1.0), (200, 3.0, True)], 200, made=200)
    plan = Rewind.plan(tmp_path, 200)
    assert [h["timesteps"] for h in plan.kept] == [100] and plan.best_at == 100
    assert plan.apply()
    aside = tmp_path / "discarded" / "after_200_steps"
    assert _unzip(tmp_path / "best_model.zip") == "best 100"
    assert _unzip(aside / "eval" / "best" / "model_200_steps.zip") == "best 200"
    assert _unzip(aside / "model.zip") == "final" and (tmp_path / "checkpoints" / "model_200_steps.zip").is_file()
    # From model.zip itself the final evaluation is the resumed model's: nothing is set aside.
    other = tmp_path / "other"
    _fake_run(other, [(100, 1.0), (200, 3.0, True)], 200, made=200)
    plan = Rewind.plan(other, 200, from_final=True)
    assert plan.best_at == 200 and not plan.needed and not plan.apply()
    assert not (other / "discarded").exists() and (other / "model.zip").is_file()


def test_a_rewound_resume_restores_a_missing_best_model_from_its_copy(tmp_path):
    from baselines.train import Rewind

    _fake_run(tmp_path, [(100, 1.0), (200, 4.0)], 200, made=200)
    (tmp_path / "best_model.zip").unlink()
    plan = Rewind.plan(tmp_path, 200, from_final=True)
    assert plan.best_at == 200 and plan.apply()
    assert _unzip(tmp_path / "best_model.zip") == "best 200" and not (tmp_path / "discarded").exists()


def test_a_rewound_resume_of_a_folder_without_final_flags_finds_the_final_evaluation(tmp_path):
    """Entries from before the 'final' flag: the one at run.json's timesteps was the final one."""
    from baselines.train import Rewind

    _fake_run(tmp_path, [(100, 1.0), (200, 3.0)], 200, made=200)
    data = json.loads((tmp_path / "eval" / "evaluations.json").read_text())
    for entry in data["history"]:
        del entry["final"]
    (tmp_path / "eval" / "evaluations.json").write_text(json.dumps(data))
    assert [h["timesteps"] for h in Rewind.plan(tmp_path, 200).kept] == [100]
    assert [h["timesteps"] for h in Rewind.plan(tmp_path, 200, from_final=True).kept] == [100, 200]


def test_best_model_zip_is_made_to_agree_with_its_record(tmp_path):
    """From a review: an interrupt between saving best_model.zip and writing
    evaluations.json left the two disagreeing; a folder whose copies are gone left
    best_model_timesteps naming a file that is not there."""
    from baselines.train import Rewind

    _fake_run(tmp_path, [(100, 1.0), (200, 4.0)], 200, made=200)
    _zip(tmp_path / "best_model.zip", "a newer best, not yet recorded")
    plan = Rewind.plan(tmp_path, 200, from_final=True)
    assert plan.best_at == 200 and plan.apply()
    assert _unzip(tmp_path / "best_model.zip") == "best 200"
    assert (tmp_path / "discarded" / "after_200_steps" / "best_model.zip").is_file()

    other = tmp_path / "other"
    _fake_run(other, [(100, 1.0), (200, 4.0)], 200, made=200, copies=False)
    (other / "best_model.zip").unlink()
    plan = Rewind.plan(other, 200, from_final=True)
    assert plan.best_at is None and plan.needed  # the evaluator rewrites best_model_timesteps


def test_two_saves_of_one_model_count_as_the_same_model(tmp_path):
    """A resume of best_model.zip that holds the final model counts as from model.zip (a review):
    two saves of one model differ only in the zip's timestamps."""
    from baselines.train import _same_model

    _zip(tmp_path / "a.zip", "weights")
    _zip(tmp_path / "b.zip", "weights", year=2027)
    _zip(tmp_path / "c.zip", "other weights")
    (tmp_path / "d.zip").write_bytes(b"not a zip")
    assert (tmp_path / "a.zip").read_bytes() != (tmp_path / "b.zip").read_bytes()
    assert _same_model(tmp_path / "a.zip", tmp_path / "b.zip")
    assert not _same_model(tmp_path / "a.zip", tmp_path / "c.zip")
    assert not _same_model(tmp_path / "a.zip", tmp_path / "d.zip")


def test_best_copies_are_pruned_to_those_a_resume_can_need(tmp_path):
    """eval/best/ keeps the best model as of each checkpoint and the current best, and each
    checkpoint's rewind still finds its copy; a final evaluation at a checkpoint's timesteps
    scored model.zip, not that checkpoint."""
    from baselines.train import Rewind, _prune_best_copies

    for n in (200, 400, 600):
        _zip(tmp_path / "checkpoints" / f"model_{n}_steps.zip", f"ckpt {n}")
    history = []
    for n in range(100, 700, 100):  # every evaluation a new best; the last one final
        history.append({"timesteps": n, "model": {"return": {"mean": float(n)}}, "final": n == 600})
        _zip(tmp_path / "eval" / "best" / f"model_{n}_steps.zip", f"best {n}")
        _prune_best_copies(tmp_path, history, n)
    names = sorted(p.name for p in (tmp_path / "eval" / "best").iterdir())
    assert names == [f"model_{n}_steps.zip" for n in (200, 400, 500, 600)]
    data = {"history": history, "best_model_timesteps": 600}
    (tmp_path / "eval" / "evaluations.json").write_text(json.dumps(data))
    _zip(tmp_path / "best_model.zip", "best 600")
    (tmp_path / "run.json").write_text(json.dumps({"num_timesteps": 600}))
    for n, best in ((200, 200), (400, 400), (600, 500)):
        plan = Rewind.plan(tmp_path, n)
        assert plan.best_at == best and plan.best_from == tmp_path / "eval" / "best" / f"model_{best}_steps.zip"
    assert Rewind.plan(tmp_path, 600, from_final=True).best_at == 600


def test_training_prunes_best_copies_no_checkpoint_needs(tmp_path, monkeypatch):
    """Evaluations every 128 steps, every one a new best (patched returns), and a checkpoint
    every 512: eval/best/ keeps the checkpoints' bests and the current one."""
    import baselines.train as tr
    from baselines.train import _steps_of

    real, calls = tr.evaluate_policy, []

    def rising(policy, *args, **kwargs):  # the model's returns rise at each evaluation
        records = real(policy, *args, **kwargs)
        if not isinstance(policy, tr.AnalyticPolicy):
            calls.append(1)
            records = [{**r, "return": float(len(calls))} for r in records]
        return records

    monkeypatch.setattr(tr, "evaluate_policy", rising)
    overrides = {**TINY_PPO, "total_timesteps": 1024, "checkpoint_freq": 512, "eval_freq": 128}
    train("ppo", "planar", overrides=overrides, out=tmp_path, progress=False)
    record = json.loads((tmp_path / "eval" / "evaluations.json").read_text())
    steps = [h["timesteps"] for h in record["history"]]
    assert len(steps) == len(calls) >= 4 and record["best_model_timesteps"] == steps[-1] == 1024
    # the bests as of the checkpoints at 512 and 1024 (the model before the last update) and
    # the final model's; not those replaced in between
    kept = sorted(_steps_of(p) for p in (tmp_path / "eval" / "best").iterdir())
    assert steps == list(range(128, 1025, 128)) and kept == [512, 896, 1024]
    assert tr._same_model(tmp_path / "best_model.zip", tmp_path / "eval" / "best" / "model_1024_steps.zip")


def test_a_final_best_model_holds_model_zips_model(models):
    """The PUMA run evaluates once, at its end: best_model.zip is then model.zip's model, so
    a resume of it is a resume from the final model (nothing is set aside)."""
    from baselines.train import _same_model

    run = models["puma"].parent
    assert json.loads((run / "eval" / "evaluations.json").read_text())["best_model_timesteps"] == 256
    assert _same_model(run / "best_model.zip", run / "model.zip")
    assert _same_model(run / "eval" / "best" / "model_256_steps.zip", run / "model.zip")


def test_a_best_model_copy_resumes_in_its_run_folder():
    from baselines.train import _run_dir_of

    assert _run_dir_of(Path("runs/a/eval/best/model_10_steps.zip")) == Path("runs/a")
    assert _run_dir_of(Path("runs/a/checkpoints/model_10_steps.zip")) == Path("runs/a")
    assert _run_dir_of(Path("runs/a/model.zip")) == Path("runs/a")


def test_force_refuses_to_set_aside_the_model_it_resumes(tmp_path):
    """From a review: --resume RUN/discarded/.../model.zip --out RUN --force moved discarded/
    away before loading the model, and failed with a FileNotFoundError."""
    _fake_run(tmp_path, [(100, 1.0)], 100, made=100)
    branch = tmp_path / "discarded" / "after_0_steps"
    branch.mkdir(parents=True)
    (branch / "model.zip").write_bytes(b"x")
    (branch / "run.json").write_text(json.dumps({"algo": "ppo", "env": "tpsm_envs/PlanarBarCarry-v0"}))
    with pytest.raises(
        BaselinesError, match=r"^--force would set .*discarded aside before resuming from .*copy the model"
    ):
        train(None, None, resume=branch / "model.zip", out=tmp_path, force=True, progress=False)
    assert (branch / "model.zip").read_bytes() == b"x"


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_run_within_learning_starts_warns_and_records_no_update(algo, tmp_path, capsys):
    """Found by a review: ``--timesteps 200`` with SAC's learning_starts of 1000 reported a
    trained model that had made no gradient step. tpsm-train now says so, and run.json
    records SB3's update count."""
    overrides = {"total_timesteps": 60, "learning_starts": 100, "checkpoint_freq": 0, "eval_freq": 0}
    overrides |= {"eval_episodes": 1, "max_episode_steps": 30, "env_kwargs": FAST}
    record = train(algo, "planar", overrides=overrides, out=tmp_path, progress=False)
    err = capsys.readouterr().err
    assert f"total_timesteps 60 <= learning_starts 100: {algo.upper()} only collects transitions" in err, err
    assert record["num_timesteps"] == 60 and record["n_updates"] == 0
    assert json.loads((tmp_path / "run.json").read_text())["n_updates"] == 0


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_resume_restores_replay_buffer(algo, tmp_path, capsys):
    overrides = {
        "total_timesteps": 300,
        "learning_starts": 100,
        "batch_size": 32,
        "checkpoint_freq": 150,
        "eval_freq": 0,
        "eval_episodes": 1,
        "max_episode_steps": 40,
        "env_kwargs": FAST,
    }
    first = train(algo, "planar", overrides=overrides, out=tmp_path, progress=False)
    assert first["num_timesteps"] == 300
    # Past learning_starts: a rollout of train_freq = 4 steps, then gradient_steps = 2, from step 100.
    assert first["n_updates"] == (300 - 100) // 4 * 2 and "learning_starts" not in capsys.readouterr().err
    assert (tmp_path / "model_replay_buffer.pkl").is_file()
    ckpt = tmp_path / "checkpoints" / "model_150_steps.zip"
    assert (tmp_path / "checkpoints" / "model_replay_buffer_150_steps.pkl").is_file()
    second = train(None, None, overrides={"total_timesteps": 400}, resume=ckpt, progress=False)
    assert second["algo"] == algo and second["resumed_at_timesteps"] == 150
    # SB3 calls the checkpoint callback before it stores that step's transition: 149 of 150.
    assert second["replay_buffer_loaded"] == 149
    assert 400 <= second["num_timesteps"] < 404  # rollouts of train_freq = 4 steps
    assert load_policy(tmp_path / "model.zip").algo == algo


# ------------------------------------------------------------ configuration
def test_config_layers_and_overrides(tmp_path):
    ppo = load_config("ppo", "puma")
    assert ppo["total_timesteps"] == 100_000  # the puma section of configs/ppo.yaml
    assert load_config("ppo", "planar")["total_timesteps"] == 200_000
    cfg = load_config(
        "ppo",
        "planar",
        overrides={"learning_rate": 1e-4, "policy_kwargs.net_arch": [32], "env_kwargs.disturbance_amplitude": 2.0},
    )
    assert cfg["hyperparams"]["learning_rate"] == 1e-4 and cfg["hyperparams"]["n_steps"] == 512
    assert cfg["policy_kwargs"]["net_arch"] == [32] and cfg["env_kwargs"] == {"disturbance_amplitude": 2.0}
    assert load_config("td3", "planar")["hyperparams"]["action_noise"] == {"type": "normal", "sigma": 0.1}
    path = tmp_path / "c.yaml"
    path.write_text("total_timesteps: 1e3\nhyperparams:\n  learning_rate: 3e-4\npuma:\n  n_envs: 2\n")
    cfg = load_config("sac", "puma", path)
    assert cfg["total_timesteps"] == 1000 and cfg["hyperparams"]["learning_rate"] == 3e-4 and cfg["n_envs"] == 2
    for text, match in (
        ("foo: 1\n", "unknown key 'foo'"),
        ("puma:\n  bar: 1\n", r"\[puma\]: unknown key 'bar'"),
        ("hyperparams:\n  n_stepz: 4\n", "unknown hyperparameter 'n_stepz' of PPO"),
        ("algo: sac\n", "config for 'sac'"),
        ("algo: ppo\n  bad: [\n", r"c\.yaml: not valid YAML"),  # the file named, not "<unicode string>"
    ):
        path.write_text(text)
        with pytest.raises(BaselinesError, match=match):
            load_config("ppo", "puma", path)
    with pytest.raises(BaselinesError, match="unknown key 'gamma_'"):
        load_config("ppo", "planar", overrides={"gamma_": 0.9})


# ------------------------------------------------------------- user errors
@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        ("baselines.evaluate", ["--env", "planar", "--policy", "missing.zip", "--out", "x"], "model file not found"),
        ("baselines.evaluate", ["--env", "planar", "--policy", "greedy", "--out", "x"], "unknown policy"),
        ("baselines.evaluate", ["--env", "cartpole", "--out", "x"], "unknown environment 'cartpole'"),
        ("baselines.evaluate", ["--env", "planar", "--seeds", "-1", "--out", "x"], "seeds must be >= 0, got [-1]"),
        ("baselines.evaluate", ["--env", "planar", "--seeds", "0", "0", "--out", "x"], "seeds must be distinct"),
        ("baselines.evaluate", ["--env", "planar", "--max-episode-steps", "0", "--out", "x"], "max_episode_steps"),
        ("baselines.evaluate", ["--env", "planar", "--env-kwargs", "bogus=1", "--out", "x"], "bogus: unknown argument"),
        ("baselines.train", ["--resume", "missing.zip"], "model file not found"),
        ("baselines.train", ["--algo", "dqn", "--env", "planar"], "unknown algorithm 'dqn'"),
        ("baselines.train", ["--algo", "ppo", "--env", "mars"], "unknown environment 'mars'"),
        ("baselines.train", ["--algo", "ppo", "--env", "planar", "--set", "n_stepz=4"], "unknown key 'n_stepz'"),
        ("baselines.train", ["--algo", "sac", "--env", "planar", "--config", "CONFIG"], "unknown key 'foo'"),
        ("baselines.train", ["--algo", "sac", "--env", "planar", "--config", "nope.yaml"], "config file not found"),
    ],
)
def test_user_errors_one_line_nonzero_exit(module, args, message, tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("foo: 1\n")
    args = [str(config) if a == "CONFIG" else a for a in args]
    # tpsm-eval with its progress bar on: the error must come before the bar starts.
    proc = run_cli(module, *args, *([] if module == "baselines.evaluate" else ["--no-progress"]))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert message in lines[0] and lines[0].startswith(("tpsm-eval: error:", "tpsm-train: error:"))


def test_an_interrupted_run_resumes_and_keeps_its_seed_and_network(tmp_path):
    """Found by a review: run.json is written when a run finishes, so an interrupted run
    (only config.yaml, written at its start) could not be resumed without --env; and on
    resume --seed and policy_kwargs were recorded in config.yaml and run.json but not applied."""
    overrides = {**TINY_PPO, "n_envs": 1, "total_timesteps": 256, "checkpoint_freq": 128, "eval_freq": 0}
    train("ppo", "planar", overrides=overrides, out=tmp_path, progress=False)
    (tmp_path / "run.json").unlink()  # as after an interrupt
    ckpt = tmp_path / "checkpoints" / "model_128_steps.zip"
    for changed, words in (
        ({"seed": 5}, r"seed 5 \(the run's: 0\)"),
        (
            {"policy_kwargs.net_arch": [8]},
            r"policy_kwargs \{'net_arch': \[8\]\} \(the run's: \{'net_arch': \[64, 64\]\}\)",
        ),
    ):
        with pytest.raises(BaselinesError, match=f"^{words} cannot change a resumed run"):
            train(None, None, overrides={"total_timesteps": 384, **changed}, resume=ckpt, progress=False)
    other = tmp_path / "other.yaml"  # --config with another seed and network: refused too
    other.write_text("seed: 3\npolicy_kwargs:\n  net_arch: [16]\n")
    with pytest.raises(BaselinesError, match=r"^seed 3 \(the run's: 0\) cannot change a resumed run"):
        train(None, None, config_path=other, overrides={"total_timesteps": 384}, resume=ckpt, progress=False)
    other.write_text("seed: 0\npolicy_kwargs:\n  net_arch: [64, 64]\n")  # its own seed and network (configs/ppo.yaml)
    resumed = train(None, None, config_path=other, overrides={"total_timesteps": 320}, resume=ckpt, progress=False)
    assert resumed["seed"] == 0 and resumed["resumed_at_timesteps"] == 128
    resumed = train(None, None, overrides={"total_timesteps": 384, "seed": 0}, resume=ckpt, progress=False)
    assert resumed["env"] == "tpsm_envs/PlanarBarCarry-v0" and resumed["resumed_at_timesteps"] == 128


def test_eval_of_a_trained_model_says_where_its_environment_differs_from_training(models, recwarn):
    """Found by a review: tpsm-eval took a model's action mode from its run.json, but a model
    trained at control_dt = 0.002 was evaluated at the default 0.02 without a word. The
    environment stays the command's (the same for every policy), with a warning."""
    from baselines.evaluate import evaluate

    trained = json.loads((models["planar"].parent / "run.json").read_text())
    assert trained["env_kwargs"] == FAST and trained["max_episode_steps"] == 50
    result = evaluate(models["planar"], "planar", env_kwargs=FAST, max_episode_steps=50)
    assert result["env_kwargs"] == FAST and not recwarn.list
    result = evaluate(models["planar"], "planar", max_episode_steps=3)
    assert result["env_kwargs"] == {} and result["max_episode_steps"] == 3
    (warning,) = [str(w.message) for w in recwarn.list]
    assert "was trained with env_kwargs {'control_dt': 0.002} (here {})" in warning
    assert "max_episode_steps 50 (here 3)" in warning
    # None is the registered limit, 1000, on either side: no warning for the same limit.
    recwarn.clear()
    default = dict(trained, max_episode_steps=None)
    from baselines.evaluate import _warn_if_not_as_trained

    _warn_if_not_as_trained("m.zip", "tpsm_envs/PlanarBarCarry-v0", default, FAST, 1000)
    _warn_if_not_as_trained("m.zip", "tpsm_envs/PlanarBarCarry-v0", dict(trained, max_episode_steps=1000), FAST, None)
    assert not recwarn.list


def test_train_refuses_a_folder_with_a_previous_run(ppo_run, tmp_path):
    before = (ppo_run / "model.zip").read_bytes()
    with pytest.raises(
        BaselinesError, match=r"holds a previous run \(model.zip, run.json, config.yaml, checkpoints/\).*--force"
    ):
        train("ppo", "planar", overrides=TINY_PPO, out=ppo_run, progress=False)
    assert (ppo_run / "model.zip").read_bytes() == before  # untouched
    # Resuming into another folder that holds a run is refused the same way.
    other = tmp_path / "other"
    other.mkdir()
    (other / "run.json").write_text("{}")
    with pytest.raises(BaselinesError, match=r"other holds a previous run \(run.json\)"):
        train(None, None, overrides={"total_timesteps": 4096}, resume=ppo_run / "model.zip", out=other, progress=False)
    # An interrupted run (checkpoints, no model yet) counts too.
    interrupted = tmp_path / "interrupted"
    (interrupted / "checkpoints").mkdir(parents=True)
    (interrupted / "checkpoints" / "model_512_steps.zip").write_bytes(b"")
    with pytest.raises(BaselinesError, match=r"holds a previous run \(checkpoints/\)"):
        train("ppo", "planar", overrides=TINY_PPO, out=interrupted, progress=False)


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        (  # SB3 asserted without a message before 2.7
            {"learning_rate": "abc"},
            "AssertionError: The learning rate schedule must be a float"
            if Version(stable_baselines3.__version__) >= Version("2.7")
            else r"AssertionError: \)",
        ),
        ({"n_steps": 0}, "AssertionError: .*n_steps"),
        ({"policy_kwargs": {"net_arch": "abc"}}, "TypeError: "),  # from torch, worded by its version
        ({"device": "tpu"}, "RuntimeError: .*tpu"),
    ],
)
def test_train_turns_refused_hyperparameters_into_a_clear_error(setting, message, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(BaselinesError, match=rf"^stable-baselines3 refused the PPO settings \({message}") as err:
        train("ppo", "planar", overrides={**TINY_PPO, **setting}, out=out, progress=False)
    assert err.value.__cause__ is not None  # SB3's exception, with its traceback, for who wants it
    assert not out.exists()  # no half-made run folder
    # --force on a previous run: its files are put back when nothing gets trained.
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "model_512_steps.zip").write_bytes(b"old")
    (out / "run.json").write_text("{}")
    (out / "notes.txt").write_text("mine")
    with pytest.raises(BaselinesError, match="stable-baselines3 refused"):
        train("ppo", "planar", overrides={**TINY_PPO, **setting}, out=out, force=True, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["checkpoints", "notes.txt", "run.json"]
    assert (out / "run.json").read_text() == "{}"
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["model_512_steps.zip"]


def test_train_leaves_our_own_errors_alone(tmp_path):
    """A bad value that our code checks is reported as ours, not as a refusal by SB3."""
    with pytest.raises(BaselinesError, match=r"^policy_kwargs\.activation_fn: unknown 'nope'"):
        train("ppo", "planar", overrides={**TINY_PPO, "policy_kwargs": {"activation_fn": "nope"}}, out=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_train_force_replaces_the_previous_run(tmp_path):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "model_99999_steps.zip").write_bytes(b"old")
    (out / "model.zip").write_bytes(b"old")
    (out / "discarded" / "after_5_steps").mkdir(parents=True)  # a branch of the old run (train.Rewind)
    (out / "notes.txt").write_text("mine")
    overrides = {**TINY_PPO, "n_envs": 1, "total_timesteps": 256, "checkpoint_freq": 0, "eval_freq": 0}
    record = train("ppo", "planar", overrides=overrides, out=out, force=True, progress=False)
    assert record["num_timesteps"] == 256 and load_policy(out / "model.zip").algo == "ppo"
    assert not (out / "checkpoints").exists()  # the old run's checkpoints are gone
    assert not (out / "discarded").exists()
    assert (out / "notes.txt").read_text() == "mine"  # anything else is left alone
    assert not (out / ".previous-run").exists()


def test_cli_output_folder_checked_before_any_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for module, args in (
        ("baselines.evaluate", ["--env", "planar", "--policy", "analytic", "--episodes", "1000"]),
        ("baselines.train", ["--algo", "ppo", "--env", "planar", "--no-progress"]),
    ):
        proc = run_cli(module, *args, "--out", str(blocker / "sub"))
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        lines = proc.stderr.strip().splitlines()  # tpsm-eval's progress bar is on: it must not have started
        assert lines == [
            f"{module_prog(module)}: error: --out: cannot create the folder '{blocker / 'sub'}': '{blocker}' is a file"
        ], lines
    # A command that fails on another argument creates no --out folder.
    proc = run_cli("baselines.evaluate", "--env", "cartpole", "--out", str(tmp_path / "new" / "sub"))
    assert proc.returncode == 2 and not (tmp_path / "new").exists()


def test_cli_policy_of_another_action_mode_refused_before_the_progress_bar(models, tmp_path):
    """Found by a review: tpsm-eval drew its progress bar before it refused a model whose
    action size does not fit --action-mode. The error must be the only line on stderr."""
    proc = run_cli(
        "baselines.evaluate",
        *("--env", "planar", "--policy", str(models["planar"]), "--action-mode", "reference"),
        *("--env-kwargs", "control_dt=0.002", "--max-episode-steps", "50"),  # as trained: no warning
        *("--episodes", "1", "--out", str(tmp_path / "eval")),
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tpsm-eval: error: the policy acts with shape (1,)"), lines
    assert "'reference') with shape (3,)" in lines[0], lines


def module_prog(module: str) -> str:
    return {"baselines.evaluate": "tpsm-eval", "baselines.train": "tpsm-train"}[module]


def test_cli_version():
    import tpsm_envs

    for module in ("baselines.evaluate", "baselines.train"):
        proc = run_cli(module, "--version")
        assert proc.returncode == 0 and proc.stdout.split()[-1] == tpsm_envs.__version__


# ---------------------------------------------------------------- benchmark
def test_benchmark_dry_run_prints_every_command(tmp_path, capsys):
    """``--dry-run``: every training of TRAIN (each seed) and every evaluation, nothing written."""
    from baselines import benchmark

    runs, out = tmp_path / "runs", tmp_path / "out"
    assert benchmark.main(["--dry-run", "--runs", str(runs), "--out", str(out)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("$ ")]
    trains = [line for line in lines if "baselines.train" in line]
    assert len(trains) == len(benchmark.TRAIN) * len(benchmark.SEEDS)
    for spec in benchmark.TRAIN:
        for seed in benchmark.SEEDS:
            (cmd,) = [line for line in trains if line.endswith(f"{spec.run_name(seed)} --no-progress")]
            assert f"--timesteps {spec.timesteps}" in cmd and f"--seed {seed}" in cmd
            assert f"disturbance_amplitude={benchmark.DISTURBANCE}" in cmd
    evals = [line for line in lines if "baselines.evaluate" in line]
    # per condition: analytic + random in each action mode of each env, and final + best model of each run
    modes = {(s.env, s.mode) for s in benchmark.TRAIN} | {(e, "speed") for e in ("planar", "puma")}
    per_condition = 2 * len(modes) + 2 * len(benchmark.TRAIN) * len(benchmark.SEEDS)
    assert len(evals) == per_condition * len(benchmark.CONDITIONS)
    assert sum("disturbance_amplitude" in line for line in evals) == per_condition
    assert not out.exists() and not runs.exists()

    assert benchmark.main(["--dry-run", "--skip-train", "--only", "puma", "--runs", str(runs)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("$ ")]
    assert lines and all("baselines.evaluate" in line and "--env puma" in line for line in lines)

    # --mode: only that action mode's agents, and the analytic/random rows of that mode only
    assert benchmark.main(["--dry-run", "--only", "puma", "--mode", "reference", "--runs", str(runs)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("$ ")]
    specs = [s for s in benchmark.TRAIN if s.env == "puma" and s.mode == "reference"]
    trains = [line for line in lines if "baselines.train" in line]
    assert len(trains) == len(specs) * len(benchmark.SEEDS)
    evals = [line for line in lines if "baselines.evaluate" in line]
    assert len(evals) == (2 + 2 * len(specs) * len(benchmark.SEEDS)) * len(benchmark.CONDITIONS)
    assert all("--action-mode reference" in line and "--env puma" in line for line in lines)


@pytest.mark.filterwarnings("ignore:.*was trained with:UserWarning")  # short test episodes, on purpose
def test_benchmark_tables_from_results(models, tmp_path):
    """tabulate(): one row per policy and action mode (agents labelled by algorithm and budget), the budget table."""
    from baselines.benchmark import _git_state, tabulate

    out = tmp_path / "results"
    common = ["--seeds", "1000", "--episodes", "2", "--max-episode-steps", "5", "--no-progress", "--quiet"]
    common += ["--env-kwargs", "control_dt=0.002"]
    model = models["planar"]
    for policy, name in (("analytic", "planar-speed-analytic"), (str(model), "ppo-planar-speed-s0")):
        folder = out / "disturbed" / name
        assert eval_main(["--env", "planar", "--policy", policy, "--out", str(folder), *common]) == 0
    train_dir = out / "train" / model.parent.name
    train_dir.mkdir(parents=True)
    (train_dir / "run.json").write_text((model.parent / "run.json").read_text())
    budget = json.loads((train_dir / "run.json").read_text())["total_timesteps"] // 1000

    markdown, summary = tabulate(out)
    assert "### Training budget" in markdown and "| PPO | PlanarBarCarry-v0 | speed | 1 |" in markdown
    assert "### PlanarBarCarry-v0, disturbed" in markdown and "nominal" not in markdown
    rows = summary["disturbed"]["PlanarBarCarry-v0"]
    assert set(rows) == {"analytic/speed", f"PPO {budget}k/speed"}
    assert rows["analytic/speed"]["episodes"] == 2 and rows[f"PPO {budget}k/speed"]["episodes"] == 2
    assert f"| PPO {budget}k | speed | 1 x 2 |" in markdown and "| analytic | speed | 1 x 2 |" in markdown
    state = _git_state()
    assert set(state) == {"git_commit", "git_dirty"} and isinstance(state["git_dirty"], list)


def test_train_without_rich_runs_without_the_progress_bar(tmp_path, monkeypatch, capsys):
    """SB3's progress bar needs rich; without it tpsm-train says so and trains without the bar."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rich" else real(name, *a))
    import baselines.train as train_mod

    assert not train_mod.progress_bar_available()
    overrides = {**TINY_PPO, "n_envs": 1, "total_timesteps": 256, "checkpoint_freq": 0, "eval_freq": 0}
    record = train("ppo", "planar", overrides=overrides, out=tmp_path / "run", progress=True)
    assert record["num_timesteps"] == 256
    assert "tpsm-train: no progress bar: stable-baselines3's needs tqdm and rich" in capsys.readouterr().err


def test_train_force_puts_the_run_back_when_learning_fails_before_its_first_step(tmp_path, monkeypatch):
    """A failure inside model.learn() before any environment step (SB3's setup, the
    callbacks' own start) leaves the previous run as it was: --force deletes it only at
    the first training step."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.zip").write_bytes(b"old")
    (out / "run.json").write_text("{}")
    (out / "notes.txt").write_text("mine")

    def broken(*args, **kwargs):
        raise RuntimeError("setup failed")

    monkeypatch.setattr("baselines.train.AnalyticPolicy.from_env", broken)  # the evaluator's _on_training_start
    overrides = {**TINY_PPO, "n_envs": 1, "total_timesteps": 256, "checkpoint_freq": 0}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        with pytest.raises(RuntimeError, match="setup failed"):
            train("ppo", "planar", overrides=overrides, out=out, force=True, progress=False)
        gc.collect()
    # The environments are closed on the failure too (their Monitor files were left open, and
    # a later test failed on the ResourceWarning of the garbage collection).
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)], [str(w.message) for w in caught]
    assert sorted(p.name for p in out.iterdir()) == ["model.zip", "notes.txt", "run.json"]
    assert (out / "model.zip").read_bytes() == b"old"
