"""PettingZoo environments: one agent per robot, the coordination supervisor as one shared shield.

::

    from tpsm_envs.multiagent import bar_carry_v0

    env = bar_carry_v0.parallel_env(scenario="puma")   # parallel API
    aec = bar_carry_v0.env(scenario="planar")          # AEC API

:mod:`.bar_carry_v0` documents the agents, spaces, rewards and cost.
:class:`~tpsm_envs.multiagent.shared_policy.SharedPolicyVecEnv` (needs the
``[rl]`` extra, imported on first use) trains one stable-baselines3 policy for
both robots.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from tpsm_envs.multiagent import bar_carry_v0

__all__ = ["SharedPolicyVecEnv", "bar_carry_v0"]


def __getattr__(name: str) -> Any:
    if name == "SharedPolicyVecEnv":
        value = import_module("tpsm_envs.multiagent.shared_policy").SharedPolicyVecEnv
        globals()[name] = value
        return value
    raise AttributeError(f"module 'tpsm_envs.multiagent' has no attribute {name!r}")
