"""The one Numba decorator of the fast path's kernels."""

from __future__ import annotations

import logging
from typing import Any

from numba import njit

__all__ = ["CACHE_WARNING", "caching", "kernel"]

log = logging.getLogger("tpsm_envs.fast")

#: ``njit`` with the on-disk cache, NumPy's floating-point error model (a division
#: by zero gives inf or nan, as in the reference, instead of raising; it also spares
#: every division a zero test), no bounds checks, and no reference counting: the
#: kernels never allocate (every buffer comes from the engine, see
#: :mod:`tpsm_envs.fast.layout`), so Numba's runtime (NRT) has nothing to manage,
#: and without it passing arrays and array views between functions costs no atomic
#: reference-count updates. No ``fastmath``: it would change rounding and NaN
#: semantics, and the kernels must reproduce the NumPy reference to round-off.
_OPTIONS: dict[str, Any] = {"error_model": "numpy", "boundscheck": False, "_nrt": False}
_cached = njit(cache=True, **_OPTIONS)
_uncached = njit(cache=False, **_OPTIONS)

#: Logged once when Numba finds no writable folder for its cache.
CACHE_WARNING = (
    "tpsm fast path: no writable folder for Numba's cache (neither the package's folder nor "
    "Numba's user cache folder can be written), so the kernels are compiled in every process "
    "(about 2 min); set NUMBA_CACHE_DIR to a writable folder to cache them"
)
_caching = True


def caching() -> bool:
    """Whether the kernels are cached on disk (False after :data:`CACHE_WARNING`)."""
    return _caching


def kernel(fn):
    """Compile ``fn`` with :data:`_OPTIONS`, cached on disk where Numba can write its cache.

    On a read-only install with a read-only home folder Numba has nowhere to put the
    cache and refuses ``cache=True`` (``RuntimeError: cannot cache function ...``);
    the kernel is then compiled without the cache, and :data:`CACHE_WARNING` logged once.
    """
    global _caching
    try:
        return _cached(fn)
    except RuntimeError as err:
        if "cannot cache" not in str(err):
            raise
        if _caching:
            _caching = False
            log.warning("%s (%s)", CACHE_WARNING, err)
        return _uncached(fn)
