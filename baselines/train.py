"""``tpsm-train``: train a stable-baselines3 agent (PPO, SAC, TD3) on a bar-carrying environment.

::

    tpsm-train --algo ppo --env planar --action-mode speed --seed 0
    tpsm-train --algo sac --env puma --set learning_rate=3e-4 batch_size=128 --timesteps 50000
    tpsm-train --resume runs/ppo-planar-speed-s0/checkpoints/model_20000_steps.zip

Hyper-parameters come from ``configs/ALGO.yaml`` (:func:`load_config`; keys
in :data:`RUN_KEYS`, the algorithm's constructor arguments under
``hyperparams``, per-environment sections ``planar:`` / ``puma:``), with
``--set KEY=VALUE`` overrides. A run folder (``--out``, default
``runs/ALGO-ENV-MODE-sSEED``) receives:

* ``model.zip`` (and ``model_replay_buffer.pkl`` for SAC / TD3), the final model;
* ``run.json``, the sidecar that :func:`baselines.policies.load_policy` and
  ``tpsm-eval`` read (algorithm, environment, action mode, budget, wall time);
* ``config.yaml``, the resolved configuration;
* ``checkpoints/model_N_steps.zip`` (+ replay buffer), to ``--resume`` from;
* ``monitor/*.monitor.csv``: return, length, ``episode_cost``,
  ``episode_violations``, ``is_success`` of every training episode;
* ``tb/``: TensorBoard logs (``rollout/ep_cost_mean``, ``eval/*``, ``analytic/*``);
* ``eval/evaluations.json`` and ``best_model.zip``: the periodic evaluation,
  each against the analytic controller on the same episodes, and the model of
  the best one (its timesteps: ``best_model_timesteps``; ``eval/best/`` keeps a
  copy of the best model as of each checkpoint, for a resume from it to restore);
* ``discarded/after_N_steps/``: after ``--resume`` of a checkpoint at N timesteps
  into its own folder, what the run had made that the resumed one does not
  continue (later checkpoints, evaluations, models; :class:`Rewind`).

A folder that holds a previous run (one of the files above, or checkpoints of an
interrupted one) is refused unless ``--resume`` continues it or ``--force`` replaces it:
the files above are then set aside, deleted at the first environment step of training
and put back if anything fails before it; nothing else in the folder is touched.
"""

from __future__ import annotations

import argparse
import copy
import datetime as _dt
import inspect
import json
import os
import re
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import closing
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

import tpsm_envs
from baselines.common import (
    ACTION_MODES,
    ENV_IDS,
    BaselinesError,
    EpisodeCost,
    cli_guard,
    load_yaml,
    make_env,
    parse_assignments,
    resolve_env_id,
    short_name,
)
from baselines.evaluate import aggregate, evaluate_policy
from baselines.policies import ALGORITHMS, AnalyticPolicy, algorithm_class, detect_algorithm, read_sidecar
from tpsm_envs._paths import prepare_output_dir
from tpsm_envs.errors import TpsmError

if TYPE_CHECKING:  # the rl extra
    import gymnasium as gym
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

__all__ = ["CONFIG_DIR", "RUN_KEYS", "build_parser", "load_config", "main", "train"]

#: What a run writes into its folder (the module docstring): ``--force`` removes these.
RUN_FILES = ("model.zip", "model_replay_buffer.pkl", "run.json", "config.yaml", "best_model.zip")
#: The folder of a run folder where a resume from an earlier point keeps what followed it.
DISCARDED = "discarded"
#: The periodic evaluations' record, and the copies of each best model so far,
#: ``model_N_steps.zip`` (what :class:`Rewind` restores), in a run folder.
EVALUATIONS = "eval/evaluations.json"
BEST_COPIES = "eval/best"
RUN_FOLDERS = ("checkpoints", "monitor", "tb", "eval", DISCARDED)

#: The folder of the YAML hyper-parameter files: ``configs/`` of the repository, installed
#: as the package :mod:`baselines.configs`, so a wheel finds the same files as a clone.
#: (An editable install made before that falls back to the repository's folder.)
try:
    from baselines import configs as _configs  # type: ignore[attr-defined]  # configs/ mapped at install

    CONFIG_DIR = Path(_configs.__file__).resolve().parent
except ImportError:  # pip install -e . again to map baselines.configs
    CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"

#: The keys of a training configuration besides the per-environment sections, with their defaults.
RUN_KEYS: dict[str, Any] = {
    "algo": None,  # informational; must match --algo when given
    "policy": "MlpPolicy",
    "total_timesteps": 100_000,
    "n_envs": 1,
    "seed": 0,
    "action_mode": "speed",
    "backend": "auto",
    "max_episode_steps": None,  # None: the registered 1000
    "env_kwargs": {},
    "eval_freq": 10_000,  # timesteps; 0: evaluate only at the end
    "eval_episodes": 3,
    "eval_seed": 10_000,
    "checkpoint_freq": 10_000,  # timesteps; 0: no checkpoints
    "device": "cpu",
    "torch_threads": 1,
    "log_interval": 1,
    "policy_kwargs": {},
    "hyperparams": {},
}

_MODEL_ARGS_SET_BY_RUN = {"self", "policy", "env", "tensorboard_log", "policy_kwargs", "verbose", "seed", "device"}
_ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU", "elu": "ELU", "leaky_relu": "LeakyReLU", "gelu": "GELU"}


def _hyperparam_names(algo: str) -> set[str]:
    """The constructor arguments of the algorithm a configuration may set under ``hyperparams``."""
    params = inspect.signature(algorithm_class(algo).__init__).parameters
    return {p for p in params if p not in _MODEL_ARGS_SET_BY_RUN and not p.startswith("_")}


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """Recursive dictionary update (a copy)."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _check_keys(config: dict[str, Any], algo: str, where: str) -> None:
    """Reject a key that is neither a run key nor (under ``hyperparams``) an argument of the algorithm."""
    unknown = sorted(set(config) - set(RUN_KEYS))
    if unknown:
        raise BaselinesError(f"{where}: unknown key {unknown[0]!r}; known: {', '.join(RUN_KEYS)}")
    for name in ("env_kwargs", "policy_kwargs", "hyperparams"):
        if not isinstance(config.get(name, {}), dict):
            raise BaselinesError(f"{where}: {name} must be a mapping, got {config[name]!r}")
    allowed = _hyperparam_names(algo)
    bad = sorted(set(config.get("hyperparams", {})) - allowed)
    if bad:
        raise BaselinesError(
            f"{where}: unknown hyperparameter {bad[0]!r} of {algo.upper()}; known: {', '.join(sorted(allowed))}"
        )


def _apply_override(config: dict[str, Any], key: str, value: Any, algo: str) -> None:
    """Set ``key`` (a run key, a hyperparameter, or a dotted path such as ``policy_kwargs.net_arch``)."""
    parts = key.split(".")
    if parts[0] not in RUN_KEYS and len(parts) == 1 and key in _hyperparam_names(algo):
        parts = ["hyperparams", key]
    if parts[0] not in RUN_KEYS:
        raise BaselinesError(
            f"--set: unknown key {key!r}; use a run key ({', '.join(RUN_KEYS)}) or a {algo.upper()} hyperparameter"
        )
    node = config
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            node[p] = {}
        node = node[p]
    node[parts[-1]] = value


def _positive_int(config: dict[str, Any], key: str, minimum: int = 1) -> None:
    value = config[key]
    if isinstance(value, float) and value.is_integer():
        value = config[key] = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise BaselinesError(f"{key} must be an integer >= {minimum}, got {value!r}")


def load_config(
    algo: str,
    env: str,
    path: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    base: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The resolved training configuration of an algorithm on an environment.

    The file's top level (keys :data:`RUN_KEYS`), then its section for the
    environment (``planar:`` or ``puma:``, same keys), then the overrides.

    Args:
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        env: Short name or id of the environment.
        path: The YAML file; None: ``configs/ALGO.yaml`` (unless ``base`` is given).
        overrides: ``{key: value}`` as from ``--set`` (:func:`_apply_override`).
        base: An already resolved configuration to start from instead of a file
            (a resumed run's ``config.yaml``).

    Returns:
        Every key of :data:`RUN_KEYS`, ``algo`` and ``env`` filled in.

    Raises:
        BaselinesError: Unknown algorithm, environment or key; a missing file;
            an invalid value.
    """
    algo = str(algo).lower()
    algorithm_class(algo)  # unknown algorithm -> clear error
    name = short_name(env)
    config = copy.deepcopy(RUN_KEYS)
    if base is None:
        path = Path(path) if path is not None else CONFIG_DIR / f"{algo}.yaml"
        if not path.is_file():
            raise BaselinesError(f"config file not found: {path}")
        raw = load_yaml(path.read_text(), source=path) or {}
        if not isinstance(raw, dict):
            raise BaselinesError(f"{path}: must be a mapping of keys, got {type(raw).__name__}")
        sections = {k: raw.pop(k) for k in list(raw) if k in ENV_IDS}
        _check_keys(raw, algo, str(path))
        for env_name, section in sections.items():
            if not isinstance(section, dict):
                raise BaselinesError(f"{path}: section {env_name!r} must be a mapping")
            _check_keys(section, algo, f"{path} [{env_name}]")
        config = _merge(_merge(config, raw), sections.get(name, {}) or {})
        if config["algo"] is not None and str(config["algo"]).lower() != algo:
            raise BaselinesError(f"{path} is a config for {config['algo']!r}, not {algo!r}")
    else:
        config = _merge(config, {k: v for k, v in base.items() if k != "env"})
    for key, value in (overrides or {}).items():
        _apply_override(config, key, value, algo)
    _check_keys(config, algo, "configuration")
    config["algo"] = algo
    config["env"] = resolve_env_id(env)
    for key in ("total_timesteps", "n_envs", "eval_episodes", "torch_threads", "log_interval"):
        _positive_int(config, key)
    for key in ("eval_freq", "checkpoint_freq", "seed", "eval_seed"):
        _positive_int(config, key, minimum=0)
    if config["action_mode"] not in ACTION_MODES:
        raise BaselinesError(f"action_mode must be one of {', '.join(ACTION_MODES)}, got {config['action_mode']!r}")
    return config


def _policy_kwargs(raw: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with ``activation_fn`` given by name (``tanh``, ``relu``, ...)."""
    out = dict(raw)
    act = out.get("activation_fn")
    if isinstance(act, str):
        import torch.nn

        name = _ACTIVATIONS.get(act.lower())
        if name is None:
            raise BaselinesError(
                f"policy_kwargs.activation_fn: unknown {act!r}; choose one of {', '.join(_ACTIVATIONS)}"
            )
        out["activation_fn"] = getattr(torch.nn, name)
    return out


def _hyperparams(raw: dict[str, Any], action_dim: int) -> dict[str, Any]:
    """Constructor arguments, with ``action_noise: {type: normal | ornstein_uhlenbeck, sigma: S}``."""
    out = dict(raw)
    noise = out.get("action_noise")
    if isinstance(noise, dict):
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        kinds = {"normal": NormalActionNoise, "ornstein_uhlenbeck": OrnsteinUhlenbeckActionNoise}
        extra = sorted(set(noise) - {"type", "sigma"})
        kind = kinds.get(str(noise.get("type", "normal")))
        if kind is None or extra:
            raise BaselinesError(
                f"hyperparams.action_noise must be {{type: normal|ornstein_uhlenbeck, sigma: S}}, got {noise}"
            )
        sigma = float(noise.get("sigma", 0.1))
        out["action_noise"] = kind(mean=np.zeros(action_dim), sigma=sigma * np.ones(action_dim))
    if isinstance(out.get("train_freq"), list):
        out["train_freq"] = tuple(out["train_freq"])
    return out


def _make_vec_env(config: dict[str, Any], monitor_dir: Path, append: bool):
    """``n_envs`` copies of ``Monitor(EpisodeCost(env))`` in a ``DummyVecEnv``."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    monitor_dir.mkdir(parents=True, exist_ok=True)

    def factory(i: int) -> Callable[[], Any]:
        def make():
            env = make_env(
                config["env"],
                action_mode=config["action_mode"],
                backend=config["backend"],
                max_episode_steps=config["max_episode_steps"],
                env_kwargs=config["env_kwargs"],
            )
            return Monitor(
                EpisodeCost(env),
                filename=str(monitor_dir / str(i)),
                info_keywords=EpisodeCost.keys,
                override_existing=not append,
            )

        return make

    make_env(  # fail here, with a clear message, on a bad environment argument
        config["env"],
        action_mode=config["action_mode"],
        backend=config["backend"],
        max_episode_steps=config["max_episode_steps"],
        env_kwargs=config["env_kwargs"],
    ).close()
    return DummyVecEnv([factory(i) for i in range(config["n_envs"])])


def _callbacks(
    config: dict[str, Any],
    run_dir: Path,
    start: Callable[[], None] | None = None,
    resume_path: Path | None = None,
    config_before: str | None = None,
):
    """Checkpoints, cost logging and the evaluation against the analytic controller.

    ``start()`` is called at the first environment step of training: until then
    (SB3's and the callbacks' own setup) nothing counts as trained. ``resume_path``:
    the model a resumed run continues, ``config_before`` its run folder's
    ``config.yaml`` before this run (:class:`Rewind`).
    """
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class FirstStep(BaseCallback):
        """Calls ``start()`` once, at the first environment step."""

        def _on_step(self) -> bool:
            nonlocal start
            if start is not None:
                fn, start = start, None
                fn()
            return True

    class CostLogger(BaseCallback):
        """Logs ``rollout/ep_cost_mean`` and ``rollout/ep_violations_mean`` from the Monitor's episodes.

        (stable-baselines3 itself logs ``rollout/success_rate`` from ``info["is_success"]``.)
        """

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            buf = [ep for ep in self.model.ep_info_buffer or () if "episode_cost" in ep]
            if buf:
                self.logger.record("rollout/ep_cost_mean", float(np.mean([ep["episode_cost"] for ep in buf])))
                self.logger.record(
                    "rollout/ep_violations_mean", float(np.mean([ep["episode_violations"] for ep in buf]))
                )

    class AnalyticEvalCallback(BaseCallback):
        """Evaluates the model every ``eval_freq`` timesteps beside the analytic controller.

        The analytic controller is evaluated once, at the start, on the same
        episodes (same reset seeds) the model is evaluated on; both are logged
        (``eval/*`` and ``analytic/*``, and ``eval/return_minus_analytic``),
        appended to ``eval/evaluations.json``, and the best model (highest mean
        return) is saved to ``best_model.zip``.
        """

        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.freq = config["eval_freq"]
            self.n = config["eval_episodes"]
            self.seed = config["eval_seed"]
            self.path = run_dir / EVALUATIONS
            self.history: list[dict[str, Any]] = []
            self.best = -np.inf
            self.best_at: int | None = None  # the timesteps of the model in best_model.zip
            self.rewind: Rewind | None = None
            self.analytic: dict[str, Any] = {}
            self.last = 0
            self.updates_at_eval: int | None = None
            self.env: gym.Env | None = None

        def _on_training_start(self) -> None:
            self.env = env = make_env(
                config["env"],
                action_mode=config["action_mode"],
                backend=config["backend"],
                max_episode_steps=config["max_episode_steps"],
                env_kwargs=config["env_kwargs"],
            )
            # A resumed run continues its history from the model's timesteps; what the
            # run made after them is another branch, set aside at the first step.
            final = run_dir / "model.zip"
            from_final = (
                resume_path is not None
                and final.is_file()
                and (resume_path.resolve() == final.resolve() or _same_model(resume_path, final))
            )
            self.rewind = Rewind.plan(run_dir, self.num_timesteps, from_final, config_before)
            self.history = self.rewind.kept
            self.best_at = self.rewind.best_at
            if self.best_at is not None:
                self.best = next(_return(h) for h in self.history if h["timesteps"] == self.best_at)
            policy = AnalyticPolicy.from_env(env)
            self.analytic = aggregate(evaluate_policy(policy, env, self.n, seed=self.seed))
            self.last = self.num_timesteps

        def _on_step(self) -> bool:
            if self.rewind is not None:
                rewind, self.rewind = self.rewind, None
                if rewind.apply():
                    self.write()
            # On the last step of training the algorithm has one update still to
            # make (PPO after its last rollout, SAC / TD3 after their last step):
            # that evaluation is left to _on_training_end, which sees the final model.
            final = self.num_timesteps >= getattr(self.model, "_total_timesteps", np.inf)
            if self.freq > 0 and self.num_timesteps - self.last >= self.freq and not final:
                self.evaluate()
            return True

        def _on_training_end(self) -> None:
            updated = getattr(self.model, "_n_updates", None) != self.updates_at_eval
            if not self.history or self.history[-1]["timesteps"] != self.num_timesteps or updated:
                self.evaluate(final=True)
            if self.env is not None:
                self.env.close()

        def evaluate(self, final: bool = False) -> None:
            self.last = self.num_timesteps
            self.updates_at_eval = getattr(self.model, "_n_updates", None)
            assert self.env is not None  # made by _on_training_start
            agg = aggregate(evaluate_policy(self.model, self.env, self.n, seed=self.seed, deterministic=True))
            for key in ("return", "cost", "success_rate", "violations", "time_to_finish", "rms_tracking_error"):
                for prefix, src in (("eval", agg), ("analytic", self.analytic)):
                    if src[key]["mean"] is not None:
                        self.logger.record(f"{prefix}/{key}", src[key]["mean"])
            mean_return = agg["return"]["mean"]
            assert mean_return is not None  # n >= 1 episodes
            gap = mean_return - self.analytic["return"]["mean"]
            self.logger.record("eval/return_minus_analytic", gap)
            self.logger.dump(self.num_timesteps)
            # final: the model after the last update, model.zip's (no checkpoint holds it)
            self.history.append({"timesteps": int(self.num_timesteps), "model": agg, "final": final})
            if mean_return > self.best:
                self.best = mean_return
                self.best_at = int(self.num_timesteps)
                copy = run_dir / BEST_COPIES / f"model_{self.best_at}_steps.zip"
                copy.parent.mkdir(parents=True, exist_ok=True)
                self.model.save(copy)
                shutil.copyfile(copy, run_dir / "best_model.zip")
                _prune_best_copies(run_dir, self.history, self.best_at)
            self.write()

        def write(self) -> None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            data = {
                "episodes": self.n,
                "seed": self.seed,
                "analytic": self.analytic,
                "history": self.history,
                "best_model_timesteps": self.best_at,
            }
            from baselines.evaluate import _json_safe

            self.path.write_text(json.dumps(_json_safe(data), indent=1, allow_nan=False) + "\n")

    # The evaluator first: its first step sets a rewound run's later branch aside
    # (Rewind) before a checkpoint of the resumed run can take one of its names.
    evaluator = AnalyticEvalCallback()
    callbacks: list[BaseCallback] = [evaluator, FirstStep(), CostLogger()]
    if config["checkpoint_freq"] > 0:
        callbacks.append(
            CheckpointCallback(
                save_freq=max(config["checkpoint_freq"] // config["n_envs"], 1),
                save_path=str(run_dir / "checkpoints"),
                name_prefix="model",
                save_replay_buffer=config["algo"] != "ppo",
            )
        )
    return callbacks, evaluator


def _return(entry: dict[str, Any]) -> float:
    """The mean return of an ``evaluations.json`` history entry."""
    return entry["model"]["return"]["mean"]


def _first_best(history: list[dict[str, Any]]) -> int | None:
    """The timesteps of the first entry with the highest mean return (``best_model.zip``'s rule)."""
    best, at = -np.inf, None
    for entry in history:
        if _return(entry) > best:
            best, at = _return(entry), int(entry["timesteps"])
    return at


def _kept_at(entry: dict[str, Any], steps: int, from_final: bool = False, made: int | None = None) -> bool:
    """Whether an ``evaluations.json`` entry is an ancestor's of the model at ``steps`` timesteps.

    The final evaluation at ``steps`` scored ``model.zip`` (the model after the last
    update), so it is an ancestor's only of that model (``from_final``), not of the
    checkpoint at the same timesteps. Entries from before the ``final`` flag: the one
    at ``made`` (``run.json``'s timesteps) was the final one.
    """
    t = entry["timesteps"]
    final = entry.get("final", t == made)
    return t < steps or (t == steps and (from_final or not final))


def _prune_best_copies(run_dir: Path, history: list[dict[str, Any]], best_at: int) -> list[Path]:
    """Delete the ``eval/best/`` copies no resume can need; returns the deleted files.

    A resume from the checkpoint at N restores the copy of the best evaluation kept
    at N (:class:`Rewind`), and one from the final model or a later checkpoint the
    copy of ``best_at``; the other copies, bests that a later best replaced before
    the next checkpoint, are deleted. So ``eval/best/`` holds at most one copy per
    checkpoint, plus the current best.
    """
    folder, ckpts = run_dir / BEST_COPIES, run_dir / "checkpoints"
    needed: set[int | None] = {best_at}
    if ckpts.is_dir():
        for n in {steps for p in ckpts.glob("model_*_steps.zip") if (steps := _steps_of(p)) is not None}:
            needed.add(_first_best([h for h in history if _kept_at(h, n)]))
    gone = [p for p in sorted(folder.glob("model_*_steps.zip")) if _steps_of(p) not in needed]
    for p in gone:
        p.unlink()
    return gone


def _same_model(a: Path, b: Path) -> bool:
    """Whether two stable-baselines3 ``.zip`` files hold the same model: the same members,
    byte for byte (two saves of one model differ only in the zip's timestamps)."""
    import zipfile

    try:
        with zipfile.ZipFile(a) as za, zipfile.ZipFile(b) as zb:
            names = sorted(za.namelist())
            return names == sorted(zb.namelist()) and all(za.read(n) == zb.read(n) for n in names)
    except (OSError, zipfile.BadZipFile):
        return False


_STEPS = re.compile(r"_(\d+)_steps\.(zip|pkl)$")


def _steps_of(path: Path) -> int | None:
    """N of a ``..._N_steps.zip`` / ``.pkl`` file name, else None."""
    m = _STEPS.search(path.name)
    return int(m.group(1)) if m else None


class Rewind:
    """A run resumed into its own folder from a model at ``steps`` timesteps, before the end of what it made.

    What the run made that is not the resumed model or one of its ancestors is a
    branch the resumed run does not continue: the checkpoints after ``steps``,
    the evaluations after it (and the final evaluation at ``steps`` itself, which
    scored ``model.zip``, when the resume is from a checkpoint: PPO, SAC and TD3
    update once more after the last checkpoint), their best-model copies
    (``eval/best/``), and ``model.zip`` with its ``run.json`` unless the resumed
    file holds ``model.zip``'s model (:func:`_same_model`). :meth:`plan` sorts them
    without touching a file; :meth:`apply`, at the first training step and before
    any other callback, moves them to ``DISCARDED/after_N_steps/``, laid out as a
    run folder: the branch's ``config.yaml`` (as it was before the resumed run
    rewrote it), its whole ``eval/evaluations.json`` and copies of ``eval/best/``,
    so a checkpoint there resumes with the branch's settings and history. A later
    ``--resume`` of the newest checkpoint, ``model.zip`` and ``best_model.zip``
    then all belong to the resumed run: ``best_model.zip`` is made equal to the
    copy, in ``eval/best/``, of the model of the best kept evaluation (a
    ``best_model.zip`` that differs, e.g. after an interrupt between its save and
    the record, is set aside). A run folder from before those copies keeps its
    ``best_model.zip`` if it is the best kept evaluation's, else sets it aside and
    lets the next evaluation write one; its entries have no ``final`` flag, and
    the one at ``run.json``'s timesteps counts as final. The Monitor CSVs and
    TensorBoard logs keep the later branch's episodes; ``eval/best/`` holds the
    best model as of each checkpoint and the current best (:func:`_prune_best_copies`).

    Attributes:
        kept: The history entries that stay (the resumed model's ancestors').
        best_at: Timesteps of the model ``best_model.zip`` holds after :meth:`apply`
            (None: none yet).
    """

    def __init__(self, run_dir: Path, steps: int) -> None:
        self.run_dir, self.steps = run_dir, int(steps)
        self.old: dict[str, Any] = {}
        self.kept: list[dict[str, Any]] = []
        self.later: list[dict[str, Any]] = []
        self.files: list[Path] = []
        self.best_at: int | None = None
        self.best_from: Path | None = None  # the eval/best/ copy to put in best_model.zip
        self.drop_best = False
        self.rewrite = False  # evaluations.json names another best model
        self.config_text: str | None = None

    @classmethod
    def plan(cls, run_dir: Path, steps: int, from_final: bool = False, config_text: str | None = None) -> Rewind:
        """What resuming ``run_dir`` at ``steps`` keeps and sets aside (no file is touched).

        Args:
            run_dir: The run folder.
            steps: The resumed model's timesteps.
            from_final: The resumed model is the run's ``model.zip`` (or a copy of it).
            config_text: The run's ``config.yaml`` before the resumed run rewrote it
                (the branch's settings; None: the file as it is).
        """
        self = cls(run_dir, steps)
        self.config_text = config_text
        path = run_dir / EVALUATIONS
        self.old = old = json.loads(path.read_text()) if path.is_file() else {}
        history = old.get("history", [])
        record = run_dir / "run.json"  # written when a run finishes, with its model.zip
        made = json.loads(record.read_text()).get("num_timesteps") if record.is_file() else None

        self.kept = [h for h in history if _kept_at(h, steps, from_final, made)]
        self.later = [h for h in history if not _kept_at(h, steps, from_final, made)]
        gone = {h["timesteps"] for h in self.later}
        for folder, later in (("checkpoints", lambda n: n > steps), (BEST_COPIES, lambda n: n in gone)):
            if (run_dir / folder).is_dir():
                for p in sorted((run_dir / folder).iterdir()):
                    n = _steps_of(p)
                    if n is not None and later(n):
                        self.files.append(p)
        if not from_final and isinstance(made, int) and made >= steps:
            names = ("model.zip", "model_replay_buffer.pkl", "run.json")
            self.files += [run_dir / name for name in names if (run_dir / name).is_file()]
        best = _first_best(self.kept)
        current = run_dir / "best_model.zip"
        has_best = current.is_file()
        legacy = "best_model_timesteps" not in old
        old_best = _first_best(history) if legacy else old["best_model_timesteps"]
        copy = run_dir / BEST_COPIES / f"model_{best}_steps.zip"
        if best is not None and copy.is_file():
            self.best_at = best
            if not (has_best and _same_model(current, copy)):
                self.best_from, self.drop_best = copy, has_best
        elif best is not None and has_best and old_best == best:
            self.best_at = best  # a folder without copies: best_model.zip is already that model
        else:  # no kept evaluation, or a folder without copies whose best is not kept
            self.drop_best = has_best
        self.rewrite = not legacy and old_best != self.best_at
        return self

    @property
    def needed(self) -> bool:
        """Whether :meth:`apply` has a file to move or copy, or ``evaluations.json`` to correct."""
        return bool(self.later or self.files or self.drop_best or self.best_from or self.rewrite)

    def apply(self) -> bool:
        """Set the later branch aside (see the class); returns :attr:`needed`."""
        if not self.needed:
            return False
        moved = [*self.files, *([self.run_dir / "best_model.zip"] if self.drop_best else [])]
        dest = None
        if moved or self.later:
            dest = self.run_dir / DISCARDED / f"after_{self.steps}_steps"
            k = 1
            while dest.exists():
                k += 1
                dest = self.run_dir / DISCARDED / f"after_{self.steps}_steps-{k}"
            dest.mkdir(parents=True)
            for p in moved:
                target = dest / p.relative_to(self.run_dir)
                target.parent.mkdir(parents=True, exist_ok=True)
                p.replace(target)
            # The branch as a run folder: its settings and the copies of its kept ancestors' best models.
            if self.config_text is not None:
                (dest / "config.yaml").write_text(self.config_text)
            elif (self.run_dir / "config.yaml").is_file():
                shutil.copyfile(self.run_dir / "config.yaml", dest / "config.yaml")
            if (self.run_dir / BEST_COPIES).is_dir():
                shutil.copytree(self.run_dir / BEST_COPIES, dest / BEST_COPIES, dirs_exist_ok=True)
            if self.old:
                (dest / EVALUATIONS).parent.mkdir(exist_ok=True)
                (dest / EVALUATIONS).write_text(json.dumps(self.old, indent=1) + "\n")
        if self.best_from is not None:
            shutil.copyfile(self.best_from, self.run_dir / "best_model.zip")
        if dest is not None:
            print(
                f"tpsm-train: resumed at {self.steps} timesteps; what the run made that this one does not "
                f"continue ({len(moved)} files, {len(self.later)} evaluations) is in {dest}",
                file=sys.stderr,
            )
        if self.best_at is None and self.kept:
            print(
                f"tpsm-train: no copy of the best kept evaluation's model ({_first_best(self.kept)} timesteps; "
                "the run folder predates eval/best/): the next evaluation writes best_model.zip",
                file=sys.stderr,
            )
        return True


def progress_bar_available() -> bool:
    """Whether stable-baselines3's progress bar can run (it needs tqdm and rich)."""
    import importlib.util

    return all(importlib.util.find_spec(name) is not None for name in ("tqdm", "rich"))


def _replay_buffer_of(path: Path) -> Path | None:
    """The replay buffer saved beside a model: ``model_replay_buffer[_N_steps].pkl``."""
    m = re.fullmatch(r"(.*)_(\d+)_steps", path.stem)
    name = f"{m.group(1)}_replay_buffer_{m.group(2)}_steps.pkl" if m else f"{path.stem}_replay_buffer.pkl"
    candidate = path.with_name(name)
    return candidate if candidate.is_file() else None


def _run_dir_of(path: Path) -> Path:
    """The run folder of a model file: its folder, or the one holding ``checkpoints/`` or ``eval/best/``."""
    if path.parent.name == "checkpoints":
        return path.parent.parent
    if path.parent.name == "best" and path.parent.parent.name == "eval":
        return path.parent.parent.parent
    return path.parent


def train(
    algo: str | None,
    env: str | None,
    *,
    config_path: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    force: bool = False,
    progress: bool = True,
    verbose: int = 0,
    command: str = "",
) -> dict[str, Any]:
    """Train (or resume) an agent and save it; see the module docstring for the run folder.

    Args:
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``; None with ``resume`` (read from the model).
        env: Short name or id; None with ``resume`` (read from ``run.json``).
        config_path: YAML file; None: ``configs/ALGO.yaml`` (a resumed run: its ``config.yaml``).
        overrides: ``--set`` values (also ``total_timesteps``, ``seed``, ``action_mode``...).
        out: Run folder; None: ``runs/ALGO-ENV-MODE-sSEED`` (resumed: the checkpoint's run).
        resume: A model ``.zip`` to continue from: its weights, optimiser state,
            timestep count and (SB3 off-policy) replay buffer; training goes on
            until ``total_timesteps`` in all.
        force: Train into an ``out`` that holds a previous run: its files
            (:data:`RUN_FILES`, :data:`RUN_FOLDERS`) are set aside, deleted at the
            first training step and put back if anything fails before it. Without it, that is
            an error (also when resuming into another run's folder).
        progress: Show stable-baselines3's progress bar (it needs rich; without
            rich, one line says so and training goes on without the bar).
        verbose: stable-baselines3 verbosity.
        command: The command line, recorded in ``run.json``.

    Returns:
        The ``run.json`` content.

    Raises:
        BaselinesError: Unknown algorithm / environment / key, a missing file,
            a resume that disagrees with ``algo`` or ``env``, nothing left to train,
            an ``out`` that holds a previous run (without ``force``), or
            hyper-parameters that stable-baselines3 refuses.
        ConfigurationError: ``out`` cannot be created or written.
    """
    overrides = dict(overrides or {})
    base = None
    resume_path = None
    if resume is not None:
        resume_path = Path(resume)
        if resume_path.is_dir():
            resume_path = resume_path / "model.zip"
        if not resume_path.is_file():
            raise BaselinesError(f"model file not found: {resume_path}")
        found = detect_algorithm(resume_path)
        if algo is not None and str(algo).lower() != found:
            raise BaselinesError(f"--algo {algo} but {resume_path} is a {found.upper()} model")
        algo = found
        # run.json is written when a run finishes; config.yaml when it starts, so an
        # interrupted run has only the latter.
        config_file = _run_dir_of(resume_path) / "config.yaml"
        saved = load_yaml(config_file.read_text(), source=config_file) if config_file.is_file() else None
        trained_on = read_sidecar(resume_path).get("env") or (saved or {}).get("env")
        if env is None:
            env = trained_on
            if env is None:
                raise BaselinesError(f"no run.json or config.yaml beside {resume_path}: pass --env")
        elif trained_on and resolve_env_id(env) != resolve_env_id(trained_on):
            raise BaselinesError(f"--env {env} but {resume_path} was trained on {trained_on}")
        if config_path is None:
            base = saved
    if algo is None or env is None:
        raise BaselinesError("give --algo and --env (or --resume a model)")
    config = load_config(algo, env, config_path, overrides, base=base)
    if resume_path is not None:
        _refuse_fixed_on_resume(config, saved, overrides, resume_path)
    name = short_name(config["env"])
    if out is None:
        out = (
            _run_dir_of(resume_path)
            if resume_path is not None
            else Path("runs") / f"{config['algo']}-{name}-{config['action_mode'].replace('+', '-')}-s{config['seed']}"
        )
    run_dir = Path(out)
    continues = resume_path is not None and run_dir.resolve() == _run_dir_of(resume_path).resolve()
    previous = [] if continues else _previous_run(run_dir)
    if previous and not force:
        raise BaselinesError(
            f"{run_dir} holds a previous run ({', '.join(previous)}): give another --out, "
            "--resume to continue it, or --force to replace it"
        )
    if previous and resume_path is not None:
        for name in (*RUN_FILES, *RUN_FOLDERS):
            if resume_path.resolve().is_relative_to((run_dir / name).resolve()):
                raise BaselinesError(
                    f"--force would set {run_dir / name} aside before resuming from {resume_path}: "
                    "copy the model out of the folder first"
                )
    created = not run_dir.exists()
    prepare_output_dir(run_dir)
    # --force: the previous run's files are set aside, put back if nothing gets trained,
    # and deleted at the first environment step of training.
    aside = _set_aside(run_dir) if previous else None
    started = False

    def start() -> None:
        nonlocal started
        started = True
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)

    try:
        return _train_into(run_dir, config, overrides, resume_path, progress, verbose, command, start)
    except BaseException:
        if not started:
            if aside is not None:
                _put_back(run_dir, aside)
            elif created:  # nothing trained: leave no half-made run folder behind
                shutil.rmtree(run_dir, ignore_errors=True)
        raise


def _refuse_fixed_on_resume(config: dict, saved: dict | None, overrides: dict, resume_path: Path) -> None:
    """A resumed run keeps its seed and its network: a seed or policy_kwargs other than the
    run's own (from --seed, --set or --config) would be recorded in config.yaml and run.json
    but not applied. ``saved``: the run's config.yaml (None: only --seed / --set are known
    to change them, and are refused)."""
    for key in ("seed", "policy_kwargs"):
        if saved is not None and key in saved:
            if config[key] == saved[key]:
                continue
            given = f"{key} {config[key]!r} (the run's: {saved[key]!r})"
        else:
            named = [k for k in overrides if k == key or k.startswith(f"{key}.")]
            if not named:
                continue
            given = named[0]
        raise BaselinesError(
            f"{given} cannot change a resumed run ({resume_path} keeps its own {key}); start a new run to use another"
        )


def _previous_run(run_dir: Path) -> list[str]:
    """What marks ``run_dir`` as holding a run: its files, or checkpoints of an interrupted one."""
    found = [name for name in ("model.zip", "run.json", "config.yaml") if (run_dir / name).is_file()]
    if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
        found.append("checkpoints/")
    return found


#: The folder inside a run folder where ``--force`` keeps the previous run until training starts.
ASIDE = ".previous-run"


def _set_aside(run_dir: Path) -> Path:
    """Move the run's files (:data:`RUN_FILES`, :data:`RUN_FOLDERS`) into ``run_dir / ASIDE``."""
    aside = run_dir / ASIDE
    shutil.rmtree(aside, ignore_errors=True)
    aside.mkdir()
    for name in (*RUN_FILES, *RUN_FOLDERS):
        if os.path.lexists(run_dir / name):
            (run_dir / name).replace(aside / name)
    return aside


def _put_back(run_dir: Path, aside: Path) -> None:
    """Undo :func:`_set_aside`, dropping what the failed run wrote in their place."""
    for name in (*RUN_FILES, *RUN_FOLDERS):
        new = run_dir / name
        if new.is_dir() and not new.is_symlink():
            shutil.rmtree(new, ignore_errors=True)
        elif os.path.lexists(new):
            new.unlink()
        if os.path.lexists(aside / name):
            (aside / name).replace(new)
    shutil.rmtree(aside, ignore_errors=True)


def _train_into(
    run_dir: Path,
    config: dict[str, Any],
    overrides: dict[str, Any],
    resume_path: Path | None,
    progress: bool,
    verbose: int,
    command: str,
    start: Callable[[], None],
) -> dict[str, Any]:
    """The body of :func:`train` once the run folder is there; ``start()`` at the first training step."""
    import torch

    torch.set_num_threads(config["torch_threads"])
    # Closed however the run ends: a failure in SB3's setup left the Monitor files open.
    with closing(_make_vec_env(config, run_dir / "monitor", append=resume_path is not None)) as vec_env:
        cls = algorithm_class(config["algo"])
        action_dim = int(vec_env.action_space.shape[0])
        tb = str(run_dir / "tb")
        if resume_path is not None:
            # Only the hyperparameters given with --set change a resumed model (the rest are saved in it).
            names = _hyperparam_names(config["algo"])
            changed = {k.removeprefix("hyperparams.") for k in overrides}
            changed = {k for k in changed if k in names and k in config["hyperparams"]}
            extra = _hyperparams({k: config["hyperparams"][k] for k in changed}, action_dim)
            try:
                model = cls.load(resume_path, env=vec_env, device=config["device"], tensorboard_log=tb, **extra)
            except (ValueError, KeyError) as exc:
                raise BaselinesError(f"cannot resume from {resume_path}: {exc}") from None
            buffer = _replay_buffer_of(resume_path)
            if hasattr(model, "replay_buffer") and buffer is not None:
                cast("OffPolicyAlgorithm", model).load_replay_buffer(buffer)
            replay_loaded = int(model.replay_buffer.size()) if hasattr(model, "replay_buffer") else None
            start_steps = int(model.num_timesteps)
        else:
            policy_kwargs = _policy_kwargs(config["policy_kwargs"])
            hyperparams = _hyperparams(config["hyperparams"], action_dim)
            try:
                model = cls(
                    config["policy"],
                    vec_env,
                    tensorboard_log=tb,
                    policy_kwargs=policy_kwargs,
                    verbose=verbose,
                    seed=config["seed"],
                    device=config["device"],
                    **hyperparams,
                )
            except TpsmError:  # ours (an environment's), not a refusal of the settings
                raise
            except (AssertionError, ValueError, TypeError, RuntimeError) as exc:  # SB3's and torch's argument checks
                raise BaselinesError(
                    f"stable-baselines3 refused the {config['algo'].upper()} settings ({type(exc).__name__}: {exc})"
                ) from exc
            start_steps = 0
            replay_loaded = None
        remaining = config["total_timesteps"] - start_steps
        if remaining <= 0:
            raise BaselinesError(
                f"{resume_path} has already {start_steps} timesteps >= total_timesteps {config['total_timesteps']}; "
                "raise it with --timesteps"
            )
        before = (run_dir / "config.yaml").read_text() if (run_dir / "config.yaml").is_file() else None
        (run_dir / "config.yaml").write_text(_dump_yaml(config))
        callbacks, evaluator = _callbacks(config, run_dir, start, resume_path, before)
        previous = read_sidecar(resume_path) if resume_path is not None else {}  # before Rewind moves run.json
        if progress and not progress_bar_available():
            print(
                "tpsm-train: no progress bar: stable-baselines3's needs tqdm and rich (pip install rich); "
                "training without it",
                file=sys.stderr,
            )
            progress = False
        warmup = getattr(model, "learning_starts", None)  # SAC and TD3: no gradient step until past it
        if warmup is not None and config["total_timesteps"] <= warmup:
            print(
                f"tpsm-train: warning: total_timesteps {config['total_timesteps']} <= learning_starts {warmup}: "
                f"{config['algo'].upper()} only collects transitions and makes no gradient step, so the saved "
                "model is its initial policy; raise --timesteps or lower learning_starts (--set learning_starts=N)",
                file=sys.stderr,
            )
        started = time.perf_counter()
        model.learn(
            total_timesteps=remaining,
            callback=callbacks,
            log_interval=config["log_interval"],
            tb_log_name=config["algo"].upper(),
            reset_num_timesteps=resume_path is None,
            progress_bar=progress,
        )
        wall = time.perf_counter() - started
        model.save(run_dir / "model.zip")
        if hasattr(model, "replay_buffer"):
            cast("OffPolicyAlgorithm", model).save_replay_buffer(run_dir / "model_replay_buffer.pkl")
    last = evaluator.history[-1]["model"] if evaluator.history else {}
    record = {
        "algo": config["algo"],
        "env": config["env"],
        "action_mode": config["action_mode"],
        "env_kwargs": config["env_kwargs"],
        "max_episode_steps": config["max_episode_steps"],
        "seed": config["seed"],
        "total_timesteps": config["total_timesteps"],
        "num_timesteps": int(model.num_timesteps),
        # SB3's train/n_updates, over the whole run: PPO's epochs, SAC's and TD3's gradient steps
        "n_updates": int(getattr(model, "_n_updates", 0)),
        "wall_time_s": wall,  # of this invocation
        "wall_time_before_s": float(previous.get("wall_time_before_s", 0.0)) + float(previous.get("wall_time_s", 0.0)),
        "fps": (model.num_timesteps - start_steps) / wall if wall > 0 else None,
        "resumed_from": str(resume_path) if resume_path is not None else previous.get("resumed_from"),
        "resumed_at_timesteps": start_steps if resume_path is not None else None,
        "replay_buffer_loaded": replay_loaded,  # transitions restored on resume (SAC / TD3)
        "final_eval": {k: last[k]["mean"] for k in ("return", "cost", "success_rate")} if last else None,
        "analytic_eval": {k: evaluator.analytic[k]["mean"] for k in ("return", "cost", "success_rate")},
        "finished": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": command,
        "versions": _versions(),
    }
    (run_dir / "run.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
    return record


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    import tpsm_envs

    return {
        "tpsm_envs": tpsm_envs.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
    }


def _dump_yaml(config: dict[str, Any]) -> str:
    import yaml

    return yaml.safe_dump(json.loads(json.dumps(config, default=str)), sort_keys=False)


def build_parser() -> argparse.ArgumentParser:
    """The ``tpsm-train`` argument parser."""
    p = argparse.ArgumentParser(
        prog="tpsm-train",
        description="Train a stable-baselines3 agent (PPO, SAC, TD3) on a bar-carrying environment, "
        "evaluated periodically against the paper's analytic controller.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {tpsm_envs.__version__}")
    p.add_argument("--algo", default=None, help=f"one of {', '.join(ALGORITHMS)} (read from the model with --resume)")
    p.add_argument("--env", default=None, help="planar, puma, or a full id (read from run.json with --resume)")
    p.add_argument("--action-mode", choices=ACTION_MODES, default=None, help="default: the config's (speed)")
    p.add_argument("--config", default=None, help="YAML file (default: configs/ALGO.yaml, shipped in the wheel)")
    p.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="overrides: run keys (total_timesteps=..., n_envs=...), hyperparameters (learning_rate=3e-4), "
        "dotted paths (policy_kwargs.net_arch=[64,64], env_kwargs.disturbance_amplitude=2.0)",
    )
    p.add_argument("--timesteps", type=int, default=None, help="total_timesteps (with --resume: the total to reach)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's, 0)")
    p.add_argument("--backend", choices=("auto", "fast", "reference"), default=None, help="engine (default: auto)")
    p.add_argument("--out", default=None, help="run folder (default: runs/ALGO-ENV-MODE-sSEED)")
    p.add_argument("--resume", default=None, metavar="PATH", help="continue from a model or checkpoint .zip")
    p.add_argument("--force", action="store_true", help="train into an --out that holds a previous run (replaces it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--verbose", type=int, default=0, help="stable-baselines3 verbosity (0, 1, 2)")
    return p


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    overrides = parse_assignments(args.set, "--set")
    for key, value in (
        ("total_timesteps", args.timesteps),
        ("seed", args.seed),
        ("action_mode", args.action_mode),
        ("backend", args.backend),
    ):
        if value is not None:
            overrides[key] = value
    argv_list = list(sys.argv[1:] if argv is None else argv)
    record = train(
        args.algo,
        args.env,
        config_path=args.config,
        overrides=overrides,
        out=args.out,
        resume=args.resume,
        force=args.force,
        progress=not args.no_progress,
        verbose=args.verbose,
        command="tpsm-train " + " ".join(argv_list),
    )
    ev, an = record["final_eval"] or {}, record["analytic_eval"]
    print(
        f"trained {record['algo'].upper()} on {record['env']} ({record['action_mode']}) to "
        f"{record['num_timesteps']} timesteps (n_updates {record['n_updates']}) in {record['wall_time_s']:.0f} s; "
        f"eval return {ev.get('return', float('nan')):.2f} (analytic {an['return']:.2f}), "
        f"cost {ev.get('cost', float('nan')):.2f} (analytic {an['cost']:.2f})"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tpsm-train``; returns the exit status (2 on a user error, with one line on stderr)."""
    return cli_guard("tpsm-train", _main, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
