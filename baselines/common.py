"""What the baselines share: environment names, environment construction, errors, the CLI guard.

The two bar-carrying environments go by short names (``planar``, ``puma``) as
well as by their Gymnasium ids; :func:`make_env` builds one the way the
evaluation and training commands both need it, and :func:`cli_guard` turns the
errors a user can cause into one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

import tpsm_envs  # noqa: F401  (registers the environments)
from tpsm_envs.envs.base import ACTION_MODES, BarCarryEnv
from tpsm_envs.errors import TpsmError

__all__ = [
    "ACTION_MODES",
    "ENV_IDS",
    "EXIT_USAGE",
    "BaselinesError",
    "EpisodeCost",
    "action_mode_from_dim",
    "bar_env",
    "cli_guard",
    "env_class",
    "load_yaml",
    "make_env",
    "parse_assignments",
    "resolve_env_id",
    "short_name",
]

#: Short name -> Gymnasium id of each environment.
ENV_IDS: dict[str, str] = {
    "planar": "tpsm_envs/PlanarBarCarry-v0",
    "puma": "tpsm_envs/PumaBarCarry-v0",
}

#: Exit status of a command stopped by a user error (argparse's convention).
EXIT_USAGE = 2


class BaselinesError(TpsmError, ValueError):
    """A user error in the baselines: unknown name, missing file, bad configuration."""


def resolve_env_id(name: str) -> str:
    """The Gymnasium id of an environment given by short name or id.

    Args:
        name: ``"planar"``, ``"puma"``, or an id such as
            ``"tpsm_envs/PlanarBarCarry-v0"``, ``"PlanarBarCarry-v0"`` or
            ``"tpsm_envs:PlanarBarCarry-v0"`` (case-insensitive).

    Returns:
        The namespaced id, e.g. ``"tpsm_envs/PlanarBarCarry-v0"``.

    Raises:
        BaselinesError: Not one of the bar-carrying environments.
    """
    key = str(name).strip()
    if key.lower() in ENV_IDS:
        return ENV_IDS[key.lower()]
    tail = key.replace(":", "/").rsplit("/", 1)[-1].lower()
    for env_id in ENV_IDS.values():
        if env_id.rsplit("/", 1)[-1].lower() == tail:
            return env_id
    choices = ", ".join([*ENV_IDS, *ENV_IDS.values()])
    raise BaselinesError(f"unknown environment {name!r}; choose one of {choices}")


def short_name(env_id: str) -> str:
    """``"planar"`` or ``"puma"`` for an environment id or short name."""
    full = resolve_env_id(env_id)
    return next(k for k, v in ENV_IDS.items() if v == full)


def bar_env(env: gym.Env) -> BarCarryEnv:
    """The bar-carrying environment under any wrappers (``env.unwrapped``, typed)."""
    return cast(BarCarryEnv, env.unwrapped)


def env_class(env_id: str) -> type[BarCarryEnv]:
    """The environment class registered under an id or short name (not instantiated)."""
    from gymnasium.envs.registration import load_env_creator

    entry_point = gym.spec(resolve_env_id(env_id)).entry_point  # "module:Class" (tpsm_envs.envs)
    return cast("type[BarCarryEnv]", load_env_creator(str(entry_point)))


def action_mode_from_dim(env_id: str, dim: int) -> str:
    """The action mode whose action space has ``dim`` entries in this environment.

    ``"speed"`` has 1 entry, ``"reference"`` k (the coordination vector) and
    ``"speed+reference"`` k + 1.

    Raises:
        BaselinesError: No mode of this environment has ``dim`` entries.
    """
    k = len(env_class(env_id).coordinate_names)
    dims = {"speed": 1, "reference": k, "speed+reference": k + 1}
    for mode, d in dims.items():
        if d == dim:
            return mode
    raise BaselinesError(f"no action mode of {resolve_env_id(env_id)} has {dim} action entries (modes: {dims})")


#: Arguments of :func:`make_env` that ``env_kwargs`` must not repeat, and where to set them instead.
OWN_ARGUMENTS = {
    "action_mode": "--action-mode, or a training config's action_mode",
    "max_episode_steps": "tpsm-eval --max-episode-steps, or a training config's max_episode_steps",
    "backend": "--backend",
    "render_mode": "tpsm-eval --video",
}


def make_env(
    env: str,
    *,
    action_mode: str | None = None,
    backend: str = "auto",
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> gym.Env:
    """A bar-carrying environment made with :func:`gymnasium.make`.

    Args:
        env: Short name or id (:func:`resolve_env_id`).
        action_mode: ``"speed"``, ``"reference"`` or ``"speed+reference"``;
            None for the environment's default.
        backend: Engine: ``"auto"``, ``"fast"`` or ``"reference"``.
        max_episode_steps: Steps of the time limit; None for the registered 1000.
        render_mode: None or ``"rgb_array"`` (for videos).
        env_kwargs: Further constructor arguments (reward weights,
            ``disturbance_amplitude`` [rad/s^2], ...).

    Raises:
        BaselinesError: Unknown environment or action mode; ``env_kwargs`` sets
            one of :data:`OWN_ARGUMENTS`.
        tpsm_envs.errors.ConfigurationError: An invalid constructor argument.
    """
    env_id = resolve_env_id(env)
    kwargs = dict(env_kwargs or {})
    own = [k for k in OWN_ARGUMENTS if k in kwargs]
    if own:  # the argument would override it (or clash with it), and records would say otherwise
        key = own[0]
        raise BaselinesError(f"env_kwargs must not set {key}: it has its own option ({OWN_ARGUMENTS[key]})")
    if action_mode is not None:
        if action_mode not in ACTION_MODES:
            raise BaselinesError(f"unknown action mode {action_mode!r}; choose one of {', '.join(ACTION_MODES)}")
        kwargs["action_mode"] = action_mode
    if max_episode_steps is not None:
        if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)):
            raise BaselinesError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if max_episode_steps < 1:
            raise BaselinesError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        kwargs["max_episode_steps"] = int(max_episode_steps)
    try:
        return gym.make(env_id, backend=backend, render_mode=render_mode, **kwargs)
    except TypeError as exc:  # an argument the constructor does not take
        raise BaselinesError(f"{env_id}: {exc}") from None


def _yaml_loader() -> type:
    """A safe YAML loader that also reads ``3e-4`` as a number (YAML 1.1 wants ``3.0e-4``)."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    number = re.compile(
        r"^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?|[0-9][0-9_]*[eE][-+]?[0-9]+|\.[0-9_]+(?:[eE][-+]?[0-9]+)?"
        r"|\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
    )
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", number, list("-+0123456789."))
    return Loader


def load_yaml(text: str, source: str | Path | None = None) -> Any:
    """Parse YAML text (safe; ``3e-4`` is a float).

    Raises:
        BaselinesError: With ``source`` (the file the text came from), for text that
            is not YAML; the error names the file. Without it, ``yaml.YAMLError``.
    """
    import yaml

    try:
        return yaml.load(text, Loader=_yaml_loader())  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        if source is None:
            raise
        raise BaselinesError(f"{source}: not valid YAML: {exc}") from None


def _json_or_number(text: str) -> Any:
    """JSON, or a number JSON does not spell (``.04``, ``2.``, ``1e3``... as YAML reads them)."""
    try:
        return json.loads(text)
    except ValueError:
        return float(text)


def parse_assignments(items: Sequence[str] | None, what: str = "setting") -> dict[str, Any]:
    """``["a=1", "b.c=[64, 64]"]`` -> ``{"a": 1, "b.c": [64, 64]}``; values are read as YAML.

    Without PyYAML (a core install, without the ``rl`` extra) values are read as
    JSON, which covers numbers, lists, ``true`` / ``false`` and ``null``, or as
    a Python float (``.04``, ``2.``); a value that parses as neither stays a string.

    Raises:
        BaselinesError: An item without ``=`` or with an empty key.
    """
    parse: Callable[[str], Any]
    errors: tuple[type[Exception], ...]
    try:
        import yaml

        parse, errors = load_yaml, (yaml.YAMLError,)
    except ImportError:
        parse, errors = _json_or_number, (ValueError,)
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise BaselinesError(f"{what} {item!r} must look like KEY=VALUE")
        try:
            out[key] = parse(text) if text.strip() else None
        except errors:
            out[key] = text
    return out


class EpisodeCost(gym.Wrapper):
    """Adds the episode's accumulated safety cost and violations to the last step's ``info``.

    At the step that ends an episode (terminated or truncated) ``info`` gets
    ``episode_cost`` (sum of ``info["cost"]`` over the episode) and
    ``episode_violations`` (steps with ``info["shield"]["max_excess"] > 0``),
    so that :class:`stable_baselines3.common.monitor.Monitor` can log them with
    ``info_keywords``. Place it inside the ``Monitor``.
    """

    #: The keys this wrapper adds (pass them to ``Monitor(info_keywords=...)``).
    keys = ("episode_cost", "episode_violations", "is_success")

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._cost = 0.0
        self._violations = 0

    def reset(self, **kwargs: Any):
        self._cost = 0.0
        self._violations = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._cost += float(info.get("cost", 0.0))
        self._violations += int(info.get("shield", {}).get("max_excess", 0.0) > 0.0)
        if terminated or truncated:
            info = {
                **info,
                "episode_cost": self._cost,
                "episode_violations": self._violations,
                "is_success": bool(info.get("is_success", False)),
            }
        return obs, reward, terminated, truncated, info


#: Top-level modules of the ``rl`` extra (and PyTorch, which stable-baselines3 needs).
RL_EXTRA = frozenset({"stable_baselines3", "torch", "yaml", "tensorboard"})


def cli_guard(prog: str, main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None) -> int:
    """Run a command's ``main``; a user error becomes one line on stderr and exit status 2.

    User errors are :class:`~tpsm_envs.errors.TpsmError` (which includes
    :class:`BaselinesError`), a missing file, a malformed YAML file and a
    missing package of the ``rl`` extra (:data:`RL_EXTRA`); any other
    exception is a bug and keeps its traceback.
    """
    try:
        import yaml

        yaml_errors: tuple[type[BaseException], ...] = (yaml.YAMLError,)
    except ImportError:  # the rl extra is not installed: only what needs it fails
        yaml_errors = ()
    caught: tuple[type[BaseException], ...] = (TpsmError, FileNotFoundError, *yaml_errors)
    try:
        return int(main(argv) or 0)
    except caught as exc:
        message = " ".join(str(exc).split())
        print(f"{prog}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] not in RL_EXTRA:
            raise
        print(
            f"{prog}: error: {exc.name} is not installed; it comes with the rl extra: "
            "pip install torch --index-url https://download.pytorch.org/whl/cpu && pip install 'tpsm-envs[rl]'",
            file=sys.stderr,
        )
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
