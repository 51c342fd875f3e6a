"""Safety-Gymnasium's six-value step for code written for OmniSafe or Safety-Gymnasium."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

__all__ = ["SafetyGymnasiumWrapper"]


class SafetyGymnasiumWrapper(gym.Wrapper):
    """``step`` returns ``(obs, reward, cost, terminated, truncated, info)``.

    The cost is ``info["cost"]`` of the wrapped environment (see the
    environment's ``## Cost``); ``reset`` is unchanged.

    Example:
        >>> import gymnasium as gym, tpsm_envs
        >>> env = tpsm_envs.envs.SafetyGymnasiumWrapper(gym.make("tpsm_envs/PlanarBarCarry-v0"))
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        """Step the environment; the cost comes out of ``info["cost"]``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, float(info["cost"]), terminated, truncated, info
