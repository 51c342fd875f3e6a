"""Choosing an engine: the compiled fast path when it exists, else the reference."""

from __future__ import annotations

from tpsm_envs.engine import Engine, ReferenceEngine
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios.base import Scenario

__all__ = ["BACKENDS", "make_engine"]

BACKENDS = ("auto", "fast", "reference")


def make_engine(scenario: Scenario, backend: str = "auto") -> Engine:
    """An engine for the scenario.

    Args:
        scenario: The built scenario.
        backend: ``"reference"`` (NumPy, the specification), ``"fast"``
            (compiled; an error if unavailable) or ``"auto"`` (fast when
            available for this scenario, else reference).

    Raises:
        ConfigurationError: Unknown backend, or ``"fast"`` asked where none exists.
    """
    if backend not in BACKENDS:
        raise ConfigurationError("backend", f"must be one of {BACKENDS}, got {backend!r}")
    if backend == "reference":
        return ReferenceEngine(scenario)
    try:
        from tpsm_envs.fast import FastEngine, supports
    except ImportError:
        compiled = False
    else:
        compiled = supports(scenario)
    if compiled:
        return FastEngine(scenario)
    if backend == "fast":
        raise ConfigurationError("backend", f"no compiled engine is available for scenario {scenario.name!r}")
    return ReferenceEngine(scenario)
