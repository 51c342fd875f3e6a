"""Reference speed auto-regulation, eqs. (42)-(44) (paper, Section 5.7)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.errors import ConfigurationError

__all__ = ["repeated_violation", "update_speed_factor"]


def repeated_violation(
    phi: NDArray[np.float64],
    phi_prev: NDArray[np.float64],
    inequality: NDArray[np.bool_],
    equality: NDArray[np.bool_] | None = None,
    band: float = np.inf,
) -> bool:
    """The condition of eq. (42): some row is violated now and at the previous sample.

    An inequality row is violated when ``phi > 0`` (eq. 42 as written). An
    equality row (only those in ``equality``) is violated when ``|phi|`` is
    beyond the chattering band: a two-sided sliding regime keeps ``|phi| <=
    T_s u_1+`` (eq. 41), so leaving the band on two samples in a row means
    ``u_1+`` is too small for the current speed, the same diagnosis eq. (42)
    makes for inequalities. (``phi > 0`` is no test for an equality: a
    chattering equality is positive every other sample; NOTES, Detail 2.)

    Args:
        phi, phi_prev: Level-1 rows now and at the previous tick, shape (m,).
        inequality: Inequality rows counted, shape (m,).
        equality: Equality rows counted, shape (m,), or None.
        band: The band ``|phi|`` must leave for an equality to count.
    """
    if bool(np.any(inequality & (phi > 0.0) & (phi_prev > 0.0))):
        return True
    if equality is None:
        return False
    return bool(np.any(equality & (np.abs(phi) > band) & (np.abs(phi_prev) > band)))


def update_speed_factor(f_ar: float, violated: bool, ceiling: float, sample_time: float, tau_ar: float) -> float:
    """One step of the saturated integrator of eqs. (43)-(44), under a commanded ceiling.

    ``f`` moves by ``Ts / tau_AR`` per sample: down while eq. (42) reports a
    repeated violation (``u_AR = -1``), otherwise towards ``ceiling`` (up,
    ``u_AR = +1``, or down if the ceiling was lowered), never past it, and
    always inside [0, 1]. With ``ceiling = 1`` this is eq. (43) exactly. A
    commanded speed thus changes ``sdot`` at the integrator's rate
    ``sdot_max / tau_AR`` at most, never in a jump: a jump would put an impulse
    of ``v_ref'(s) * delta_sdot / Ts`` into the discrete ``vddot_ref`` of the
    Appendix.

    Args:
        f_ar: Current speed factor, in [0, 1].
        violated: Eq. (42) fired at this sample.
        ceiling: Commanded speed factor, in [0, 1].
        sample_time: ``T_s`` [s].
        tau_ar: ``tau_AR`` [s].

    Returns:
        The new speed factor.
    """
    if not tau_ar > 0:
        raise ConfigurationError("tau_ar", f"must be > 0, got {tau_ar}")
    step = sample_time / tau_ar
    if violated:
        return max(0.0, f_ar - step)
    if f_ar < ceiling:
        return min(ceiling, f_ar + step)
    return max(ceiling, f_ar - step)
