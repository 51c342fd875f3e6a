"""Reference speed auto-regulation, eqs. (42)-(44) (paper, Section 5.7)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.errors import ConfigurationError

__all__ = ["repeated_violation", "update_speed_factor"]


def repeated_violation(phi: NDArray[np.float64], phi_prev: NDArray[np.float64], counted: NDArray[np.bool_]) -> bool:
    """The condition of eq. (42): some counted row is positive now and at the previous sample."""
    return bool(np.any(counted & (phi > 0.0) & (phi_prev > 0.0)))


def update_speed_factor(f_ar: float, u_ar: float, sample_time: float, tau_ar: float) -> float:
    """One step of the saturated integrator of eq. (43): ``f += (Ts / tau_AR) u_AR``, clipped to [0, 1]."""
    if not tau_ar > 0:
        raise ConfigurationError("tau_ar", f"must be > 0, got {tau_ar}")
    return min(1.0, max(0.0, f_ar + (sample_time / tau_ar) * u_ar))
