"""Pseudoinverses and the recursive task-priority solve (paper, Section 4.1).

The paper's Appendix uses the damped (regularised) pseudoinverse of eq. (14) for
the solutions and the exact Moore-Penrose pseudoinverse for the null-space
projectors of eq. (13). The exact pseudoinverse needs a rank tolerance (NOTES,
"Detail 1": with numpy's default tolerance a round-off singular value of A_2 N_1
was inverted and the rigid-body constraint broke): :func:`pinv` treats singular
values at or below ``rtol * s_max`` as zero, :func:`priority_solve` those at or
below ``rtol * |A_i|_F`` of the level's own matrix, so that a level whose
projected matrix is all round-off counts as rank 0.

One SVD per level gives both the damped solution and the projector.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["DEFAULT_RTOL", "PrioritySolution", "damped_pinv", "pinv", "priority_solve"]

#: Default relative rank tolerance of the exact pseudoinverse (NOTES, Detail 1).
DEFAULT_RTOL = 1e-8


def _check_rtol(rtol: float) -> None:
    """A rank tolerance is a real number >= 0 (NaN, which compares false, is refused too).

    Plain isinstance, not ``tpsm_envs._checks.is_number`` (~7 us a call, 30x this):
    priority_solve runs it on every reference tick."""
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float, np.integer, np.floating)) or not rtol >= 0:
        raise ValueError(f"rtol must be a number >= 0, got {rtol!r}")


def _check_matrix(h: ArrayLike, name: str = "H") -> NDArray[np.float64]:
    h = np.asarray(h, dtype=float)
    if h.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {h.shape}")
    return h


def pinv(h: ArrayLike, rtol: float = DEFAULT_RTOL) -> NDArray[np.float64]:
    """Moore-Penrose pseudoinverse with a relative rank tolerance.

    Args:
        h: Matrix, shape (m, n).
        rtol: Singular values ``<= rtol * max(singular values)`` are treated as zero.

    Returns:
        ``H^dagger``, shape (n, m).
    """
    h = _check_matrix(h)
    _check_rtol(rtol)
    if h.size == 0:
        return np.zeros((h.shape[1], h.shape[0]))
    u, s, vt = np.linalg.svd(h, full_matrices=False)
    keep = s > rtol * s[0] if s[0] > 0 else np.zeros_like(s, dtype=bool)
    inv = np.zeros_like(s)
    inv[keep] = 1.0 / s[keep]
    return (vt.T * inv) @ u.T


def damped_pinv(h: ArrayLike, damping: float) -> NDArray[np.float64]:
    """Damped least-squares pseudoinverse, eq. (14).

    ``H^# = H^T (H H^T + lambda^2 I)^-1 = (H^T H + lambda^2 I)^-1 H^T``; the
    smaller of the two systems is solved, as the paper recommends.

    Args:
        h: Matrix, shape (m, n).
        damping: The damping factor lambda >= 0; lambda = 0 gives the
            Moore-Penrose pseudoinverse at any rank (singular values up to
            ``max(m, n) eps`` of the largest count as zero, as in NumPy's).

    Returns:
        ``H^#``, shape (n, m).
    """
    h = _check_matrix(h)
    if not damping >= 0:
        raise ValueError(f"damping must be >= 0, got {damping}")
    m, n = h.shape
    if h.size == 0:
        return np.zeros((n, m))
    if damping == 0:  # the formula's system would be singular for a rank-deficient H
        return pinv(h, rtol=max(m, n) * np.finfo(float).eps)
    lam2 = damping * damping
    if m <= n:
        return h.T @ np.linalg.solve(h @ h.T + lam2 * np.eye(m), np.eye(m))
    return cast("NDArray[np.float64]", np.linalg.solve(h.T @ h + lam2 * np.eye(n), h.T))


@dataclass(frozen=True)
class PrioritySolution:
    """Result of :func:`priority_solve`.

    Attributes:
        x: The solution of the last level, ``qddot_c,M``, shape (n,).
        partial: Solution after each level, ``qddot_c,i``, shape (M, n).
        projector: Null-space projector of all levels, ``N_M``, shape (n, n).
        ranks: Numerical rank of ``A_i N_{i-1}`` per level, shape (M,).
        residuals: ``A_i x - b_i`` of the final solution, one array per level.
    """

    x: NDArray[np.float64]
    partial: NDArray[np.float64]
    projector: NDArray[np.float64]
    ranks: NDArray[np.int64]
    residuals: tuple[NDArray[np.float64], ...]


def priority_solve(
    levels: Sequence[tuple[ArrayLike, ArrayLike]],
    damping: float | Sequence[float] | NDArray[np.float64] = 0.0,
    rtol: float = DEFAULT_RTOL,
) -> PrioritySolution:
    """Hierarchical least squares, eq. (13), with the damped solution of eq. (14).

    ``x_i = x_{i-1} + (A_i N_{i-1})^# (b_i - A_i x_{i-1})`` and
    ``N_i = N_{i-1} (I - (A_i N_{i-1})^dagger (A_i N_{i-1}))``, starting from
    ``x_0 = 0``, ``N_0 = I``. Level i is solved only in the null space of the
    levels above it, so it never disturbs them (up to the damping).

    Args:
        levels: ``(A_i, b_i)`` from highest to lowest priority; ``A_i`` has shape
            (m_i, n) (m_i may be 0) and ``b_i`` shape (m_i,).
        damping: lambda of eq. (14), one value for all levels or one per level.
        rtol: Relative rank tolerance: singular values of ``A_i N_{i-1}`` at or
            below ``rtol * |A_i|_F`` count as zero, in ``N_i`` and in the solution.

    Returns:
        The :class:`PrioritySolution`.
    """
    if len(levels) == 0:
        raise ValueError("priority_solve needs at least one level")
    _check_rtol(rtol)
    first = np.asarray(levels[0][0])
    if first.ndim != 2:
        raise ValueError(f"level 1: A must be a matrix (m, n), got shape {first.shape}")
    n = first.shape[1]
    lams = np.asarray(damping, dtype=float)
    if lams.ndim > 1 or lams.size not in (1, len(levels)):
        raise ValueError(f"damping: give one value or one per level ({len(levels)}), got {damping}")
    lams = np.broadcast_to(lams.ravel(), (len(levels),))
    if np.any(~(lams >= 0)):
        raise ValueError(f"damping must be >= 0, got {damping}")
    x = np.zeros(n)
    proj = np.eye(n)
    partial = np.empty((len(levels), n))
    ranks = np.zeros(len(levels), dtype=np.int64)
    for i, (a, b) in enumerate(levels):
        a = _check_matrix(a, f"A_{i + 1}")
        b = np.asarray(b, dtype=float)
        if a.shape[1] != n or b.shape != (a.shape[0],):
            raise ValueError(f"level {i + 1}: A has shape {a.shape}, b has shape {b.shape}; need (m, {n}) and (m,)")
        if a.shape[0] > 0:
            m = a @ proj
            u, s, vt = np.linalg.svd(m, full_matrices=False)
            # The tolerance is relative to A_i itself, not to A_i N_{i-1}: when
            # N_{i-1} leaves nothing of A_i, every singular value of the product
            # is round-off (~1e-16 |A_i|), and measured against the largest of
            # them they would all count as rank. Those directions are outside
            # the null space of the levels above, so they get no gain either
            # (with lambda = 0 their gain 1/s would reach 1e16).
            keep = s > rtol * float(np.sqrt(np.sum(a * a)))
            lam2 = lams[i] * lams[i]
            gain = np.zeros_like(s)
            gain[keep] = s[keep] / (s[keep] * s[keep] + lam2)
            x = x + vt.T @ (gain * (u.T @ (b - a @ x)))
            ranks[i] = int(keep.sum())
            vr = vt[keep]
            proj = proj - proj @ vr.T @ vr
        partial[i] = x
    residuals = tuple(np.asarray(a, dtype=float) @ x - np.asarray(b, dtype=float) for a, b in levels)
    return PrioritySolution(x, partial, proj, ranks, residuals)
