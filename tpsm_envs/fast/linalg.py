"""Small-matrix linear algebra of the compiled tick: the priority solve of eq. (13).

Numba's ``np.linalg`` needs SciPy's LAPACK; these kernels need nothing but
Numba, and they exploit what the supervisor's matrices are: a few rows, at
most 12 columns, and levels whose ``A_i`` is the identity.

The reference (:func:`tpsm_envs.supervisor.linalg.priority_solve`) keeps the
null-space projector ``N_i`` (n, n) and takes one SVD of ``A_i N_{i-1}`` per
level. Here the null space is kept as an orthonormal basis ``Z_i`` (n, r_i),
``N_i = Z_i Z_i^T``, and a level is solved through the smaller
``C_i = A_i Z_{i-1}`` (m_i, r_{i-1}): its singular values are those of
``A_i N_{i-1}`` (``Z`` has orthonormal columns; the reference's extra
round-off singular values lie below its tolerance) and its right singular
vectors ``W`` give those of ``A_i N_{i-1}`` as ``Z W``. So the level's damped
solution and projector are the reference's, up to round-off:

* kept singular values are those ``> rtol * |A_i|_F`` (the reference's rank
  tolerance, relative to ``A_i`` itself);
* ``x_i = x_{i-1} + Z W diag(g) U^T (b_i - A_i x_{i-1})``, gain
  ``g = s / (s^2 + lambda^2)`` on the kept singular values and 0 elsewhere
  (eq. 14);
* ``Z_i = Z_{i-1} W_perp``, ``W_perp`` an orthonormal basis of the complement
  of the kept right singular vectors.

A level whose ``A_i`` is the identity (level 3, eq. 40, and the brake) needs
no decomposition: ``C = Z`` has every singular value 1, so eq. (14) is
``x_i = x_{i-1} + N (b_i - x_{i-1}) / (1 + lambda^2)`` with ``N = Z Z^T``.

A general level takes one of two routes. Usually a Householder LQ
factorisation with row pivoting, ``P C = L Q`` (of ``C^T`` when C has more
rows than columns), certifies by its last pivot that every singular value is
kept (``sigma_min >= 3 |L_pp| / sqrt(4^p + 6p - 1)``); the damped solution
is then a damped least-squares problem in L, solved by Givens rotations, and
the null space is spanned by the last rows of Q: cheap, and row-oriented
(the matrices are row-major). A wide level (rows <= columns) whose trailing
pivots are round-off (``|L_22|_F <= 1e-12 |A_i|_F``, its rows dependent on those
above, while the leading ones pass the bound) is taken by the same LQ at that
lower rank: the kept subspace is the SVD's up to round-off. A one-row level is
a normalisation and one reflector, in closed form. While every level so far took this route, the
null space is not formed at all: it is kept as the chain of the levels'
Householder reflectors (``Z = Q^T[:, off:]``), and ``C_i = A_i Z``,
``x += Z y`` and level 3's ``N (b - x)`` are a few reflections of n-vectors; a last
identity level (level 3, the brake) is added in the backward pass of the level above
it, as ``N b`` (``N x`` is round-off: every step lies in the chain's row space).
Otherwise the level takes the SVD, by the
one-sided Jacobi (Hestenes) method on whichever of ``C`` and ``C^T`` has
fewer columns, which computes small singular values to high relative
accuracy, as the rank tolerance needs (NOTES, "Detail 1"). Either way every
rank decision is the reference's.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from tpsm_envs.fast._jit import kernel

__all__ = [
    "SolveWork",
    "damped_triangular",
    "general_level",
    "identity_level",
    "jacobi_rows",
    "lq_pivoted",
    "priority_solve",
    "solve_stacked",
    "solve_views",
]

#: Machine epsilon of float64.
_EPS = 2.220446049250313e-16
#: Sweeps after which the Jacobi iteration stops (it converges in 4-8).
_MAX_SWEEPS = 40
#: Safety factor on the pivoted-LQ bound of the certification.
_LQ_MARGIN = 2.0

#: Workspace of the priority solve, views of one flat buffer
#: (:func:`~tpsm_envs.fast.layout.solve_work_size`), for levels of at most P rows on n
#: joints: ``g`` (n, P), the level's C (or C^T) and its factors; ``v e t`` (n, n);
#: vectors ``res rdiag beta rhs u y sv`` (P,), the pivots ``perm`` (P,) int64, the
#: null-space basis ``z`` (n, n), and the null space's Householder chain (see
#: :func:`priority_solve`): reflector j in ``hv[j, j:]`` (n, n), its beta in ``hb[j]`` (n,).
SolveWork = namedtuple("SolveWork", "g v e t res rdiag beta rhs u y sv perm z hv hb")


@kernel
def solve_views(buf, rows, n):
    """The :class:`SolveWork` views of ``buf`` for levels of at most ``rows`` rows on n joints."""
    p = max(rows, n)
    nn = n * n
    mats = buf[: n * p + 3 * nn]
    vecs = buf[n * p + 3 * nn : n * p + 3 * nn + 8 * p]
    return SolveWork(
        mats[: n * p].reshape((n, p)),
        mats[n * p : n * p + nn].reshape((n, n)),
        mats[n * p + nn : n * p + 2 * nn].reshape((n, n)),
        mats[n * p + 2 * nn :].reshape((n, n)),
        vecs[:p],
        vecs[p : 2 * p],
        vecs[2 * p : 3 * p],
        vecs[3 * p : 4 * p],
        vecs[4 * p : 5 * p],
        vecs[5 * p : 6 * p],
        vecs[6 * p : 7 * p],
        vecs[7 * p :].view(np.int64),
        buf[n * p + 3 * nn + 8 * p : n * p + 4 * nn + 8 * p].reshape((n, n)),
        buf[n * p + 4 * nn + 8 * p : n * p + 5 * nn + 8 * p].reshape((n, n)),
        buf[n * p + 5 * nn + 8 * p : n * p + 5 * nn + 8 * p + n],
    )


@kernel
def jacobi_rows(g, p, q, v):
    """Orthogonalise the rows of ``g[:p, :q]`` by plane rotations (one-sided Jacobi, Hestenes).

    On return ``g_out = v^T g_in`` has mutually orthogonal rows, so
    ``g_in = v diag(s) U`` with ``s_j = |g_out[j]|`` and ``U[j] = g_out[j] / s_j``:
    an SVD of ``g_in`` (unsorted). The method computes small singular values
    to high relative accuracy.

    Args:
        g: Work matrix, shape (>= p, >= q); overwritten.
        p, q: Rows and columns used.
        v: Output rotation, shape (>= p, >= p); ``v[:p, :p]`` is set.
    """
    for i in range(p):
        for j in range(p):
            v[i, j] = 0.0
        v[i, i] = 1.0
    tol = _EPS * max(q, 1)
    for _ in range(_MAX_SWEEPS):
        rotated = False
        for i in range(p - 1):
            gi = g[i]
            for j in range(i + 1, p):
                gj = g[j]
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for l in range(q):
                    alpha += gi[l] * gi[l]
                    beta += gj[l] * gj[l]
                    gamma += gi[l] * gj[l]
                if gamma == 0.0 or abs(gamma) <= tol * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for l in range(q):
                    a_ = gi[l]
                    b_ = gj[l]
                    gi[l] = c * a_ - s * b_
                    gj[l] = s * a_ + c * b_
                for l in range(p):
                    a_ = v[l, i]
                    b_ = v[l, j]
                    v[l, i] = c * a_ - s * b_
                    v[l, j] = s * a_ + c * b_
        if not rotated:
            break


@kernel
def lq_pivoted(g, p, q, perm, rdiag, beta, norms):
    """Householder LQ with row pivoting of ``g[:p, :q]`` (p <= q): ``P g = L Q``.

    Step j moves the remaining row of largest norm to row j and reflects
    ``v_j = g[j, j:q]`` out of it and the rows below (``H_j = I - beta_j v_j v_j^T``
    applied from the right), so ``Q = H_{p-1} ... H_0``. On return the strict
    lower triangle of ``g[:p, :p]`` holds L's off-diagonal entries, ``rdiag``
    its diagonal (non-increasing in magnitude), ``g[j, j:q]`` the reflector
    ``v_j``, and ``perm[j]`` the original index of row j. The remaining rows'
    norms (``norms``, work of shape (>= p,)) are downdated after each step and
    recomputed where that would lose accuracy (as LAPACK's ``dgeqp3``).
    """
    for i in range(p):
        perm[i] = i
        if p == 1:
            break  # one row: nothing to pivot, its norm is not needed
        acc = 0.0
        for l in range(q):
            acc += g[i, l] * g[i, l]
        norms[i] = acc
    for j in range(p):
        piv = j
        for i in range(j + 1, p):
            if norms[i] > norms[piv]:
                piv = i
        top = norms[piv]
        if piv != j:
            for l in range(q):
                tmp = g[j, l]
                g[j, l] = g[piv, l]
                g[piv, l] = tmp
            tmp_i = perm[j]
            perm[j] = perm[piv]
            perm[piv] = tmp_i
            norms[piv] = norms[j]
        if j == 0 and p > 1:
            acc = top  # the pivot row's norm, exactly: computed above in the same order
        else:
            acc = 0.0  # the pivot row's norm, exactly
            for l in range(j, q):
                acc += g[j, l] * g[j, l]
        nrm = math.sqrt(acc)
        if nrm == 0.0:
            rdiag[j] = 0.0
            beta[j] = 0.0
            continue
        gjj = g[j, j]
        alpha = -nrm if gjj >= 0.0 else nrm
        g[j, j] = gjj - alpha
        bj = 1.0 / (nrm * (nrm + abs(gjj)))  # 2 / |v_j|^2
        beta[j] = bj
        rdiag[j] = alpha
        for i in range(j + 1, p):
            row = g[i]
            _reflect(row, g[j], bj, j, q)
            left = norms[i] - row[j] * row[j]
            if left <= 1e-6 * norms[i]:  # cancellation: recompute
                left = 0.0
                for l in range(j + 1, q):
                    left += row[l] * row[l]
            norms[i] = left


@kernel
def _reflect(y, v, bj, j, q):
    """``y[j:q] <- y[j:q] H``, ``H = I - bj v v^T`` on ``v[j:q]`` (a row times a reflector)."""
    d = 0.0
    for l in range(j, q):
        d += y[l] * v[l]
    f = bj * d
    for l in range(j, q):
        y[l] -= f * v[l]


@kernel
def damped_triangular(t, m, rhs, lam, bot, rbot, u):
    """``u = argmin |T u - rhs|^2 + lambda^2 |u|^2`` for upper-triangular T (m, m).

    The damped least-squares problem of eq. (14) in stable form: a Householder
    QR of ``[T; lambda I]`` (column j's reflector spans row j of T and the
    first j + 1 rows of the lambda block, whose fill stays upper triangular),
    then a back substitution.

    Args:
        t: T in ``t[:m, :m]`` (upper triangle read); overwritten.
        m: Size.
        rhs: Right-hand side, shape (>= m,); overwritten.
        lam: lambda >= 0.
        bot: Work matrix for the lambda block, shape (>= m, >= m).
        rbot: Work vector for its right-hand side, shape (>= m,).
        u: Output, shape (>= m,).
    """
    for i in range(m):
        rbot[i] = 0.0
        for l in range(m):  # (a select, not a zero fill: no memset call)
            bot[i, l] = lam if l == i else 0.0
    for j in range(m):
        tjj = t[j, j]
        acc = tjj * tjj
        for i in range(j + 1):
            acc += bot[i, j] * bot[i, j]
        nrm = math.sqrt(acc)
        if nrm == 0.0:
            continue
        alpha = -nrm if tjj >= 0.0 else nrm
        v0 = tjj - alpha
        bj = 1.0 / (nrm * (nrm + abs(tjj)))  # 2 / |v|^2
        for col in range(j + 1, m):
            d = v0 * t[j, col]
            for i in range(j + 1):
                d += bot[i, j] * bot[i, col]
            f = bj * d
            t[j, col] -= f * v0
            for i in range(j + 1):
                bot[i, col] -= f * bot[i, j]
        d = v0 * rhs[j]
        for i in range(j + 1):
            d += bot[i, j] * rbot[i]
        f = bj * d
        rhs[j] -= f * v0
        for i in range(j + 1):
            rbot[i] -= f * bot[i, j]
        t[j, j] = alpha
    for j in range(m - 1, -1, -1):
        acc = rhs[j]
        for i in range(j + 1, m):
            acc -= t[j, i] * u[i]
        u[j] = acc / t[j, j]


@kernel
def _load_rows(g, a, m, z, r, ident, transpose):
    """``g[:m, :r] = C`` or, with ``transpose``, ``g[:r, :m] = C^T``, for ``C = A_i Z``
    (``A_i = a[:m]``; ``C = A_i`` when Z is the identity, ``ident``)."""
    n = a.shape[1]
    for i in range(m):
        if ident:
            for j in range(r):
                if transpose:
                    g[j, i] = a[i, j]
                else:
                    g[i, j] = a[i, j]
            continue
        row = g[i]
        if not transpose:
            for j in range(r):
                row[j] = 0.0
            for l in range(n):
                ail = a[i, l]
                if ail != 0.0:  # A_i is often sparse (a robot's rows)
                    for j in range(r):
                        row[j] += ail * z[l, j]
            continue
        for j in range(r):
            acc = 0.0
            for l in range(n):
                acc += a[i, l] * z[l, j]
            g[j, i] = acc


@kernel
def _identity(z, n):
    for i in range(n):
        for j in range(n):
            z[i, j] = 0.0
        z[i, i] = 1.0


@kernel
def _add_basis_times(x, z, r, y, ident):
    """``x += Z y`` (``x += y`` when Z is the identity)."""
    n = x.shape[0]
    if ident:
        for i in range(n):
            x[i] += y[i]
        return
    for i in range(n):
        acc = 0.0
        for l in range(r):
            acc += z[i, l] * y[l]
        x[i] += acc


#: :func:`_pivot_bound` of p = 0 .. 15.
_PIVOT_BOUNDS = tuple(math.sqrt(4.0**p + 6.0 * p - 1.0) / 3.0 for p in range(16))


@kernel
def _pivot_bound(p):
    """``sqrt(4^p + 6p - 1) / 3``: how far a pivoted LQ's last pivot may exceed sigma_min."""
    if p < len(_PIVOT_BOUNDS):
        return _PIVOT_BOUNDS[p]
    return math.sqrt(4.0**p + 6.0 * p - 1.0) / 3.0


@kernel
def _damped_y(res, m, r, lam, ws, fused, tail, gain):
    """Eq. (14) for ``C = A_i Z`` (m, r) of full rank p = min(m, r), after its LQ: the step
    ``y`` (r,) in the basis Z, into ``ws.y`` (the caller adds ``Z y`` to x).

    With ``fused`` (m < r), ``y = Q^T [u; gain tail[p:r]]``: the step of a last identity level
    below, ``gain N b`` with ``tail = Z^T`` its b reflected by this level's Q, is added on
    the way (:func:`priority_solve`).

    m <= r (``P C = L Q``): ``C = P^T L Q``, so ``y = Q^T [u; 0]`` with
    ``u = argmin |L u - P res|^2 + lambda^2 |u|^2``; L is lower triangular,
    and reversing rows and columns makes it upper.
    m > r (``P C^T = L Q``): ``C = Q^T L^T P``, so ``y = P^T u`` with
    ``u = argmin |L^T u - (Q res)[:r]|^2 + lambda^2 |u|^2``.
    """
    g, perm, rdiag, t, rhs, u, y = ws.g, ws.perm, ws.rdiag, ws.t, ws.rhs, ws.u, ws.y
    wide = m <= r
    p = m if wide else r
    if wide:
        for i in range(p):
            for l in range(i, p):
                a_ = p - 1 - i
                b_ = p - 1 - l
                t[i, l] = rdiag[a_] if a_ == b_ else g[a_, b_]
            rhs[i] = res[perm[p - 1 - i]]
    else:
        for j in range(p):
            _reflect(res, g[j], ws.beta[j], j, m)
        for i in range(p):
            for l in range(i, p):
                t[i, l] = rdiag[i] if i == l else g[l, i]
            rhs[i] = res[i]
    damped_triangular(t, p, rhs, lam, ws.v, ws.sv, u)
    if wide:
        if fused:
            for l in range(p, r):
                y[l] = gain * tail[l]
        else:
            for l in range(p, r):
                y[l] = 0.0
        for i in range(p):
            y[i] = u[p - 1 - i]
        for j in range(p - 1, -1, -1):
            _reflect(y, g[j], ws.beta[j], j, r)
    else:
        for i in range(p):
            y[perm[i]] = u[i]


@kernel
def _damped_step(res, m, r, z, ident, lam, x, ws):
    """:func:`_damped_y`, then ``x += Z y``."""
    _damped_y(res, m, r, lam, ws, False, ws.y, 0.0)
    _add_basis_times(x, z, r, ws.y, ident)


@kernel
def _null_basis(k, r, z, ident, ws):
    """``Z <- Z Q[k:r]^T`` (n, r - k): the null space left by the k reflected rows of an LQ.

    After ``P g = L Q`` of k rows of length r (reflectors in ``ws.g``), the
    rows ``Q[k:r]`` span the orthogonal complement of those k rows. They are
    ``e_c^T H_{k-1} ... H_0`` (c = k .. r-1), built in ``ws.e``.
    """
    g, beta, et = ws.g, ws.beta, ws.e
    n = z.shape[0]
    for c in range(r - k):
        row = et[c]
        for l in range(r):
            row[l] = 0.0
        row[k + c] = 1.0
        for j in range(k - 1, -1, -1):
            _reflect(row, g[j], beta[j], j, r)
    if ident:
        for i in range(n):
            for c in range(r - k):
                z[i, c] = et[c, i]
        return
    tmp = ws.y
    for i in range(n):
        zi = z[i]
        for c in range(r - k):
            acc = 0.0
            for l in range(r):
                acc += zi[l] * et[c, l]
            tmp[c] = acc
        for c in range(r - k):
            zi[c] = tmp[c]


@kernel
def _count_above(sv, p, thresh):
    """How many of ``sv[:p]`` exceed ``thresh`` (the numerical rank)."""
    count = 0
    for j in range(p):
        if sv[j] > thresh:
            count += 1
    return count


@kernel
def _level_svd(a, res, m, r, z, ident, lam, thresh, x, ws, basis):
    """The level by the one-sided Jacobi SVD of ``C`` (the reference's computation)."""
    g, v, sv, dz = ws.g, ws.v, ws.sv, ws.u
    lam2 = lam * lam
    for j in range(r):
        dz[j] = 0.0
    rows = m <= r  # the SVD of C from its rows, else of C^T
    p = min(m, r)
    q = r if rows else m
    _load_rows(g, a, m, z, r, ident, not rows)
    jacobi_rows(g, p, q, v)
    for j in range(p):
        acc = 0.0
        for l in range(q):
            acc += g[j, l] * g[j, l]
        sv[j] = math.sqrt(acc)
    for j in range(p):
        if not sv[j] > thresh:
            continue  # not kept: no gain
        den = sv[j] * sv[j] + lam2
        if rows:
            # C = V S W^T: row j of g is s_j w_j, u_j = v[:, j].
            acc = 0.0
            for i in range(m):
                acc += v[i, j] * res[i]
            coef = acc / den
            for l in range(r):
                dz[l] += coef * g[j, l]
        else:
            # C^T = V S U^T: row j of g is s_j u_j, w_j = v[:, j].
            acc = 0.0
            for i in range(m):
                acc += g[j, i] * res[i]
            coef = acc / den
            for l in range(r):
                dz[l] += coef * v[l, j]
    _add_basis_times(x, z, r, dz, ident)
    rank = _count_above(sv, p, thresh)
    if not basis or rank == 0:
        return rank, r
    if rank == r:
        return rank, 0
    if rows:
        # The kept w_j as rows of an LQ; its last rows of Q span their complement.
        col = 0
        for j in range(p):
            if sv[j] > thresh:
                for l in range(r):
                    g[col, l] = g[j, l] / sv[j]
                col += 1
        lq_pivoted(g, rank, r, ws.perm, ws.rdiag, ws.beta, ws.y)
        _null_basis(rank, r, z, ident, ws)
    else:
        # Every right singular vector is in V: the complement is the columns not kept.
        if ident:
            _identity(z, z.shape[0])
        tmp = ws.y
        for i in range(z.shape[0]):
            col = 0
            for j in range(r):
                if not sv[j] > thresh:
                    acc = 0.0
                    for l in range(r):
                        acc += z[i, l] * v[l, j]
                    tmp[col] = acc
                    col += 1
            for j in range(r - rank):
                z[i, j] = tmp[j]
    return rank, r - rank


@kernel
def _residual(a, b, m, n, x, res):
    """``res = b - A x`` for the first ``m`` rows; returns ``|A|_F`` (the rank tolerance's scale)."""
    return math.sqrt(_residual_sq(a, b, m, n, x, res))


@kernel
def _residual_sq(a, b, m, n, x, res):
    """:func:`_residual`, returning ``|A|_F^2``."""
    fro2 = 0.0
    for i in range(m):
        acc = 0.0
        for l in range(n):
            fro2 += a[i, l] * a[i, l]
            acc += a[i, l] * x[l]
        res[i] = b[i] - acc
    return fro2


@kernel
def general_level(a, b, m, z, r, ident, lam, rtol, x, ws, basis, use_lq):
    """One level of eq. (13), ``A_i = a[:m]`` (m > 0 rows), in the null-space basis above.

    Args:
        a: ``A_i`` in its first m rows, shape (>= m, n); b: ``b_i``, shape (>= m,).
        m: Rows of the level.
        z: Orthonormal basis of the null space of the levels above, shape
            (n, >= r); replaced by the basis below this level when ``basis``.
        r: Its dimension.
        ident: ``z`` is the identity (no level above had rank); not read then.
        lam: Damping lambda of eq. (14).
        rtol: Rank tolerance: kept singular values exceed ``rtol * |A_i|_F``.
        x: Solution so far, shape (n,); updated in place.
        ws: :class:`SolveWork`.
        basis: Update ``z`` (not needed after the last level).
        use_lq: Allow the certified LQ route (False: always the SVD, for tests).

    Returns:
        ``(rank, r_new)``: numerical rank of ``A_i N_{i-1}`` and the new
        null-space dimension.
    """
    n = x.shape[0]
    if r == 0:
        return 0, 0
    res = ws.res
    thresh = rtol * _residual(a, b, m, n, x, res)
    if use_lq:
        wide = m <= r
        p = m if wide else r
        _load_rows(ws.g, a, m, z, r, ident, not wide)
        lq_pivoted(ws.g, p, r if wide else m, ws.perm, ws.rdiag, ws.beta, ws.sv)
        if abs(ws.rdiag[p - 1]) > _LQ_MARGIN * _pivot_bound(p) * thresh:  # |L_jj| is non-increasing
            _damped_step(res, m, r, z, ident, lam, x, ws)
            if basis and m < r:
                _null_basis(m, r, z, ident, ws)
            return p, r - p
    return _level_svd(a, res, m, r, z, ident, lam, thresh, x, ws, basis)


@kernel
def identity_level(b, z, r, ident, lam, rtol, x, tmp):
    """A level with ``A_i = I`` (level 3, eq. 40; the brake): ``x += N (b - x) / (1 + lambda^2)``.

    ``A_i N_{i-1} = N_{i-1}``: its singular values are 1 (r of them, kept unless
    ``1 <= rtol |I|_F``) and 0, so eq. (14) needs no decomposition.

    Args:
        b: ``b_i``, shape (n,).
        z, r, ident: Null-space basis of the levels above (see :func:`general_level`).
        lam, rtol: Damping and rank tolerance.
        x: Solution so far, shape (n,); updated in place.
        tmp: Work vector, shape (>= r,).

    Returns:
        The rank of the level.
    """
    n = x.shape[0]
    if r == 0 or not rtol * math.sqrt(n) < 1.0:
        return 0
    gain = 1.0 / (1.0 + lam * lam)
    if ident:
        for i in range(n):
            x[i] += gain * (b[i] - x[i])
        return n
    for l in range(r):
        tmp[l] = 0.0
    for i in range(n):
        d = b[i] - x[i]
        for l in range(r):
            tmp[l] += z[i, l] * d
    for i in range(n):
        acc = 0.0
        for l in range(r):
            acc += z[i, l] * tmp[l]
        x[i] += gain * acc
    return r


# ------------------------------------------------ the Householder chain
# While every level above was factored by the certified LQ, the null space below
# them needs no explicit basis: with ``off`` rows of rank so far, ``Z = Q^T[:, off:]``
# for ``Q = H_{off-1} ... H_0``, reflector j acting on entries ``j:n`` (a level's LQ
# reflectors, shifted by the rank above it: nested null spaces, one orthogonal Q).
# ``Z^T d = (Q d)[off:]`` and ``Z y = Q^T [0; y]`` cost ``off`` reflections of
# length <= n each, instead of building Z (n, r) and multiplying by it.


@kernel
def _chain_forward(t, hv, hb, off, n):
    """``t <- Q t`` (reflectors 0 .. off - 1, in order)."""
    for j in range(off):
        _reflect(t, hv[j], hb[j], j, n)


@kernel
def _chain_backward(t, hv, hb, off, n):
    """``t <- Q^T t`` (reflectors off - 1 .. 0)."""
    for j in range(off - 1, -1, -1):
        _reflect(t, hv[j], hb[j], j, n)


@kernel
def _chain_basis(hv, hb, off, n, z, tmp):
    """The explicit basis ``z[:, :n - off] = Q^T[:, off:]`` of the chain's null space."""
    for c in range(n - off):
        for l in range(n):
            tmp[l] = 0.0
        tmp[off + c] = 1.0
        _chain_backward(tmp, hv, hb, off, n)
        for i in range(n):
            z[i, c] = tmp[i]


@kernel
def _chain_add(x, y, off, ws):
    """``x += Z y`` for the chain's ``Z`` (``y = ws.y[:n - off]``); ``ws.u`` is work."""
    n = x.shape[0]
    if off == 0:
        for i in range(n):
            x[i] += y[i]
        return
    t = ws.u
    for l in range(n):  # [0; y] (one loop with a select: no memset call)
        t[l] = y[l - off] if l >= off else 0.0
    _chain_backward(t, ws.hv, ws.hb, off, n)
    for i in range(n):
        x[i] += t[i]


@kernel
def _chain_identity(b, off, lam, rtol, x, ws):
    """:func:`identity_level` in the chain's null space: ``x += Z Z^T (b - x) / (1 + lambda^2)``."""
    n = x.shape[0]
    r = n - off
    if r == 0 or not rtol * math.sqrt(n) < 1.0:
        return 0
    gain = 1.0 / (1.0 + lam * lam)
    if off == 0:
        for i in range(n):
            x[i] += gain * (b[i] - x[i])
        return n
    t = ws.y
    for i in range(n):
        t[i] = b[i] - x[i]
    _chain_forward(t, ws.hv, ws.hb, off, n)
    for l in range(off):
        t[l] = 0.0
    _chain_backward(t, ws.hv, ws.hb, off, n)
    for i in range(n):
        x[i] += gain * t[i]
    return r


#: A rank-deficient level is taken from its pivoted LQ only when the rows it drops
#: are dependent to round-off: ``|L_22|_F <= _DEP_TOL |A_i|_F`` (far below the rank
#: tolerance), so the kept subspace is the SVD's up to round-off.
_DEP_TOL = 1e-12


@kernel
def _deficient_rank(m, thresh, rtol, ws):
    """The rank k < m of a wide level certified by its pivoted LQ (``P C = L Q``), or -1.

    k is the last pivot with ``|L_kk| > margin * bound(k) * thresh`` (so sigma_k > thresh);
    the trailing block ``L_22`` (rows and columns k:) bounds sigma_{k+1} <= |L_22|_F,
    which must be below ``thresh / margin`` and ``_DEP_TOL |A_i|_F``.
    """
    g, rdiag = ws.g, ws.rdiag
    k = m - 1
    while k > 0 and not abs(rdiag[k - 1]) > _LQ_MARGIN * _pivot_bound(k) * thresh:
        k -= 1
    t2 = 0.0
    for i in range(k, m):
        for l in range(k, i):
            t2 += g[i, l] * g[i, l]
        t2 += rdiag[i] * rdiag[i]
    tail = math.sqrt(t2)
    if not (tail * _LQ_MARGIN < thresh and rtol > 0.0 and tail <= _DEP_TOL * (thresh / rtol)):
        return -1
    return k


@kernel
def _damped_y_rank(res, m, r, k, lam, ws, fused, tail, gain):
    """Eq. (14) for a wide level of certified rank k < m after its LQ: C is replaced by
    ``P^T [L_11; L_21] Q[:k]`` (its dropped part ``L_22`` is round-off), so
    ``y = Q[:k]^T u``, ``u = argmin |M u - P res|^2 + lambda^2 |u|^2``, ``M = [L_11; L_21]``
    (m, k): a Householder QR of M, then :func:`damped_triangular`. ``fused``: as
    :func:`_damped_y`, ``y = Q^T [u; gain tail[k:r]]``."""
    g, perm, rdiag, mt, rhs, u, y = ws.g, ws.perm, ws.rdiag, ws.e, ws.rhs, ws.u, ws.y
    for i in range(m):
        rhs[i] = res[perm[i]]
        for l in range(k):
            if l < i:
                mt[i, l] = g[i, l]
            elif l == i:
                mt[i, l] = rdiag[i]
            else:
                mt[i, l] = 0.0
    for j in range(k):
        acc = 0.0
        for i in range(j, m):
            acc += mt[i, j] * mt[i, j]
        nrm = math.sqrt(acc)
        if nrm == 0.0:
            continue
        mjj = mt[j, j]
        alpha = -nrm if mjj >= 0.0 else nrm
        v0 = mjj - alpha
        bj = 1.0 / (nrm * (nrm + abs(mjj)))
        for col in range(j + 1, k):
            d = v0 * mt[j, col]
            for i in range(j + 1, m):
                d += mt[i, j] * mt[i, col]
            f = bj * d
            mt[j, col] -= f * v0
            for i in range(j + 1, m):
                mt[i, col] -= f * mt[i, j]
        d = v0 * rhs[j]
        for i in range(j + 1, m):
            d += mt[i, j] * rhs[i]
        f = bj * d
        rhs[j] -= f * v0
        for i in range(j + 1, m):
            rhs[i] -= f * mt[i, j]
        mt[j, j] = alpha
    for l in range(r):
        y[l] = gain * tail[l] if fused and l >= k else 0.0
    if k == 0:
        return
    damped_triangular(mt, k, rhs, lam, ws.v, ws.sv, u)
    for i in range(k):
        y[i] = u[i]
    for j in range(k - 1, -1, -1):
        _reflect(y, g[j], ws.beta[j], j, r)


@kernel
def _chain_level(a, b, m, off, lam, rtol, x, ws, basis, fuse, tb, gain):
    """:func:`general_level` (LQ route) with the null space above as the chain.

    ``C = A_i Z`` row by row as ``(Q a_j)[off:]``. Certified: the damped step,
    ``x += Z y``, and (``basis``) the level's own LQ reflectors appended to the
    chain. Not certified: the chain's basis made explicit in ``ws.z``, and rank -1
    returned: the caller takes the level by the SVD (:func:`general_level`, one copy
    of it in the compiled solve).

    ``fuse``: the next level is the last and ``A = I``, its b in ``tb``; a certified
    wide level (more than one row) that leaves a null space then reflects it by the
    chain (``tb[off:] = Z^T b``, overwritten) and adds that level's step ``gain N_i b``
    (:func:`priority_solve`) in the same backward pass.

    Returns:
        ``(rank, r_new, chained, fused)``: as :func:`general_level` (rank -1 and
        ``chained`` False: not certified, the level is still to be solved), whether
        the null space below is still the chain (else ``ws.z``), and whether the
        identity level below was taken here (it has rank ``r_new`` then).
    """
    n = x.shape[0]
    r = n - off
    if r == 0:
        return 0, 0, True, fuse
    res, g, t, hv, hb = ws.res, ws.g, ws.y, ws.hv, ws.hb
    fro2 = _residual_sq(a, b, m, n, x, res)
    thresh = rtol * math.sqrt(fro2)
    wide = m <= r
    p = m if wide else r
    if m == 1 and off == 0:
        # One row on the whole space (level 1 at most ticks): c = A_i, read in place,
        # and |c|^2 is _residual_sq's |A_i|_F^2 (the same sum in the same order).
        c0 = a[0]
        nrm = math.sqrt(fro2)
        if nrm > _LQ_MARGIN * thresh:
            coef = res[0] / (fro2 + lam * lam)
            for l in range(n):
                x[l] += coef * c0[l]
            if basis and r > 1:
                gjj = c0[0]
                alpha = -nrm if gjj >= 0.0 else nrm
                hb[0] = 1.0 / (nrm * (nrm + abs(gjj)))
                hv[0, 0] = gjj - alpha
                for l in range(1, r):
                    hv[0, l] = c0[l]
            return 1, r - 1, True, fuse and r == 1
    for i in range(m):
        if off == 0:
            for c in range(n):
                if wide:
                    g[i, c] = a[i, c]
                else:
                    g[c, i] = a[i, c]
            continue
        for l in range(n):
            t[l] = a[i, l]
        _chain_forward(t, hv, hb, off, n)
        for c in range(r):
            if wide:
                g[i, c] = t[off + c]
            else:
                g[c, i] = t[off + c]
    if m == 1:
        # One row c = C (1, r): its LQ is the normalisation |c| and one reflector, and
        # eq. (14) is y = c^T res / (|c|^2 + lambda^2) (the same certification:
        # |L_00| = |c|, the pivot bound of one row is 1).
        c0 = g[0]
        acc = 0.0
        for l in range(r):
            acc += c0[l] * c0[l]
        nrm = math.sqrt(acc)
        if nrm > _LQ_MARGIN * thresh:
            y = ws.y
            coef = res[0] / (acc + lam * lam)
            for l in range(r):
                y[l] = coef * c0[l]
            _chain_add(x, y, off, ws)
            if basis and r > 1:
                gjj = c0[0]
                alpha = -nrm if gjj >= 0.0 else nrm
                hb[off] = 1.0 / (nrm * (nrm + abs(gjj)))
                hv[off, off] = gjj - alpha
                for l in range(1, r):
                    hv[off, off + l] = c0[l]
            return 1, r - 1, True, fuse and r == 1
    else:
        lq_pivoted(g, p, r if wide else m, ws.perm, ws.rdiag, ws.beta, ws.sv)
    tail = tb[off:]
    if m != 1 and abs(ws.rdiag[p - 1]) > _LQ_MARGIN * _pivot_bound(p) * thresh:  # |L_jj| is non-increasing
        fused = fuse and m < r
        if fused:
            _chain_forward(tb, hv, hb, off, n)
            for j in range(m):
                _reflect(tail, g[j], ws.beta[j], j, r)
        _damped_y(res, m, r, lam, ws, fused, tail, gain)
        _chain_add(x, ws.y, off, ws)
        if basis and m < r and not fused:  # (fused: the identity level below was the last)
            for j in range(m):
                hb[off + j] = ws.beta[j]
                for c in range(j, r):
                    hv[off + j, off + c] = g[j, c]
        return p, r - p, True, fuse
    if m != 1 and wide:
        k = _deficient_rank(m, thresh, rtol, ws)
        if k >= 0:
            if fuse:
                _chain_forward(tb, hv, hb, off, n)
                for j in range(k):
                    _reflect(tail, g[j], ws.beta[j], j, r)
            _damped_y_rank(res, m, r, k, lam, ws, fuse, tail, gain)
            _chain_add(x, ws.y, off, ws)
            if basis and not fuse:
                for j in range(k):
                    hb[off + j] = ws.beta[j]
                    for c in range(j, r):
                        hv[off + j, off + c] = g[j, c]
            return k, r - k, True, fuse
    if off > 0:
        _chain_basis(hv, hb, off, n, ws.z, ws.u)
    return -1, r, False, False  # the caller takes the level by the SVD (general_level)


@kernel
def priority_solve(a, b, levels, nlev, lams, rtol, x, ranks, ws, basis_last, use_lq):
    """The priority solve of eq. (13) with damped solutions (eq. 14), levels stacked.

    Level i is rows ``levels[i, 0]:levels[i, 1]`` of ``a`` and ``b``; a level
    with no rows is skipped, as in the reference; ``levels[i, 2] = 1`` marks
    a level whose ``A_i`` is the identity (its rows of ``a`` are not read).

    While every level so far took the certified LQ (``use_lq``), the null space
    below them is kept implicitly, as the chain of their Householder reflectors
    (:func:`_chain_level`); the first level that needs the SVD makes it explicit
    (``ws.z``), and the levels below it work on that basis (:func:`general_level`).
    The rank decisions are the same either way; only the rounding differs.

    Args:
        a: Stacked ``A_i``, shape (rows, n).
        b: Stacked ``b_i``, shape (rows,).
        levels: Row range ``[start, stop)`` and identity flag of each level,
            shape (>= nlev, 3), int.
        nlev: Number of levels.
        lams: lambda per level, shape (>= nlev,).
        rtol: Rank tolerance: a level keeps its singular values above ``rtol * |A_i|_F``.
        x: Output solution, shape (n,).
        ranks: Output numerical rank of ``A_i N_{i-1}`` per level, shape (>= nlev,), int.
        ws: :class:`SolveWork`.
        basis_last: Also compute the null-space basis below the last level
            (``N_M = Z Z^T`` with ``Z = ws.z[:, :r]``), for tests.
        use_lq: Allow the certified LQ route (False: always the SVD, for tests).

    Returns:
        ``r``, the dimension of the null space below the last level that
        updated it; with ``basis_last`` its basis is in ``ws.z`` (below the
        last level).
    """
    n = x.shape[0]
    z = ws.z
    for i in range(n):
        x[i] = 0.0
    r = n
    chained = use_lq  # the null space is the Householder chain (r = n - off), else z
    # A last identity level (level 3, the brake) is taken with the general level just
    # above it (fuse_lev) while the chain lasts: its b (tb) is reflected along the chain
    # there (tb = Q b), and that level's backward pass adds its step too (_chain_level).
    fuse_lev = -1
    if use_lq and nlev >= 2 and levels[nlev - 1, 2] == 1 and rtol * math.sqrt(n) < 1.0:
        for lev in range(nlev - 2, -1, -1):
            if levels[lev, 1] > levels[lev, 0]:
                if levels[lev, 2] == 0:
                    fuse_lev = lev
                break
    tb = z[0]  # z is not used while the chain lasts
    gain = 0.0
    if fuse_lev >= 0:
        i_id = levels[nlev - 1, 0]
        gain = 1.0 / (1.0 + lams[nlev - 1] * lams[nlev - 1])
        for i in range(n):
            tb[i] = b[i_id + i]
    fused = False
    for lev in range(nlev):
        ranks[lev] = 0
        i0 = levels[lev, 0]
        m = levels[lev, 1] - i0
        if m == 0:
            continue
        basis = basis_last or lev < nlev - 1
        ident = r == n  # no level above had rank: Z = I
        if levels[lev, 2] == 1:
            if fused and lev == nlev - 1:
                rank = r  # taken with the level above (rtol sqrt(n) < 1 was checked)
            elif chained:
                rank = _chain_identity(b[i0:], n - r, lams[lev], rtol, x, ws)
            else:
                rank = identity_level(b[i0:], z, r, ident, lams[lev], rtol, x, ws.y)
            if basis and rank > 0:
                r = 0  # A_i = I leaves no null space
        else:
            rank = 0
            if chained:
                off = n - r
                rank, r, chained, fused = _chain_level(
                    a[i0:], b[i0:], m, off, lams[lev], rtol, x, ws, basis, lev == fuse_lev, tb, gain
                )
            if not chained:  # below the chain, or this level left it (rank -1: the SVD)
                rank, r = general_level(
                    a[i0:], b[i0:], m, z, r, ident, lams[lev], rtol, x, ws, basis, use_lq and rank >= 0
                )
        ranks[lev] = rank
    if r == n:
        _identity(z, n)
    elif chained and basis_last:
        _chain_basis(ws.hv, ws.hb, n - r, n, z, ws.u)
    return r


@kernel
def solve_stacked(a, b, levels, lams, rtol, x, ranks, buf, basis_last, use_lq):
    """:func:`priority_solve` with its workspace carved from ``buf``
    (:func:`~tpsm_envs.fast.layout.solve_work_size` floats), for tests."""
    ws = solve_views(buf, a.shape[0], x.shape[0])
    return priority_solve(a, b, levels, levels.shape[0], lams, rtol, x, ranks, ws, basis_last, use_lq)
