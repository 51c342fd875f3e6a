"""The one Numba decorator of the fast path's kernels."""

from __future__ import annotations

from numba import njit

__all__ = ["kernel"]

#: ``njit`` with the on-disk cache and NumPy's floating-point error model (a
#: division by zero gives inf or nan, as in the reference, instead of raising;
#: it also spares every division a zero test).
kernel = njit(cache=True, error_model="numpy")

#: :data:`kernel`, inlined into its callers at Numba IR level: for the small helpers
#: of the hot path, whose call overhead (argument reference counting) would
#: otherwise cost more than their work.
inline_kernel = njit(cache=True, error_model="numpy", inline="always")
