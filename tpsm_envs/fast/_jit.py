"""The one Numba decorator of the fast path's kernels."""

from __future__ import annotations

from numba import njit

__all__ = ["kernel"]

#: ``njit`` with the on-disk cache, NumPy's floating-point error model (a division
#: by zero gives inf or nan, as in the reference, instead of raising; it also spares
#: every division a zero test), no bounds checks, and no reference counting: the
#: kernels never allocate (every buffer comes from the engine, see
#: :mod:`tpsm_envs.fast.layout`), so Numba's runtime (NRT) has nothing to manage,
#: and without it passing arrays and array views between functions costs no atomic
#: reference-count updates. No ``fastmath``: it would change rounding and NaN
#: semantics, and the kernels must reproduce the NumPy reference to round-off.
kernel = njit(cache=True, error_model="numpy", boundscheck=False, _nrt=False)
