"""Bounded disturbances ``d_c`` of the plant, eq. (5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import is_number, real_array, shown
from tpsm_envs.errors import ConfigurationError

__all__ = ["SinusoidalDisturbance"]


@dataclass(frozen=True)
class SinusoidalDisturbance:
    """``d_c,j(t) = amplitude_j * sin(2 pi frequency_j t + phase_j)``.

    A bounded, smooth joint-acceleration disturbance (``|d_c,j| <= amplitude_j``),
    the kind that eq. (20) asks ``u_1+`` to dominate.

    Attributes:
        amplitude: Shape (n,), [rad/s^2].
        frequency: Shape (n,), [Hz].
        phase: Shape (n,), [rad].
    """

    amplitude: tuple[float, ...]
    frequency: tuple[float, ...]
    phase: tuple[float, ...]

    def __post_init__(self) -> None:
        first = real_array(self.amplitude)
        if first is None or first.ndim != 1 or first.size == 0:
            raise ConfigurationError(
                "disturbance.amplitude", f"must be a sequence of numbers, one per joint, got {shown(self.amplitude)}"
            )
        n = first.size
        for name in ("amplitude", "frequency", "phase"):
            arr = real_array(getattr(self, name))
            if arr is None or arr.ndim != 1 or arr.size != n or not np.all(np.isfinite(arr)):
                raise ConfigurationError(
                    f"disturbance.{name}", f"must be {n} finite numbers, got {shown(getattr(self, name))}"
                )
            if name != "phase" and np.any(arr < 0):
                raise ConfigurationError(f"disturbance.{name}", "must be >= 0")
            with np.errstate(over="ignore"):
                overflows = name == "frequency" and not np.all(np.isfinite(2 * np.pi * arr))
            if overflows:
                raise ConfigurationError("disturbance.frequency", "is too large (2 pi f overflows)")
            object.__setattr__(self, name, tuple(float(x) for x in arr))

    @classmethod
    def random(
        cls, n: int, amplitude: float, rng: np.random.Generator, max_frequency: float = 2.0
    ) -> SinusoidalDisturbance:
        """Random frequencies in [0.2, max_frequency] Hz and phases, common amplitude [rad/s^2].

        Raises:
            ConfigurationError: naming ``n``, ``disturbance_amplitude`` or
                ``max_frequency`` (a finite number >= 0.2 Hz whose ``2 pi f`` is finite).
        """
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigurationError("n", f"must be an integer >= 1 (the number of joints), got {shown(n)}")
        if not (is_number(amplitude) and np.isfinite(amplitude) and amplitude >= 0):
            raise ConfigurationError("disturbance_amplitude", f"must be finite and >= 0, got {shown(amplitude)}")
        if not (is_number(max_frequency) and np.isfinite(max_frequency) and max_frequency >= 0.2):
            raise ConfigurationError(
                "max_frequency", f"must be a finite number >= 0.2 [Hz], got {shown(max_frequency)}"
            )
        with np.errstate(over="ignore"):  # the draws are <= max_frequency: the check of __post_init__, named here
            overflows = not np.isfinite(2 * np.pi * np.float64(max_frequency))
        if overflows:
            raise ConfigurationError("max_frequency", f"is too large (2 pi f overflows), got {shown(max_frequency)}")
        return cls(
            amplitude=(float(amplitude),) * n,
            frequency=tuple(rng.uniform(0.2, max_frequency, n)),
            phase=tuple(rng.uniform(0.0, 2 * np.pi, n)),
        )

    @property
    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(amplitude, 2 pi frequency, phase)`` as arrays."""
        return np.asarray(self.amplitude), 2 * np.pi * np.asarray(self.frequency), np.asarray(self.phase)

    def __call__(self, t: float, q: ArrayLike | None = None, qdot: ArrayLike | None = None) -> NDArray[np.float64]:
        amp, omega, phase = self.arrays
        return amp * np.sin(omega * t + phase)
