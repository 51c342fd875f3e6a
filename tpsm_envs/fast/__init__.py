"""The compiled fast path: the supervisor tick plus plant in Numba.

The NumPy reference (:mod:`tpsm_envs.supervisor`, :class:`tpsm_envs.engine.ReferenceEngine`)
is the specification; this package reproduces it to round-off (tests/test_fast.py)
at microseconds per tick.

* :class:`FastEngine`: the :class:`~tpsm_envs.engine.Engine` of one system;
* :class:`BatchEngine`: B independent copies per call, for vector environments;
* :func:`supports`: whether a scenario is one the kernels implement;
* :func:`cache_info`, :func:`clear_cache`: the on-disk cache of the compiled kernels
  (also ``tpsm cache [--clear]``).

Importing this package does not import Numba; the first engine run does, and
compiles the kernels once (cached on disk afterwards, with a log message while
it compiles).
"""

from tpsm_envs.fast.engine import (
    COMPILE_MESSAGE,
    REASONS,
    BatchEngine,
    BatchSummary,
    FastEngine,
    cache_info,
    clear_cache,
)
from tpsm_envs.fast.pack import supports

__all__ = [
    "COMPILE_MESSAGE",
    "REASONS",
    "BatchEngine",
    "BatchSummary",
    "FastEngine",
    "cache_info",
    "clear_cache",
    "supports",
]
