"""Policies with stable-baselines3's ``predict`` signature, and a loader by name or file.

Every policy here answers ``predict(observation, state=None, episode_start=None,
deterministic=True) -> (action, state)`` for one observation (shape (d,)) or
a batch (shape (B, d)), exactly like a stable-baselines3 model, so one
evaluation function (:func:`baselines.evaluate.evaluate_policy`) serves the
paper's controller, a random policy and trained agents alike:

>>> env = make_env("planar", action_mode="speed")              # doctest: +SKIP
>>> policy = load_policy("analytic", env)                     # doctest: +SKIP
>>> action, _ = policy.predict(env.reset(seed=0)[0])          # array([1.], dtype=float32)

* :class:`AnalyticPolicy`: the paper's controller, the neutral action (path
  speed +1, zero reference offsets) in any action mode; the supervisor's speed
  auto-regulation (Section 5.7) does the rest.
* :class:`RandomPolicy`: uniform actions from a seeded generator.
* :class:`SB3Policy`: a PPO, SAC or TD3 model loaded from a ``.zip``.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from baselines.common import ACTION_MODES, BaselinesError, action_mode_from_dim, bar_env

if TYPE_CHECKING:  # the rl extra
    from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = [
    "ALGORITHMS",
    "AnalyticPolicy",
    "Policy",
    "RandomPolicy",
    "SB3Policy",
    "detect_algorithm",
    "load_policy",
    "read_sidecar",
]

#: The stable-baselines3 algorithms the baselines train and load.
ALGORITHMS = ("ppo", "sac", "td3")

#: Keys of a saved model's ``data`` that only one of :data:`ALGORITHMS` has.
_ALGO_KEYS = {
    "ppo": ("clip_range", "n_epochs"),
    "td3": ("policy_delay", "target_noise_clip"),
    "sac": ("target_entropy", "ent_coef"),
}


@runtime_checkable
class Policy(Protocol):
    """Anything with stable-baselines3's ``predict`` (a model, or the policies here)."""

    def predict(
        self,
        observation: NDArray[np.float32],
        state: tuple[NDArray[Any], ...] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], tuple[NDArray[Any], ...] | None]:
        """The action for an observation, shape (d,) -> (a,) or (B, d) -> (B, a)."""
        ...


class _BoxPolicy:
    """Shared part of the policies defined by an action space: batching of observations.

    Args:
        action_space: The environment's ``Box`` action space, shape (a,).
        observation_space: The observation space; used to tell a batch
            (one more dimension) from a single observation. None: observations
            are taken to be 1-D, as in the bar-carrying environments.
    """

    def __init__(self, action_space: spaces.Box, observation_space: spaces.Space | None = None) -> None:
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise BaselinesError(f"needs a 1-D Box action space, got {action_space}")
        self.action_space = action_space
        self.observation_space = observation_space
        self._obs_ndim = (
            1 if observation_space is None or observation_space.shape is None else len(observation_space.shape)
        )

    def _batch_size(self, observation: Any) -> int | None:
        """None for a single observation, else the batch size B."""
        obs = np.asarray(observation)
        if obs.ndim == self._obs_ndim:
            return None
        if obs.ndim == self._obs_ndim + 1:
            return int(obs.shape[0])
        raise BaselinesError(
            f"observation must have {self._obs_ndim} (single) or {self._obs_ndim + 1} (batch) dimensions, "
            f"got shape {obs.shape}"
        )


class AnalyticPolicy(_BoxPolicy):
    """The paper's controller as a policy: path speed +1 and zero level-2 offsets.

    In the bar-carrying environments this action leaves everything to the
    supervisor, so an episode is the paper's run (:func:`tpsm_envs.simulate`):
    full commanded speed ``sdot_max``, the set point on the reference path, and
    the speed auto-regulation of eqs. (42-44) slowing the path down when level
    1 needs it. The action does not depend on the observation.

    Args:
        action_space: The environment's action space, ``Box(-1, 1, (a,))``.
        action_mode: ``"speed"`` (a = 1), ``"reference"`` (a = k) or
            ``"speed+reference"`` (a = k + 1; the speed entry first).
        observation_space: Optional, to recognise batched observations.

    Raises:
        BaselinesError: Unknown action mode, or ``"speed"`` with a != 1.
    """

    def __init__(
        self, action_space: spaces.Box, action_mode: str, observation_space: spaces.Space | None = None
    ) -> None:
        super().__init__(action_space, observation_space)
        if action_mode not in ACTION_MODES:
            raise BaselinesError(f"unknown action mode {action_mode!r}; choose one of {', '.join(ACTION_MODES)}")
        if action_mode == "speed" and action_space.shape != (1,):
            raise BaselinesError(f"action mode 'speed' has one action entry, the space has shape {action_space.shape}")
        self.action_mode = action_mode
        action = np.zeros(action_space.shape, dtype=action_space.dtype)
        if "speed" in action_mode:
            action[0] = 1.0
        #: The neutral action, shape (a,).
        self.action = action

    @classmethod
    def from_env(cls, env: gym.Env) -> AnalyticPolicy:
        """The analytic policy for an environment (its action space and ``action_mode``)."""
        return cls(cast(spaces.Box, env.action_space), bar_env(env).action_mode, env.observation_space)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The neutral action, shape (a,) for one observation or (B, a) for a batch of B.

        Args:
            observation: Shape (d,) or (B, d); only its shape is used.
            state: Passed through (the policy has no recurrent state).
            episode_start: Ignored.
            deterministic: Ignored (the policy is deterministic).

        Returns:
            ``(action, state)``.
        """
        b = self._batch_size(observation)
        action = self.action.copy() if b is None else np.tile(self.action, (b, 1))
        return action, state

    def __repr__(self) -> str:
        return f"AnalyticPolicy(action_mode={self.action_mode!r}, action={self.action.tolist()})"


class RandomPolicy(_BoxPolicy):
    """Uniform random actions in the action space's bounds, from a seeded generator.

    Args:
        action_space: The environment's action space, shape (a,).
        seed: Seed of the generator (None: fresh entropy).
        observation_space: Optional, to recognise batched observations.
    """

    def __init__(
        self, action_space: spaces.Box, seed: int | None = None, observation_space: spaces.Space | None = None
    ) -> None:
        super().__init__(action_space, observation_space)
        self._low = np.asarray(action_space.low, dtype=np.float64)
        self._high = np.asarray(action_space.high, dtype=np.float64)
        self.set_seed(seed)

    @classmethod
    def from_env(cls, env: gym.Env, seed: int | None = None) -> RandomPolicy:
        """A random policy for an environment's action space."""
        return cls(cast(spaces.Box, env.action_space), seed, env.observation_space)

    def set_seed(self, seed: int | None) -> None:
        """Restart the generator from ``seed`` (the evaluation does so once per seed)."""
        self.rng = np.random.default_rng(seed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """A uniform sample, shape (a,) or (B, a) (``deterministic`` is ignored: always random).

        Returns:
            ``(action, state)``.
        """
        b = self._batch_size(observation)
        shape = self.action_space.shape if b is None else (b, *self.action_space.shape)
        action = self.rng.uniform(self._low, self._high, size=shape).astype(self.action_space.dtype)
        return action, state

    def __repr__(self) -> str:
        return f"RandomPolicy(action_space={self.action_space})"


@dataclass
class SB3Policy:
    """A stable-baselines3 model loaded from a ``.zip``, with what is known about its training.

    ``predict`` is the model's own; :meth:`set_seed` seeds its stochastic
    actions (``deterministic=False``).

    Attributes:
        model: The loaded model (``PPO``, ``SAC`` or ``TD3``).
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        path: The file it was loaded from.
        metadata: The training sidecar (``run.json``: env, action mode, env
            kwargs, ...), or ``{}`` when there is none.
    """

    model: Any
    algo: str
    path: Path
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def action_space(self) -> spaces.Box:
        """The action space the model was trained with."""
        return self.model.action_space

    @property
    def observation_space(self) -> spaces.Space:
        """The observation space the model was trained with."""
        return self.model.observation_space

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The model's ``predict``: shape (d,) -> (a,), (B, d) -> (B, a)."""
        return self.model.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)

    def set_seed(self, seed: int | None) -> None:
        """Seed the model's random generators (Python, NumPy, torch)."""
        self.model.set_random_seed(seed)

    def action_mode(self, env: str) -> str:
        """The action mode the model acts in: from the sidecar, else from its action dimension."""
        mode = self.metadata.get("action_mode")
        return mode if mode else action_mode_from_dim(env, int(self.action_space.shape[0]))

    def __repr__(self) -> str:
        return f"SB3Policy(algo={self.algo!r}, path={str(self.path)!r})"


def read_sidecar(path: str | Path) -> dict[str, Any]:
    """The training metadata of a model file, or ``{}``.

    Looked for, in order: ``PATH.json`` beside the file, then ``run.json`` in
    the file's folder and its parent (a checkpoint lives in ``RUN/checkpoints``).
    """
    path = Path(path)
    for candidate in (path.with_suffix(".json"), path.parent / "run.json", path.parent.parent / "run.json"):
        if candidate.is_file():
            try:
                data = json.loads(candidate.read_text())
            except json.JSONDecodeError as exc:
                raise BaselinesError(f"{candidate}: not valid JSON ({exc})") from None
            if isinstance(data, dict):
                return data
    return {}


def detect_algorithm(path: str | Path) -> str:
    """``"ppo"``, ``"sac"`` or ``"td3"`` for a stable-baselines3 ``.zip``.

    The sidecar's ``algo`` when there is one (:func:`read_sidecar`), else the
    hyper-parameters stored in the zip's ``data`` that only one of the three has.

    Raises:
        BaselinesError: Not a stable-baselines3 zip of one of these algorithms.
    """
    path = Path(path)
    algo = str(read_sidecar(path).get("algo", "")).lower()
    if algo in ALGORITHMS:
        return algo
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError):
        raise BaselinesError(f"{path} is not a stable-baselines3 model (.zip with a 'data' entry)") from None
    for name, keys in _ALGO_KEYS.items():
        if any(k in data for k in keys):
            return name
    raise BaselinesError(f"{path}: cannot tell the algorithm; supported: {', '.join(ALGORITHMS)}")


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """The stable-baselines3 class of ``"ppo"``, ``"sac"`` or ``"td3"``.

    Raises:
        BaselinesError: Another name.
    """
    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise BaselinesError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    import stable_baselines3

    return getattr(stable_baselines3, name.upper())


def load_policy(spec: str | Path, env: gym.Env | None = None, *, seed: int | None = None) -> Policy:
    """A policy from ``"analytic"``, ``"random"`` or the path of a stable-baselines3 ``.zip``.

    Args:
        spec: The policy's name, a model file, or a run folder of ``tpsm-train``
            (its ``model.zip``).
        env: The environment it will act in; needed for ``"analytic"`` and
            ``"random"`` (its action space and mode), and used to check that a
            model's action space matches.
        seed: Seed of the random policy.

    Returns:
        An :class:`AnalyticPolicy`, :class:`RandomPolicy` or :class:`SB3Policy`.

    Raises:
        BaselinesError: Unknown policy name, missing model file, a file that
            is not a PPO / SAC / TD3 model, or a model whose action space does
            not fit ``env``.
    """
    name = str(spec)
    if name in ("analytic", "random"):
        if env is None:
            raise BaselinesError(f"policy {name!r} needs the environment (its action space)")
        return AnalyticPolicy.from_env(env) if name == "analytic" else RandomPolicy.from_env(env, seed)
    path = Path(name)
    if path.suffix != ".zip" and not path.exists():
        raise BaselinesError(f"unknown policy {name!r}; use 'analytic', 'random' or the path of a model .zip")
    if path.is_dir():  # a run folder of tpsm-train: its model
        if not (path / "model.zip").is_file():
            raise BaselinesError(f"{path} is a folder without a model.zip; give the model file")
        path = path / "model.zip"
    if not path.is_file():
        raise BaselinesError(f"model file not found: {path}")
    algo = detect_algorithm(path)
    try:
        model = algorithm_class(algo).load(path, device="cpu")
    except (ValueError, KeyError, RuntimeError, zipfile.BadZipFile) as exc:
        raise BaselinesError(f"cannot load {algo.upper()} model {path}: {exc}") from None
    policy = SB3Policy(model=model, algo=algo, path=path, metadata=read_sidecar(path))
    if env is not None and policy.action_space.shape != env.action_space.shape:
        mode = bar_env(env).action_mode
        raise BaselinesError(
            f"{path} acts with shape {policy.action_space.shape} but the environment's action_mode {mode!r} "
            f"has shape {env.action_space.shape}; pass the action mode the model was trained in"
        )
    if env is not None and policy.observation_space.shape != env.observation_space.shape:
        name = env.spec.id if env.spec else type(env.unwrapped).__name__
        raise BaselinesError(
            f"{path} observes shape {policy.observation_space.shape}, {name} gives {env.observation_space.shape}"
        )
    return policy
