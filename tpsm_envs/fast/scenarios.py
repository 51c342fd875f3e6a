"""Compiled scenario functions: level-1 rows, coordination vector and path.

For each of the paper's scenarios, the same quantities as the reference
classes of :mod:`tpsm_envs.scenarios.planar_bar` and
:mod:`tpsm_envs.scenarios.puma_bar`: the level-1 constraint functions
``sigma``, their gradients and explicit time derivatives (the tick then
conditions them by eq. 24), the coordination vector ``v`` with ``J_pq``, and
the reference path ``v_ref(s)``. The rows that are an
:class:`~tpsm_envs.supervisor.AbsoluteLimit` (the bar angle, eq. 53, and tilt,
eq. 68) carry ``g`` and ``grad g`` instead, for the two-sided conditioning of
``|g| - limit`` (:func:`condition`). The planar rows are conditioned here as
they are formed (:func:`planar_rows`, which exploits their sparse gradients);
the PUMA rows by the tick.
"""

from __future__ import annotations

import math

from tpsm_envs.fast._jit import kernel
from tpsm_envs.fast.kinematics import dh_chain, planar_chain, tool_axis_jacobian
from tpsm_envs.fast.layout import (
    PL_LBAR,
    PL_XMAX,
    PL_YMIN,
    PLANAR,
    PU_CENTER,
    PU_DSM,
    PU_FRAC,
    PU_LBAR,
    PU_RSO,
    PU_VEL,
)

__all__ = ["condition", "path", "planar_row_dots", "planar_rows", "puma_rows"]

_TWO_PI = 2.0 * math.pi


@kernel
def wrap_angle(a):
    """Wrap an angle [rad] into [-pi, pi) (as :func:`tpsm_envs.kinematics.rotations.wrap_angle`)."""
    return (a + math.pi) % _TWO_PI - math.pi


@kernel
def condition(absolute, k1, limit, i, rate, dsdt, sigma, phi):
    """Eq. (24) for level-1 row i: ``phi[i]`` from ``sigma[i]`` and ``rate = grad sigma . qdot``.

    A position constraint gives ``phi = sigma + K (rate + d sigma/dt)``; an
    AbsoluteLimit row (``sigma[i]`` holds g) gives ``phi = |g + K g_dot| - limit`` and
    turns ``sigma[i]`` into ``|g| - limit``.

    Returns:
        The row's gain: ``L_g phi = gain * grad sigma`` (``K``, or ``K sign(g + K g_dot)``).
    """
    k = k1[i]
    if absolute[i]:
        ahead = sigma[i] + k * rate
        side = 1.0 if ahead >= 0 else -1.0
        phi[i] = side * ahead - limit[i]
        sigma[i] = abs(sigma[i]) - limit[i]
        return side * k
    phi[i] = sigma[i] + k * (rate + dsdt)
    return k


@kernel
def planar_rows(absolute, prm, q, qdot, dense, w):
    """Two planar 3R robots (Section 7): the level-1 rows of eqs. (50)-(53) conditioned
    (``sigma``, ``phi``, ``L_g phi``; eq. 24, :func:`condition`), and v, ``J_pq`` of eq. (49).

    Rows 1-12 (``x_i - x_max``, ``y_min - y_i``) have rows of the point Jacobians as
    gradients, zero on the other robot's joints and on the joints after the point's
    link: their ``grad sigma . qdot`` sums only the other terms, in the same order
    (each skipped product is an exact zero for a finite ``qdot``, so the sum is the
    dense one bit for bit); with ``dense`` (a non-finite ``qdot``) all six, as the
    reference's NaN propagation needs. ``grad sigma`` itself is not stored: ``L_g phi``
    is formed from the point Jacobians directly; ``d sigma/dt`` is zero.

    Returns:
        Whether ``phi`` and ``L_g phi`` are finite.
    """
    geo, k1, limit = prm.geo, prm.k1, prm.limit
    pts, pj = w.kin.pts, w.kin.pjac
    for c in range(2):
        planar_chain(geo, c, q, 3 * c, pts, pj)
    sigma, phi, lg, v, jac = w.sigma, w.phi, w.lg, w.v, w.jac
    d0 = pts[5, 0] - pts[2, 0]
    d1 = pts[5, 1] - pts[2, 1]
    r2 = d0 * d0 + d1 * d1
    theta = math.atan2(d1, d0)
    length = geo[PL_LBAR]
    sigma[0] = length * length - r2  # (50)
    sigma[13] = theta  # (53): g = theta_V of |g| - theta_max
    # Rows 0 (bar length) and 13 (bar angle): dense gradients, kept in lg until conditioned.
    g0, g13 = lg[0], lg[13]
    rate0 = 0.0
    rate13 = 0.0
    for j in range(6):
        jd0 = pj[5, 0, j] - pj[2, 0, j]
        jd1 = pj[5, 1, j] - pj[2, 1, j]
        gl = (-2.0 * d0) * jd0 + (-2.0 * d1) * jd1
        gth = (d0 * jd1 - d1 * jd0) / r2
        g0[j] = gl
        g13[j] = gth
        rate0 += gl * qdot[j]
        rate13 += gth * qdot[j]
        jac[0, j] = (pj[2, 0, j] + pj[5, 0, j]) / 2
        jac[1, j] = (pj[2, 1, j] + pj[5, 1, j]) / 2
        jac[2, j] = gth
    gain0 = condition(absolute, k1, limit, 0, rate0, 0.0, sigma, phi)
    gain13 = condition(absolute, k1, limit, 13, rate13, 0.0, sigma, phi)
    # chk stays 0 while every phi and L_g phi is finite (0 * inf and 0 * nan are nan).
    chk = phi[0] * 0.0 + phi[13] * 0.0
    for j in range(6):
        a = gain0 * g0[j]
        b = gain13 * g13[j]
        lg[0, j] = a
        lg[13, j] = b
        chk += a * 0.0 + b * 0.0
    xmax, ymin = geo[PL_XMAX], geo[PL_YMIN]
    for p in range(6):
        lo = 0 if dense else 3 * (p // 3)
        hi = 6 if dense else 3 * (p // 3) + p % 3 + 1
        sigma[1 + p] = pts[p, 0] - xmax  # (51)
        sigma[7 + p] = ymin - pts[p, 1]  # (52)
        rate_x = 0.0
        rate_y = 0.0
        for j in range(lo, hi):
            rate_x += pj[p, 0, j] * qdot[j]
            rate_y += (-pj[p, 1, j]) * qdot[j]
        gx = condition(absolute, k1, limit, 1 + p, rate_x, 0.0, sigma, phi)
        gy = condition(absolute, k1, limit, 7 + p, rate_y, 0.0, sigma, phi)
        chk += phi[1 + p] * 0.0 + phi[7 + p] * 0.0
        for j in range(6):
            a = gx * pj[p, 0, j]
            b = gy * (-pj[p, 1, j])
            lg[1 + p, j] = a
            lg[7 + p, j] = b
            chk += a * 0.0 + b * 0.0
    v[0] = (pts[2, 0] + pts[5, 0]) / 2
    v[1] = (pts[2, 1] + pts[5, 1]) / 2
    v[2] = theta
    return chk == 0.0


@kernel
def planar_row_dots(lg, x, dense, out):
    """``out[i] = L_g phi_i . x`` for the 14 planar rows of :func:`planar_rows`.

    The point rows sum only their nonzero columns, in order: for a finite L_g phi and
    a finite x each skipped product is an exact zero, so the sums are the dense ones
    bit for bit; with ``dense`` (a non-finite x) all six columns.
    """
    a0 = 0.0
    a13 = 0.0
    for j in range(6):
        a0 += lg[0, j] * x[j]
        a13 += lg[13, j] * x[j]
    out[0] = a0
    out[13] = a13
    for p in range(6):
        lo = 0 if dense else 3 * (p // 3)
        hi = 6 if dense else 3 * (p // 3) + p % 3 + 1
        ax = 0.0
        ay = 0.0
        for j in range(lo, hi):
            ax += lg[1 + p, j] * x[j]
            ay += lg[7 + p, j] * x[j]
        out[1 + p] = ax
        out[7 + p] = ay


@kernel
def puma_rows(geo, q, t, rows, w):
    """Two PUMA-762 robots (Section 8): rows of eqs. (58)-(63), (67), (68); v of eq. (57).

    Kinematics, level-1 ``sigma`` / gradient / ``d(sigma)/dt`` and ``(v, J_pq)`` at one
    state (the tick then conditions them, :func:`condition`).

    Args:
        geo: The scenario's geometry array, shape (G,).
        q: Joint angles, shape (n,), [rad].
        t: Time [s] (moving obstacle, Section 6.4).
        rows: The scenario's own level-1 rows (the first ``rows`` of m; the
            joint-speed rows after them are the tick's).
        w: :class:`~tpsm_envs.fast.layout.Work`; fills rows ``0:rows`` of
            ``sigma`` (m,), ``grad`` (m, n), ``dsdt`` (m,), and ``v`` (k,),
            ``jac`` (k, n).
    """
    kin = w.kin
    fr, tl, rpy, jp, jr, jx = kin.frames, kin.tool, kin.rpy, kin.jpos, kin.jrpy, kin.jaxes
    for c in range(2):
        dh_chain(geo, c, q, 6 * c, fr, tl, rpy, jp, jr)
    for k in range(3):
        tool_axis_jacobian(fr, tl, 0, k, 0, jx[k])
    sigma, grad, dsdt, v, jac = w.sigma, w.grad, w.dsdt, w.v, w.jac
    n = q.shape[0]
    d0 = tl[1, 0, 3] - tl[0, 0, 3]
    d1 = tl[1, 1, 3] - tl[0, 1, 3]
    d2 = tl[1, 2, 3] - tl[0, 2, 3]
    u0, u1, u2 = tl[0, 0, 0], tl[0, 1, 0], tl[0, 2, 0]
    v0, v1, v2 = tl[0, 0, 1], tl[0, 1, 1], tl[0, 2, 1]
    w0, w1, w2 = tl[0, 0, 2], tl[0, 1, 2], tl[0, 2, 2]
    length = geo[PU_LBAR]
    sigma[0] = length * length - (d0 * d0 + d1 * d1 + d2 * d2)  # (58)
    sigma[1] = d0 * u0 + d1 * u1 + d2 * u2  # (59)
    sigma[2] = d0 * v0 + d1 * v1 + d2 * v2  # (60)
    sigma[3] = wrap_angle(rpy[1, 0] - rpy[0, 0])  # (61)
    sigma[4] = wrap_angle(rpy[1, 1] - rpy[0, 1])  # (62)
    sigma[5] = wrap_angle(rpy[1, 2] + math.pi - rpy[0, 2])  # (63), wrapped (NOTES)
    for j in range(n):
        # d(p_B - p_A)/dq: -J_A on robot A's joints, +J_B on robot B's.
        a_side = j < 6
        jj = j if a_side else j - 6
        sgn = -1.0 if a_side else 1.0
        cb = 0 if a_side else 1
        jd0 = sgn * jp[cb, 0, jj]
        jd1 = sgn * jp[cb, 1, jj]
        jd2 = sgn * jp[cb, 2, jj]
        grad[0, j] = (-2.0 * d0) * jd0 + (-2.0 * d1) * jd1 + (-2.0 * d2) * jd2
        grad[1, j] = (u0 * jd0 + u1 * jd1 + u2 * jd2) + (d0 * jx[0, 0, j] + d1 * jx[0, 1, j] + d2 * jx[0, 2, j])
        grad[2, j] = (v0 * jd0 + v1 * jd1 + v2 * jd2) + (d0 * jx[1, 0, j] + d1 * jx[1, 1, j] + d2 * jx[1, 2, j])
        for r in range(3):
            grad[3 + r, j] = sgn * jr[cb, r, jj]
    for i in range(6):
        dsdt[i] = 0.0
    # (67): characteristic points p_A + f_i w_A and the sphere at c(t) = c0 + t c_dot.
    ncp = rows - 7
    cx = geo[PU_CENTER] + t * geo[PU_VEL]
    cy = geo[PU_CENTER + 1] + t * geo[PU_VEL + 1]
    cz = geo[PU_CENTER + 2] + t * geo[PU_VEL + 2]
    clear = geo[PU_DSM] + geo[PU_RSO]
    for i in range(ncp):
        f = geo[PU_FRAC + i]
        r0 = tl[0, 0, 3] + f * w0 - cx
        r1 = tl[0, 1, 3] + f * w1 - cy
        r2 = tl[0, 2, 3] + f * w2 - cz
        dist = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        e0, e1, e2 = r0 / dist, r1 / dist, r2 / dist
        row = 6 + i
        sigma[row] = clear - dist
        dsdt[row] = e0 * geo[PU_VEL] + e1 * geo[PU_VEL + 1] + e2 * geo[PU_VEL + 2]
        for j in range(n):
            pa = j < 6
            g0 = (jp[0, 0, j] if pa else 0.0) + f * jx[2, 0, j]
            g1 = (jp[0, 1, j] if pa else 0.0) + f * jx[2, 1, j]
            g2 = (jp[0, 2, j] if pa else 0.0) + f * jx[2, 2, j]
            grad[row, j] = -(e0 * g0 + e1 * g1 + e2 * g2)
    # (68): bar tilt g = arctan(w_z / |w_xy|) from w_A, of |g| - theta_max.
    rho2 = w0 * w0 + w1 * w1
    rho = math.sqrt(rho2)
    theta = math.atan2(w2, rho)
    rr = rho2 + w2 * w2
    t0 = -w2 * w0 / (rho * rr)
    t1 = -w2 * w1 / (rho * rr)
    t2 = rho / rr
    last = 6 + ncp
    sigma[last] = theta
    dsdt[last] = 0.0
    for j in range(n):
        grad[last, j] = t0 * jx[2, 0, j] + t1 * jx[2, 1, j] + t2 * jx[2, 2, j]
    # (57): bar midpoint and robot A's RPY angles.
    half = 0.5 * length
    v[0] = tl[0, 0, 3] + half * w0
    v[1] = tl[0, 1, 3] + half * w1
    v[2] = tl[0, 2, 3] + half * w2
    for r in range(3):
        v[3 + r] = rpy[0, r]
    for j in range(n):
        pa = j < 6
        for r in range(3):
            jac[r, j] = (jp[0, r, j] if pa else 0.0) + half * jx[2, r, j]
            jac[3 + r, j] = jr[0, r, j] if pa else 0.0


@kernel
def path(kind, s, out):
    """Reference path ``v_ref(s)``: eq. (54) (planar) or eq. (70) (PUMA), into ``out`` (k,)."""
    if kind == PLANAR:
        a = s + math.pi / 4
        sa = math.sin(a)
        out[0] = 2.0 * math.cos(a) - 2.0 * sa**2
        out[1] = 2.6 * sa
        out[2] = 0.0
    else:
        out[0] = 0.51 - s / 10.0
        out[1] = 1.111
        out[2] = 0.35
        out[3] = 0.0
        out[4] = 0.0
        out[5] = -math.pi / 2
