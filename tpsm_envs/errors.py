"""Exceptions raised by tpsm-envs.

Every error the package raises on purpose derives from :class:`TpsmError`. Errors
about user input also derive from :class:`ValueError`, so code written against
the Python conventions (``except ValueError``) keeps working.
"""

from __future__ import annotations

__all__ = [
    "ActionError",
    "ConfigurationError",
    "InfeasibleStartError",
    "TpsmError",
]


class TpsmError(Exception):
    """Base class of every error raised on purpose by tpsm-envs."""


class ConfigurationError(TpsmError, ValueError):
    """A parameter is invalid.

    Attributes:
        parameter: Name of the offending parameter (as the user spells it).
        message: What is wrong with it (the error's text after ``"parameter: "``).
    """

    def __init__(self, parameter: str | ConfigurationError, message: str | None = None) -> None:
        if message is None and isinstance(parameter, type(self)):
            # A copy of an error, as Gymnasium's AsyncVectorEnv re-raises a worker's
            # error in the main process: ``type(error)(error)``.
            self.__dict__.update(parameter.__dict__)
            if "__notes__" in self.__dict__:  # a list of its own, as add_note would append to it
                self.__dict__["__notes__"] = list(self.__dict__["__notes__"])
            super().__init__(*parameter.args)
            return
        if message is None:
            cls = type(self).__name__
            raise TypeError(f"{cls}(parameter, message) needs a message, or one {cls} to copy")
        self.parameter = parameter
        self.message = message
        super().__init__(f"{parameter}: {message}")

    def __reduce__(self):
        # Rebuilt from both arguments (and with its attributes and notes), so that the
        # error crosses a process boundary (a multiprocessing pool's worker) instead of
        # failing to unpickle there.
        return type(self), (self.parameter, self.message), self.__dict__


class InfeasibleStartError(ConfigurationError):
    """The start state violates a mandatory (level-1) constraint.

    The method assumes the start state lies in the feasible set Phi_1
    (paper, Section 3.1, after eq. 11).
    """


class ActionError(TpsmError, ValueError):
    """An action passed to an environment is malformed (shape, dtype, NaN, inf)."""
