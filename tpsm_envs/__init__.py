"""tpsm-envs: the task-priority sliding-mode coordination supervisor as safe-RL environments.

Implements Gracia, Sala and Garelli, "Robot Coordination Using Task-Priority and
Sliding-Mode Techniques": a robot-agnostic supervisor (:mod:`tpsm_envs.supervisor`),
robot models (:mod:`tpsm_envs.kinematics`), the paper's two scenarios
(:mod:`tpsm_envs.scenarios`), and Gymnasium / PettingZoo environments in which
the supervisor is a safety shield.

Heavy modules are imported lazily, so ``import tpsm_envs`` stays cheap; it
registers the Gymnasium environments (``tpsm_envs/PlanarBarCarry-v0``,
``tpsm_envs/PumaBarCarry-v0``; see :mod:`tpsm_envs.envs`).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = [
    "Trajectory",
    "__version__",
    "envs",
    "errors",
    "kinematics",
    "make_engine",
    "scenarios",
    "simulate",
    "supervisor",
]

_LAZY = {
    "simulate": ("tpsm_envs.sim", "simulate"),
    "Trajectory": ("tpsm_envs.sim", "Trajectory"),
    "make_engine": ("tpsm_envs.backends", "make_engine"),
    "scenarios": ("tpsm_envs.scenarios", None),
    "errors": ("tpsm_envs.errors", None),
    "supervisor": ("tpsm_envs.supervisor", None),
    "kinematics": ("tpsm_envs.kinematics", None),
}

# Registers the environments with Gymnasium (string entry points: nothing heavy is imported).
from tpsm_envs import envs  # noqa: E402

if TYPE_CHECKING:  # pragma: no cover
    from tpsm_envs import errors, kinematics, scenarios, supervisor
    from tpsm_envs.backends import make_engine
    from tpsm_envs.sim import Trajectory, simulate


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        mod = import_module(module)
        value = mod if attr is None else getattr(mod, attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'tpsm_envs' has no attribute {name!r}")
