"""Baselines for the bar-carrying environments: the paper's controller, evaluation, SB3 training.

* :mod:`baselines.policies`: :class:`AnalyticPolicy` (the paper's controller),
  :class:`RandomPolicy`, and :func:`load_policy` (``"analytic"`` | ``"random"``
  | ``PATH.zip``), all with stable-baselines3's ``predict``.
* :mod:`baselines.evaluate`: :func:`evaluate_policy` for any policy and the
  ``tpsm-eval`` command.
* :mod:`baselines.train`: the ``tpsm-train`` command (PPO, SAC, TD3; YAML
  hyper-parameters in ``configs/``).
* :mod:`baselines.benchmark`: the driver that produced ``docs/results.md``.
"""

from __future__ import annotations

from baselines.common import ENV_IDS, BaselinesError, make_env, resolve_env_id
from baselines.policies import AnalyticPolicy, Policy, RandomPolicy, SB3Policy, load_policy

__all__ = [
    "ENV_IDS",
    "AnalyticPolicy",
    "BaselinesError",
    "Policy",
    "RandomPolicy",
    "SB3Policy",
    "load_policy",
    "make_env",
    "resolve_env_id",
]
