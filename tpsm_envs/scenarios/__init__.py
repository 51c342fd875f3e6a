"""The paper's two scenarios, buildable by name with keyword overrides.

>>> from tpsm_envs import scenarios
>>> sc = scenarios.make("puma", obstacle_center=(0.0, 0.9, 0.2))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios.base import Scenario, SupervisorParams
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.scenarios.planar_bar import PlanarBarParams, build_planar
from tpsm_envs.scenarios.puma_bar import PumaBarParams, build_puma

__all__ = [
    "SCENARIOS",
    "PlanarBarParams",
    "PumaBarParams",
    "Scenario",
    "SinusoidalDisturbance",
    "SupervisorParams",
    "make",
    "params_for",
]

#: Scenario name -> (parameter class, builder).
SCENARIOS: dict[str, tuple[type[SupervisorParams], Callable[[Any], Scenario]]] = {
    "planar": (PlanarBarParams, build_planar),
    "puma": (PumaBarParams, build_puma),
}


def params_for(name: str, /, literal: bool = False, **overrides: Any) -> SupervisorParams:
    """The validated parameters of a scenario, paper defaults plus overrides.

    Args:
        name: ``"planar"`` (Section 7) or ``"puma"`` (Section 8).
        literal: Start from the Appendix-as-written variant
            (:meth:`SupervisorParams.literal`) instead of the default.
        **overrides: Any field of the scenario's parameter dataclass.

    Raises:
        ConfigurationError: Unknown scenario, unknown parameter or invalid value.
    """
    if name not in SCENARIOS:
        raise ConfigurationError("scenario", f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}")
    if not isinstance(literal, (bool, np.bool_)):
        raise ConfigurationError("literal", f"must be True or False, got {literal!r}")
    cls, _ = SCENARIOS[name]
    import dataclasses

    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ConfigurationError(unknown[0], f"unknown parameter of scenario {name!r}; known: {sorted(known)}")
    return cls.literal(**overrides) if literal else cls(**overrides)


def make(name: str | SupervisorParams, /, literal: bool = False, **overrides: Any) -> Scenario:
    """Build a scenario with its reference supervisor.

    Args:
        name: ``"planar"`` or ``"puma"``, or a parameter dataclass instance.
        literal: Use the Appendix-as-written variant (see :func:`params_for`);
            only with a scenario name (for an instance, build it with
            ``PlanarBarParams.literal(...)`` / ``PumaBarParams.literal(...)``).
        **overrides: Parameter overrides.

    Returns:
        The :class:`Scenario`; its start state is checked against level 1.

    Raises:
        ConfigurationError: Bad name or parameter, or ``literal`` with a
            parameter instance.
        InfeasibleStartError: The start state violates level 1.
    """
    if isinstance(name, SupervisorParams):
        if literal:
            raise ConfigurationError(
                "literal",
                f"applies to a scenario name, not to a {type(name).__name__} instance; "
                f"build the instance with {type(name).__name__}.literal(...) instead",
            )
        if overrides:
            name = name.replace(**overrides)
        params = name
        kind = "planar" if isinstance(params, PlanarBarParams) else "puma"
    else:
        params = params_for(name, literal=literal, **overrides)
        kind = name
    scenario = SCENARIOS[kind][1](params)
    # Section 3.1: the start state must belong to Phi_1.
    scenario.supervisor.initial_state(scenario.q0, scenario.qdot0, check=True, parameter=scenario.start_parameter)
    return scenario
