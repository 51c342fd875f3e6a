"""Small-matrix linear algebra of the compiled tick: the priority solve of eq. (13).

Numba's ``np.linalg`` needs SciPy's LAPACK; these kernels need nothing but
Numba, and they exploit what the supervisor's matrices are: a few rows, at
most 12 columns.

The reference (:func:`tpsm_envs.supervisor.linalg.priority_solve`) keeps the
null-space projector ``N_i`` (n, n) and takes one SVD of ``A_i N_{i-1}`` per
level. Here the null space is kept as an orthonormal basis ``Z_i`` (n, r_i),
``N_i = Z_i Z_i^T``, and the level is solved through the smaller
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

Two ways to get there. When every pivot of a column-pivoted QR of ``C`` (or
``C^T``) is far above the tolerance, the level has full rank, the damped
solution is the damped least-squares problem solved by Givens rotations and
the projector comes from the QR's reflectors: cheap. Otherwise (a singular
value that might be near or below the tolerance, or lambda = 0) the level
takes the SVD, by the one-sided Jacobi (Hestenes) method on whichever of
``C`` and ``C^T`` has fewer columns, which computes small singular values to
high relative accuracy, as the rank tolerance needs (NOTES, "Detail 1").
"""

from __future__ import annotations

import math

import numpy as np

from tpsm_envs.fast._jit import inline_kernel, kernel
from tpsm_envs.fast.layout import SolveWork

__all__ = ["complement_basis", "jacobi_columns", "level_step", "make_solve_work", "priority_solve"]

#: Machine epsilon of float64.
_EPS = 2.220446049250313e-16
#: Sweeps after which the Jacobi iteration stops (it converges in 4-8).
_MAX_SWEEPS = 40
#: The QR path is taken when every pivot ``|R_jj|`` exceeds the rank tolerance by this
#: factor (a column-pivoted QR underestimates a singular value by a modest factor).
_QR_MARGIN = 1e3


@inline_kernel
def jacobi_columns(g, p, q, v):
    """Orthogonalise the columns of ``g[:p, :q]`` by plane rotations (one-sided Jacobi).

    On return ``g_out = g_in @ v`` has mutually orthogonal columns, so
    ``g_in = U diag(s) v^T`` with ``s_j = |g_out[:, j]|`` and
    ``U[:, j] = g_out[:, j] / s_j``: an SVD of ``g_in`` (unsorted).

    Args:
        g: Work matrix, shape (>= p, >= q); overwritten.
        p, q: Rows and columns used.
        v: Output rotation, shape (>= q, >= q); ``v[:q, :q]`` is set.
    """
    for i in range(q):
        for j in range(q):
            v[i, j] = 0.0
        v[i, i] = 1.0
    tol = _EPS * max(p, 1)
    for _ in range(_MAX_SWEEPS):
        rotated = False
        for i in range(q - 1):
            for j in range(i + 1, q):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for l in range(p):
                    gi = g[l, i]
                    gj = g[l, j]
                    alpha += gi * gi
                    beta += gj * gj
                    gamma += gi * gj
                if gamma == 0.0 or abs(gamma) <= tol * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for l in range(p):
                    gi = g[l, i]
                    gj = g[l, j]
                    g[l, i] = c * gi - s * gj
                    g[l, j] = s * gi + c * gj
                for l in range(q):
                    vi = v[l, i]
                    vj = v[l, j]
                    v[l, i] = c * vi - s * vj
                    v[l, j] = s * vi + c * vj
        if not rotated:
            break


@inline_kernel
def _reflect_rows(z, n, g, beta, k, r):
    """``z[:, :r] <- z[:, :r] H_0 ... H_{k-1}``, ``H_j = I - beta_j v_j v_j^T``, ``v_j = g[j:r, j]``."""
    for j in range(k):
        bj = beta[j]
        if bj == 0.0:
            continue
        for i in range(n):
            d = 0.0
            for l in range(j, r):
                d += z[i, l] * g[l, j]
            f = bj * d
            for l in range(j, r):
                z[i, l] -= f * g[l, j]


@inline_kernel
def _reflect_vector(y, g, beta, j, r):
    """``y <- H_j y`` for the reflector ``v_j = g[j:r, j]``."""
    d = 0.0
    for l in range(j, r):
        d += g[l, j] * y[l]
    f = beta[j] * d
    for l in range(j, r):
        y[l] -= f * g[l, j]


@inline_kernel
def _shift_columns(z, n, k, r):
    """``z[:, :r - k] <- z[:, k:r]``."""
    for i in range(n):
        for j in range(r - k):
            z[i, j] = z[i, k + j]


@inline_kernel
def qr_pivoted(g, p, q, perm, rdiag, beta):
    """Householder QR with column pivoting of ``g[:p, :q]``: ``g P = Q R``.

    On return the strict upper triangle of ``g[:min(p, q), :q]`` holds R's
    off-diagonal entries, ``rdiag`` its diagonal (non-increasing in magnitude),
    column j below the diagonal (``g[j:p, j]``) the reflector ``v_j`` of
    ``H_j = I - beta_j v_j v_j^T`` (``Q = H_0 H_1 ...``), and ``perm[j]`` the
    original index of column j.
    """
    for j in range(q):
        perm[j] = j
    for j in range(min(p, q)):
        best = -1.0
        piv = j
        for c in range(j, q):
            acc = 0.0
            for l in range(j, p):
                acc += g[l, c] * g[l, c]
            if acc > best:
                best = acc
                piv = c
        if piv != j:
            for l in range(p):
                tmp = g[l, j]
                g[l, j] = g[l, piv]
                g[l, piv] = tmp
            tmp_i = perm[j]
            perm[j] = perm[piv]
            perm[piv] = tmp_i
        nrm = math.sqrt(best)
        if nrm == 0.0:
            rdiag[j] = 0.0
            beta[j] = 0.0
            continue
        alpha = -nrm if g[j, j] >= 0.0 else nrm
        g[j, j] -= alpha
        vv = 0.0
        for l in range(j, p):
            vv += g[l, j] * g[l, j]
        bj = 2.0 / vv
        beta[j] = bj
        rdiag[j] = alpha
        for c in range(j + 1, q):
            d = 0.0
            for l in range(j, p):
                d += g[l, j] * g[l, c]
            f = bj * d
            for l in range(j, p):
                g[l, c] -= f * g[l, j]


@inline_kernel
def damped_triangular(t, m, rhs, lam, row, u):
    """``u = argmin |T u - rhs|^2 + lambda^2 |u|^2`` for upper-triangular T, by Givens rotations.

    The damped least-squares problem of eq. (14) in the stable form of
    MINPACK's ``qrsolv``: the rows ``lambda I`` are rotated into T one by one,
    then a back substitution.

    Args:
        t: T in ``t[:m, :m]`` (upper triangle read); overwritten.
        m: Size.
        rhs: Right-hand side, shape (>= m,); overwritten.
        lam: lambda > 0.
        row: Work vector, shape (>= m,).
        u: Output, shape (>= m,).
    """
    for j in range(m):
        for l in range(j, m):
            row[l] = 0.0
        row[j] = lam
        extra = 0.0
        for kk in range(j, m):
            rk = row[kk]
            if rk == 0.0:
                continue
            tkk = t[kk, kk]
            if abs(tkk) < abs(rk):
                cot = tkk / rk
                sn = 0.5 / math.sqrt(0.25 + 0.25 * cot * cot)
                cs = sn * cot
            else:
                tn = rk / tkk
                cs = 0.5 / math.sqrt(0.25 + 0.25 * tn * tn)
                sn = cs * tn
            t[kk, kk] = cs * tkk + sn * rk
            tmp = cs * rhs[kk] + sn * extra
            extra = -sn * rhs[kk] + cs * extra
            rhs[kk] = tmp
            for i in range(kk + 1, m):
                tmp = cs * t[kk, i] + sn * row[i]
                row[i] = -sn * t[kk, i] + cs * row[i]
                t[kk, i] = tmp
    for j in range(m - 1, -1, -1):
        acc = rhs[j]
        for i in range(j + 1, m):
            acc -= t[j, i] * u[i]
        u[j] = acc / t[j, j]


@inline_kernel
def complement_basis(wk, r, k, z, n, y):
    """Replace ``z[:, :r]`` by ``z[:, :r] @ W_perp``, ``W_perp`` the complement of ``wk``.

    ``W_perp`` (r, r - k) is an orthonormal basis of the orthogonal complement
    of the span of the k columns ``wk[:r, :k]``: the last ``r - k`` columns of
    ``Q`` in the Householder QR ``wk = Q R``.

    Args:
        wk: Kept right singular vectors, shape (>= r, >= k); overwritten.
        r, k: Current null-space dimension and rank of the level.
        z: Basis, shape (>= n, >= r); columns ``:r - k`` are overwritten.
        n: Rows of ``z`` (joints).
        y: Work vector, shape (>= r,).
    """
    for j in range(k):
        nrm2 = 0.0
        for l in range(j, r):
            nrm2 += wk[l, j] * wk[l, j]
        alpha = -math.sqrt(nrm2) if wk[j, j] >= 0.0 else math.sqrt(nrm2)
        wk[j, j] -= alpha
        vv = 0.0
        for l in range(j, r):
            vv += wk[l, j] * wk[l, j]
        y[j] = 2.0 / vv if vv > 0.0 else 0.0
        for c in range(j + 1, k):
            _reflect_vector_col(wk, y[j], j, c, r)
    _reflect_rows(z, n, wk, y, k, r)
    _shift_columns(z, n, k, r)


@inline_kernel
def _reflect_vector_col(g, bj, j, c, r):
    """Column c of g <- H_j (column c), ``v_j = g[j:r, j]``."""
    d = 0.0
    for l in range(j, r):
        d += g[l, j] * g[l, c]
    f = bj * d
    for l in range(j, r):
        g[l, c] -= f * g[l, j]


@inline_kernel
def _level_qr(c, res, m, r, z, n, ident, lam, thresh, x, ws, basis):
    """A full-rank level by pivoted QR and a Givens-damped solve; ``(-1, r)`` if not certified.

    When every pivot is far above the tolerance ``thresh`` every singular
    value is kept, so eq. (14) is the damped least-squares problem
    ``min |C y - res|^2 + lambda^2 |y|^2``, solved here in stable form, and
    the kept right singular vectors span the QR's first reflectors. Else
    (or with lambda = 0) it returns before touching ``x``, ``z`` or ``res``
    and the caller takes the SVD.
    """
    if not lam > 0.0:
        return -1, r
    g, perm, rdiag, beta, t, rhs, u, y = ws.g, ws.perm, ws.rdiag, ws.beta, ws.t, ws.rhs, ws.u, ws.y
    rows = m <= r
    _load(g, c, m, r, rows)
    if rows:
        glen, p = r, m
    else:
        glen, p = m, r
    qr_pivoted(g, glen, p, perm, rdiag, beta)
    if not abs(rdiag[p - 1]) > _QR_MARGIN * thresh:  # |R_jj| is non-increasing
        return -1, r
    rank = p
    if rows:
        # P^T C = R^T Q^T: u = argmin |R^T u - P^T res|^2 + lam^2 |u|^2, x_z = Q [u; 0];
        # R^T is lower triangular: reverse rows and columns to make it upper.
        for i in range(p):
            for l in range(i, p):
                a_ = m - 1 - l
                b_ = m - 1 - i
                t[i, l] = rdiag[a_] if a_ == b_ else g[a_, b_]
            rhs[i] = res[perm[m - 1 - i]]
    else:
        # C P = Q R: z_p = argmin |R z_p - (Q^T res)[:r]|^2 + lam^2 |z_p|^2, z = P z_p.
        for j in range(p):
            _reflect_vector(res, g, beta, j, m)
        for i in range(p):
            for l in range(i, p):
                t[i, l] = rdiag[i] if i == l else g[i, l]
            rhs[i] = res[i]
    damped_triangular(t, p, rhs, lam, ws.sv, u)
    if rows:
        for l in range(r):
            y[l] = 0.0
        for i in range(p):
            y[i] = u[p - 1 - i]
        for j in range(p - 1, -1, -1):
            _reflect_vector(y, g, beta, j, r)
    else:
        for i in range(p):
            y[perm[i]] = u[i]
    _add_basis_times(x, z, n, r, y, ident)
    if not basis:
        return rank, r
    if rank == r:
        return rank, 0
    # Only a wide C is left (rank = m < r): its rows span Q[:, :m], the null space Q[:, m:r].
    if ident:
        _identity(z, n)
    _reflect_rows(z, n, g, beta, rank, r)
    _shift_columns(z, n, rank, r)
    return rank, r - rank


@inline_kernel
def _load(g, c, m, r, transpose):
    """``g[:r, :m] = C^T`` (``transpose``) or ``g[:m, :r] = C`` for ``C = c[:m, :r]``."""
    for i in range(m):
        for j in range(r):
            if transpose:
                g[j, i] = c[i, j]
            else:
                g[i, j] = c[i, j]


@inline_kernel
def _identity(z, n):
    for i in range(n):
        for j in range(n):
            z[i, j] = 0.0
        z[i, i] = 1.0


@inline_kernel
def _add_basis_times(x, z, n, r, y, ident):
    """``x += Z y`` (``x += y`` when Z is the identity)."""
    if ident:
        for i in range(n):
            x[i] += y[i]
        return
    for i in range(n):
        acc = 0.0
        for l in range(r):
            acc += z[i, l] * y[l]
        x[i] += acc


@inline_kernel
def _level_svd(c, res, m, r, z, n, ident, lam, thresh, x, ws, basis):
    """The level by the one-sided Jacobi SVD of ``C`` (the reference's computation)."""
    g, v, sv, dz = ws.g, ws.v, ws.sv, ws.y
    lam2 = lam * lam
    for j in range(r):
        dz[j] = 0.0
    rows = m <= r  # orthogonalise the rows of C (columns of C^T), else its columns
    p = min(m, r)
    _load(g, c, m, r, rows)
    glen = r if rows else m
    jacobi_columns(g, glen, p, v)
    for j in range(p):
        acc = 0.0
        for l in range(glen):
            acc += g[l, j] * g[l, j]
        sv[j] = math.sqrt(acc)
    for j in range(p):
        if not sv[j] > thresh:
            continue  # not kept: no gain
        den = sv[j] * sv[j] + lam2
        if rows:
            # C^T U = W S: column j of g is s_j w_j, u_j = v[:, j].
            acc = 0.0
            for i in range(m):
                acc += v[i, j] * res[i]
            coef = acc / den
            for l in range(r):
                dz[l] += coef * g[l, j]
        else:
            # C W = U S: column j of g is s_j u_j, w_j = v[:, j].
            acc = 0.0
            for i in range(m):
                acc += g[i, j] * res[i]
            coef = acc / den
            for l in range(r):
                dz[l] += coef * v[l, j]
    _add_basis_times(x, z, n, r, dz, ident)
    rank = 0
    for j in range(p):
        if sv[j] > thresh:
            rank += 1
    if not basis or rank == 0:
        return rank, r
    if rank == r:
        return rank, 0
    if ident:
        _identity(z, n)
    wk = ws.wk
    if rows:
        col = 0
        for j in range(p):
            if sv[j] > thresh:
                for l in range(r):
                    wk[l, col] = g[l, j] / sv[j]
                col += 1
        complement_basis(wk, r, rank, z, n, ws.u)
    else:
        for i in range(n):
            col = 0
            for j in range(r):
                if not sv[j] > thresh:
                    acc = 0.0
                    for l in range(r):
                        acc += z[i, l] * v[l, j]
                    wk[i, col] = acc
                    col += 1
        for i in range(n):
            for j in range(r - rank):
                z[i, j] = wk[i, j]
    return rank, r - rank


@inline_kernel
def level_step(a, b, m, identity, z, r, ident, lam, rtol, x, ws, basis):
    """One level of eq. (13) in the null-space basis of the levels above.

    Args:
        a: ``A_i``, shape (>= m, n); b: ``b_i``, shape (>= m,).
        m: Rows of the level (> 0).
        identity: ``A_i`` is the identity (levels 3 and the brake).
        z: Orthonormal basis of the null space of the levels above, shape
            (n, >= r); replaced by the basis below this level when ``basis``.
        r: Its dimension.
        ident: ``z`` is the identity (no level above had rows); not read then.
        lam: Damping lambda of eq. (14).
        rtol: Rank tolerance: kept singular values exceed ``rtol * |A_i|_F``.
        x: Solution so far, shape (n,); updated in place.
        ws: :class:`~tpsm_envs.fast.layout.SolveWork` workspace.
        basis: Update ``z`` (not needed after the last level).

    Returns:
        ``(rank, r_new)``: numerical rank of ``A_i N_{i-1}`` and the new
        null-space dimension.
    """
    n = x.shape[0]
    if r == 0:
        return 0, 0
    c, res = ws.c, ws.res
    if identity:
        fro2 = float(m)
    else:
        fro2 = 0.0
        for i in range(m):
            for l in range(n):
                fro2 += a[i, l] * a[i, l]
    thresh = rtol * math.sqrt(fro2)
    for i in range(m):
        if identity:
            res[i] = b[i] - x[i]
            for j in range(r):
                c[i, j] = (1.0 if i == j else 0.0) if ident else z[i, j]
            continue
        acc = 0.0
        for l in range(n):
            acc += a[i, l] * x[l]
        res[i] = b[i] - acc
        for j in range(r):
            if ident:
                c[i, j] = a[i, j]
            else:
                acc = 0.0
                for l in range(n):
                    acc += a[i, l] * z[l, j]
                c[i, j] = acc
    if ws.use_qr[0]:
        rank, r_new = _level_qr(c, res, m, r, z, n, ident, lam, thresh, x, ws, basis)
        if rank >= 0:
            return rank, r_new
    return _level_svd(c, res, m, r, z, n, ident, lam, thresh, x, ws, basis)


@inline_kernel
def priority_solve(a, b, levels, nlev, lams, rtol, x, ranks, ws, basis_last):
    """The priority solve of eq. (13) with damped solutions (eq. 14), levels stacked.

    Level i is rows ``levels[i, 0]:levels[i, 1]`` of ``a`` and ``b``; a level
    with no rows is skipped, as in the reference; ``levels[i, 2] = 1`` marks
    a level whose ``A_i`` is the identity (its rows of ``a`` are not read).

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
        ws: :class:`~tpsm_envs.fast.layout.SolveWork` workspace.
        basis_last: Also compute the null-space basis below the last level
            (``N_M = Z Z^T`` with ``Z = ws.z[:, :r]``), for tests.

    Returns:
        ``r``, the dimension of the null space whose basis is in ``ws.z``
        (below the last level only with ``basis_last``).
    """
    n = x.shape[0]
    z = ws.z
    for i in range(n):
        x[i] = 0.0
    r = n
    ident = True
    for lev in range(nlev):
        ranks[lev] = 0
        i0 = levels[lev, 0]
        m = levels[lev, 1] - i0
        if m == 0:
            continue
        basis = basis_last or lev < nlev - 1
        rank, r = level_step(a[i0:], b[i0:], m, levels[lev, 2] == 1, z, r, ident, lams[lev], rtol, x, ws, basis)
        ranks[lev] = rank
        ident = ident and rank == 0
    if ident:
        _identity(z, n)
    return r


@kernel
def make_solve_work(rows, n):
    """A :class:`~tpsm_envs.fast.layout.SolveWork` for levels of at most ``rows`` rows on n joints."""
    p = max(rows, n)
    return SolveWork(
        np.zeros((p, n)),
        np.zeros((p, p)),
        np.zeros((p, p)),
        np.zeros(p),
        np.zeros(p),
        np.zeros((n, n)),
        np.zeros((n, n)),
        np.zeros(p, dtype=np.int64),
        np.zeros(p),
        np.zeros(p),
        np.zeros((p, p)),
        np.zeros(p),
        np.zeros(p),
        np.zeros(p),
        np.ones(1, dtype=np.bool_),
    )
