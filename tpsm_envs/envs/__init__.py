"""Gymnasium environments in which the coordination supervisor is a safety shield.

Importing :mod:`tpsm_envs` registers them (declaratively, with string entry
points, so no environment module is imported until one is made)::

    import gymnasium as gym
    import tpsm_envs  # noqa: F401

    env = gym.make("tpsm_envs/PlanarBarCarry-v0")           # Section 7: two planar 3R robots
    env = gym.make("tpsm_envs/PumaBarCarry-v0")             # Section 8: two PUMA-762 and a sphere
    env = gym.make("tpsm_envs:PlanarBarCarry-v0")           # imports tpsm_envs first

Each id is also registered without the namespace (``"PlanarBarCarry-v0"``),
which is what the ``"tpsm_envs:PlanarBarCarry-v0"`` form looks up.

The ids are registered with ``disable_env_checker=True``: Gymnasium's
``PassiveEnvChecker`` (1.4) breaks for good when the first ``reset`` raises, as ours
does on a start outside level 1 or a bad option (every later ``step`` raises
``TypeError`` inside the checker). The environments pass the full
``gymnasium.utils.env_checker.check_env`` in the test suite instead;
``gym.make(id, disable_env_checker=False)`` brings the passive checker back.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "PlanarBarCarryEnv", "PumaBarCarryEnv", "SafetyGymnasiumWrapper"]

#: Steps of the TimeLimit of every environment (20 s at the default control_dt of 0.02 s).
MAX_EPISODE_STEPS = 1000

_ENTRY_POINTS = {
    "PlanarBarCarry-v0": "tpsm_envs.envs.planar_bar_carry_v0:PlanarBarCarryEnv",
    "PumaBarCarry-v0": "tpsm_envs.envs.puma_bar_carry_v0:PumaBarCarryEnv",
}

#: The registered ids (namespaced).
ENV_IDS = tuple(f"tpsm_envs/{name}" for name in _ENTRY_POINTS)

for _name, _entry in _ENTRY_POINTS.items():
    for _id in (f"tpsm_envs/{_name}", _name):
        if _id not in registry:
            register(id=_id, entry_point=_entry, max_episode_steps=MAX_EPISODE_STEPS, disable_env_checker=True)

_LAZY = {
    "PlanarBarCarryEnv": "tpsm_envs.envs.planar_bar_carry_v0",
    "PumaBarCarryEnv": "tpsm_envs.envs.puma_bar_carry_v0",
    "SafetyGymnasiumWrapper": "tpsm_envs.envs.safety",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'tpsm_envs.envs' has no attribute {name!r}")
