"""The compiled supervisor tick plus plant, and the run loop over many ticks and copies.

Function by function the same method as :meth:`tpsm_envs.supervisor.Supervisor.tick`
(the specification) and :meth:`tpsm_envs.engine.ReferenceEngine.run`:

1. level-1 rows ``phi = sigma + K_1 (grad sigma qdot + d sigma/dt)``,
   ``L_g phi = K_1 grad sigma`` (eqs. 24-28), two-sided for the
   :class:`~tpsm_envs.supervisor.AbsoluteLimit` rows (:func:`level1_rows`);
2. speed auto-regulation (eqs. 42-44, under the commanded ceiling) and s;
3. the path and its discrete derivatives, ``Jdot_pq`` by differences;
4. level 2 (eq. 39, or eq. 35 in "switching" mode, :func:`level2_rows`);
   level 1 with "predictive" or "current" switching and the row-adding loop,
   level 3 (eq. 40) and the priority solve (eq. 13) with per-level damping
   (eq. 14, :func:`solve`);
5. the safe stop of Section 5.3.1 (:func:`abort_reason`, :func:`solve_or_brake`);
6. the double-integrator plant (eqs. 5, 21, exact zero-order hold) with the
   sinusoidal disturbance ``d_c`` (:func:`plant`).

Nothing here allocates: every array is a view of the engine's buffers
(:mod:`tpsm_envs.fast.views`).
"""

from __future__ import annotations

import math
import sys

from tpsm_envs.fast import views
from tpsm_envs.fast._jit import kernel
from tpsm_envs.fast.layout import (
    BAND_AR,
    BAND_SUMMARY,
    BRAKE,
    HAS_DIST,
    K2P,
    K2V,
    K3,
    K21,
    L1_TOL,
    LAM1,
    LAM2,
    LAM3,
    MAX_AMP,
    MAX_EXC,
    PLANAR,
    R_ABORTED,
    R_ACTIVE,
    R_AMP,
    R_E,
    R_EDOT,
    R_FAR,
    R_PHI,
    R_Q,
    R_QDDOT,
    R_QDOT,
    R_S,
    R_SDOT,
    R_SIGMA,
    R_T,
    R_UAR,
    REASON_EXCURSION,
    REASON_LEVEL1,
    REASON_NONE,
    REASON_NONFINITE,
    RTOL,
    S_END,
    SDOT_MAX,
    STOP_SPEED,
    TAU_AR,
    TS,
    U1P,
    U2P,
)
from tpsm_envs.fast.linalg import priority_solve
from tpsm_envs.fast.scenarios import condition, path, planar_row_dots, planar_rows, puma_rows, wrap_angle

__all__ = ["has_speed_rows", "run", "tick"]


@kernel
def _sign(x):
    """``np.sign`` of a float (0 at 0)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


@kernel
def _dot(a, b):
    acc = 0.0
    for j in range(a.shape[0]):
        acc += a[j] * b[j]
    return acc


@kernel
def has_speed_rows(sh):
    """Whether this kernel variant handles joint-speed rows (level-1 rows ``m_task:m``).

    A compile-time constant (the length of the tuple ``sh.variant`` is part of its
    Numba type, :data:`~tpsm_envs.fast.layout.LEAN`): in the lean variant the code
    under it compiles away, and with it the ~4 % it cost a tick with no such rows.
    """
    return len(sh.variant) != 0


@kernel
def _own_rows(sh):
    """How many level-1 rows are the scenario's own (the first ones): ``m_task``, or in
    the lean variant ``m`` itself, the bound of the tick's other loops over the rows."""
    return sh.m_task if has_speed_rows(sh) else sh.m


@kernel
def _speed_row_dot(code, x):
    """``L_g phi . x`` of a joint-speed row (``L_g phi = +-e_j``, code ``+-(j + 1)``)."""
    return x[code - 1] if code > 0 else -x[-code - 1]


@kernel
def _max_abs(x):
    """``max |x|``, NaN if x holds a NaN (as ``np.max(np.abs(x))``)."""
    out = 0.0
    for v in x:
        if math.isnan(v):
            return v
        out = max(out, abs(v))
    return out


@kernel
def _all_finite(x):
    for v in x:  # noqa: SIM110 (no generator expressions in hot Numba code)
        if not math.isfinite(v):
            return False
    return True


# ------------------------------------------------------------------ level 1
@kernel
def level1_rows(sh, prm, q, qdot, t, w):
    """Eqs. (22)-(28): level-1 ``phi``, ``L_g phi`` and ``sigma`` at (q, qdot, t).

    A position constraint gives ``phi = sigma + K (grad sigma . qdot + d sigma/dt)``
    and ``L_g phi = K grad sigma`` (eq. 24); an AbsoluteLimit row ``|g| - limit``
    gives ``phi = |g + K g_dot| - limit``, ``L_g phi = K sign(g + K g_dot) grad g``
    and ``sigma = |g| - limit``; a joint-speed row (eqs. 22-23) gives
    ``phi = sigma = +-qdot_j - limit`` and ``L_g phi = +-e_j``.

    Returns:
        Whether ``q``, ``qdot``, ``phi`` and ``L_g phi`` are all finite.
    """
    own = _own_rows(sh)
    sigma, phi, lg, limit = w.sigma, w.phi, w.lg, prm.limit
    n = q.shape[0]
    finite = _all_finite(qdot)
    if has_speed_rows(sh):
        for i in range(own, sh.m):
            code = sh.speed[i]
            j = abs(code) - 1
            side = 1.0 if code > 0 else -1.0
            phi[i] = side * qdot[j] - limit[i]
            sigma[i] = phi[i]
            for jj in range(n):
                lg[i, jj] = 0.0
            lg[i, j] = side
    if sh.kind == PLANAR:
        return planar_rows(sh.absolute, prm, q, qdot, not finite, w) and finite and _all_finite(q)
    puma_rows(prm.geo, q, t, own, w)
    grad, dsdt, k1 = w.grad, w.dsdt, prm.k1
    chk = 0.0  # stays 0 while every phi and L_g phi is finite (0 * inf and 0 * nan are nan)
    for i in range(own):
        g = grad[i]
        gain = condition(sh.absolute, k1, limit, i, _dot(g, qdot), dsdt[i], sigma, phi)
        chk += phi[i] * 0.0
        li = lg[i]
        for j in range(n):
            x = gain * g[j]
            li[j] = x
            chk += x * 0.0
    return finite and chk == 0.0 and _all_finite(q)


@kernel
def repeated_violation(sh, phi, phi_prev, band):
    """Eq. (42): an inequality row with ``phi > 0`` now and at the previous tick, or
    (when equalities are counted) an equality row beyond the band on both."""
    for i in range(sh.m):
        if sh.eq[i]:
            if sh.count_eq and abs(phi[i]) > band and abs(phi_prev[i]) > band:
                return True
        elif phi[i] > 0.0 and phi_prev[i] > 0.0:
            return True
    return False


@kernel
def update_speed_factor(f_ar, violated, ceiling, step):
    """Eqs. (43)-(44) under the commanded ceiling: down by ``step = Ts / tau_AR`` when
    eq. (42) fired, otherwise towards ``ceiling`` by at most ``step``, never past it."""
    if violated:
        return max(0.0, f_ar - step)
    if f_ar < ceiling:
        return min(ceiling, f_ar + step)
    return max(ceiling, f_ar - step)


# ------------------------------------------------------------------ level 2
@kernel
def reference_sample(kind, s, ts, st, w):
    """``v_ref(s)`` and its discrete-time derivatives (Appendix) into ``w.vpath``, ``w.vdot``,
    ``w.vddot``; stores ``v_ref`` and ``vdot_ref`` as the next tick's memories once used.

    The paper's paths (eqs. 54, 70) are continuous, so the reference's short-way step over
    a wrapped angle (``TrackingTask.path_step``) never applies here."""
    vpath, vdot, vddot = w.vpath, w.vdot, w.vddot
    path(kind, s, vpath)
    for r in range(vpath.shape[0]):
        vr = vpath[r]
        vd = (vr - st.v_ref_prev[r]) / ts
        vdot[r] = vd
        vddot[r] = (vd - st.vdot_ref_prev[r]) / ts
        st.v_ref_prev[r] = vr
        st.vdot_ref_prev[r] = vd


@kernel
def level2_rows(sh, prm, qdot, offset, st, w):
    """Level 2 into rows ``m:m + k`` of ``w.a``, ``w.b``, and ``e``, ``e_dot`` (eqs. 29, 39 or 35).

    Eq. (39): ``A_2 = W_2 J_pq``, ``b_2 = W_2 (vddot_ref + K_2,v e_dot + K_2,p e - Jdot_pq qdot)``;
    eq. (35) divided by ``-K_2,1`` (TrackingTask.equations): ``A_2 = W_2 J_pq``,
    ``b_2 = W_2 sign(e + K_2,1 e_dot) u_2+ / K_2,1``;
    ``e = v_ref + offset - v`` (angles wrapped), ``e_dot = vdot_ref - J_pq qdot``.
    Stores ``J_pq`` as the next tick's ``jac_prev`` once used.
    """
    sp, w2 = prm.sp, prm.w2
    ts = sp[TS]
    m, n = sh.m, sh.n
    v, jac, jp, e, edot, a, b = w.v, w.jac, st.jac_prev, w.e, w.edot, w.a, w.b
    for r in range(sh.k):
        err = (w.vpath[r] + offset[r]) - v[r]
        e[r] = wrap_angle(err) if sh.ang[r] else err
        edot[r] = w.vdot[r] - _dot(jac[r], qdot)
        if sh.l2_switching:
            for j in range(n):
                a[m + r, j] = w2[r] * jac[r, j]
                jp[r, j] = jac[r, j]
            b[m + r] = w2[r] * _sign(e[r] + sp[K21] * edot[r]) * (sp[U2P] / sp[K21])
        else:
            jdq = 0.0
            for j in range(n):
                jrj = jac[r, j]
                a[m + r, j] = w2[r] * jrj
                jdq += ((jrj - jp[r, j]) / ts) * qdot[j]
                jp[r, j] = jrj
            b[m + r] = w2[r] * ((w.vddot[r] + sp[K2V] * edot[r] + sp[K2P] * e[r]) - jdq)


# -------------------------------------------------------------- the solve
@kernel
def _enter(active, i, pred, one_at_a_time, best, best_i):
    """The entering test of row i with prediction ``pred = phi(k+1)``: if it passes zero, the
    row joins at once, or, one at a time, competes with ``(best, best_i)`` for the next place.

    Returns:
        ``(entering, best, best_i)``, entering 1 or 0 (a NaN prediction never enters).
    """
    if not pred > 0.0:
        return 0, best, best_i
    if not one_at_a_time:
        active[i] = 1.0
    elif pred > best:
        return 1, pred, i
    return 1, best, best_i


@kernel
def _amplitude(sp, sgn, drift):
    """The switching amplitude of a level-1 row (``Supervisor._amplitude``): ``u_1+``, or
    the rate ``sgn drift / Ts`` at which the drift pushes against the command where that
    is larger, up to ``max_amplitude u_1+`` (a NaN drift keeps ``u_1+``)."""
    u1p = sp[U1P]
    need = sgn * drift / sp[TS]
    if need > u1p:
        return min(need, sp[MAX_AMP] * u1p)
    return u1p


#: Which level-1 rows a solve may make active (:func:`_kept`), and so which solve of a
#: tick it is (Supervisor.tick and Supervisor._brake): the normal one, then, after a
#: safe stop, the brake below the level-1 rows that do not move, below the equalities
#: among them, and (:func:`solve_or_brake`) the pure joint-space brake.
_KEEP_ALL, _KEEP_STATIC, _KEEP_STATIC_EQ = 0, 1, 2
#: The largest float: the joint brake is held within it (``Supervisor._joint_brake``).
FLOAT_MAX = sys.float_info.max


@kernel
def _moving(sh, w, i):
    """Row ``i`` moves: a nonzero explicit time derivative (Section 6.4; the fast path's
    moving rows are the PUMA sphere's, inequalities)."""
    return i < _own_rows(sh) and w.dsdt[i] != 0.0


@kernel
def _kept(sh, w, i, keep):
    """Whether row ``i`` may be active in this solve (``Supervisor._brake``'s ``keep``):
    ``_KEEP_ALL`` every row, ``_KEEP_STATIC`` no moving row, ``_KEEP_STATIC_EQ`` the
    equalities that do not move."""
    if keep == _KEEP_ALL:
        return True
    if keep == _KEEP_STATIC_EQ and sh.eq[i] == 0:
        return False
    return not _moving(sh, w, i)


@kernel
def solve(sh, prm, qdot, brake_levels, keep, w):
    """Level 1 by sliding-mode conditioning, then the lower levels (eq. 13): ``Supervisor._solve``.

    Active rows are the equalities and the inequalities with ``phi > 0``
    (eqs. 18, 27); with "predictive" switching, equality signs come from
    ``psi`` (``w.psi``, phi(k+1) predicted with no command along the row) and
    rows whose prediction ``psi + Ts L_g phi x`` would pass zero join the
    active set until none does; if the rows so added are not met, they are
    added again one at a time, the largest prediction first (as the
    reference). The lower levels are level 2 (rows
    ``m:m + k``) and level 3 (eq. 40), or with ``brake_levels`` the brake
    ``qddot = -k qdot``; ``keep`` says which rows may be active (:func:`_kept`).

    Returns:
        ``max |A_1 x - b_1|`` over the active rows; ``w.qddot`` holds x,
        ``w.active`` the active set (0/1), ``w.amp`` the largest switching
        amplitude of an active row (multiples of u_1+, ``Supervisor._solve``).
    """
    sp, eq = prm.sp, sh.eq
    m, n, k = sh.m, sh.n, sh.k
    phi, psi, sgn, active, lg, a, b = w.phi, w.psi, w.sgn, w.active, w.lg, w.a, w.b
    for i in range(m):
        if eq[i] == 0:
            sgn[i] = 1.0
        else:
            sgn[i] = _sign(psi[i]) if sh.predictive else _sign(phi[i])
    lev, lams = w.levels, w.lams
    low = m + k
    gain = -sp[BRAKE] if brake_levels else -sp[K3]
    for i in range(n):
        b[low + i] = gain * qdot[i]
    lams[0] = sp[LAM1]
    if brake_levels:
        lev[1, 0], lev[1, 1], lev[1, 2] = low, low + n, 1
        lams[1] = sp[LAM2]  # the reference's damping of the level below 1
        nlev = 2
    else:
        lev[1, 0], lev[1, 1], lev[1, 2] = m, low, 0
        lev[2, 0], lev[2, 1], lev[2, 2] = low, low + n, 1
        lams[1] = sp[LAM2]
        lams[2] = sp[LAM3]
        nlev = 3
    x = w.qddot
    u1p, ts = sp[U1P], sp[TS]
    # Predictive switching: a first pass adds every entering row at once; if that set is
    # not met, a second pass adds them one at a time, the largest prediction first.
    residual = 0.0
    several = False  # the first pass added two rows at once (else the second would repeat it)
    peak = u1p
    for one_at_a_time in (False, True):
        for i in range(m):
            allowed = _kept(sh, w, i, keep)
            active[i] = 1.0 if allowed and (eq[i] != 0 or phi[i] > 0.0) else 0.0
        while True:
            m1 = 0
            peak = u1p  # the largest amplitude of the rows in this solve
            for i in range(m):  # A_1 = L_g phi, b_1 = -u_1+ sign (eqs. 19, 27)
                if active[i] != 0.0:
                    for j in range(n):
                        a[m1, j] = lg[i, j]
                    amp = _amplitude(sp, sgn[i], psi[i] - phi[i])
                    peak = max(peak, amp)
                    b[m1] = -amp * sgn[i]
                    m1 += 1
            lev[0, 0], lev[0, 1], lev[0, 2] = 0, m1, 0
            priority_solve(a, b, lev, nlev, lams, sp[RTOL], x, w.ranks, w.solve, False, True)
            if not sh.predictive:
                break
            entering = 0
            best, best_i = 0.0, -1
            for i in range(_own_rows(sh)):
                if active[i] == 0.0 and _kept(sh, w, i, keep):
                    hit, best, best_i = _enter(active, i, psi[i] + ts * _dot(lg[i], x), one_at_a_time, best, best_i)
                    entering += hit
            if has_speed_rows(sh):
                for i in range(sh.m_task, m):  # joint-speed rows (inequalities): L_g phi = +-e_j
                    if active[i] == 0.0 and _kept(sh, w, i, keep):
                        pred = psi[i] + ts * _speed_row_dot(sh.speed[i], x)
                        hit, best, best_i = _enter(active, i, pred, one_at_a_time, best, best_i)
                        entering += hit
            if entering == 0:
                break
            several = several or entering > 1
            if one_at_a_time:
                active[best_i] = 1.0
        residual = 0.0
        for i in range(m1):
            residual = max(residual, abs(_dot(a[i], x) - b[i]))
        if not sh.predictive or residual <= sp[L1_TOL] * u1p or not several:
            break
    w.amp[0] = peak / u1p  # the last solve's rows are the final active set
    return residual


@kernel
def solve_or_brake(sh, prm, qdot, aborted, st, w):
    """The solve of a finite tick, the safe-stop check and the brake (Section 5.3.1).

    Not aborted: the normal solve; if level 1 is not met (:func:`abort_reason`)
    the stop latches. Aborted (before or now): the brake manoeuvre
    ``qddot = -k qdot`` below as much of level 1 as can still be met
    (``Supervisor._brake``): the rows that do not move, else the equalities among
    them, else none.
    One loop with one call of :func:`solve`, so the kernel holds one copy of it.

    Returns:
        ``max |A_1 x - b_1|`` of the last solve.
    """
    sp = prm.sp
    tol = sp[L1_TOL] * sp[U1P]
    keep = _KEEP_STATIC if aborted else _KEEP_ALL
    while True:
        residual = solve(sh, prm, qdot, keep != _KEEP_ALL, keep, w)
        if keep == _KEEP_ALL:
            reason = abort_reason(sh, sp, w.phi, residual)
            if reason == REASON_NONE:
                return residual
            st.aborted[0] = 1.0
            st.reason[0] = reason
            stop_rows(sh, sp, reason, w, st.stop_rows)
            keep = _KEEP_STATIC
        elif residual <= tol:
            return residual
        elif keep == _KEEP_STATIC:
            keep = _KEEP_STATIC_EQ
        else:
            for j in range(sh.n):
                w.qddot[j] = -sp[BRAKE] * qdot[j]
            for i in range(sh.m):
                w.active[i] = 1.0 if sh.eq[i] != 0 or w.phi[i] > 0.0 else 0.0
            w.amp[0] = 1.0  # no level-1 row in the command
            return residual


@kernel
def joint_brake(sp, qdot, qddot):
    """``qddot = -k qdot`` on the finite joint speeds, zero on the others, held within the
    largest float (``Supervisor._joint_brake``)."""
    for j in range(qdot.shape[0]):
        qj = qdot[j]
        qddot[j] = min(max(-sp[BRAKE] * (qj if math.isfinite(qj) else 0.0), -FLOAT_MAX), FLOAT_MAX)


@kernel
def abort_reason(sh, sp, phi, residual):
    """Section 5.3.1: why the level 1 of a finite tick is not met
    (``Supervisor._abort_reason``), or REASON_NONE."""
    if residual > sp[L1_TOL] * sp[U1P]:
        return REASON_LEVEL1
    for i in range(sh.m):
        excess = abs(phi[i]) if sh.eq[i] else phi[i]
        if excess > sp[MAX_EXC]:
            return REASON_EXCURSION
    return REASON_NONE


@kernel
def stop_rows(sh, sp, reason, w, out):
    """The level-1 rows behind a stop of ``reason`` into ``out`` (m, 0/1;
    ``Supervisor._stop_cause``): for REASON_LEVEL1 the active set of the solve that missed
    level 1 (``w.active`` before the brake's solve), for REASON_EXCURSION the rows beyond the
    excursion limit, for REASON_NONFINITE the rows whose phi or L_g phi is not finite."""
    n = w.lg.shape[1]
    for i in range(sh.m):
        if reason == REASON_LEVEL1:
            hit = w.active[i] != 0.0
        elif reason == REASON_EXCURSION:
            hit = (abs(w.phi[i]) if sh.eq[i] else w.phi[i]) > sp[MAX_EXC]
        else:
            hit = not math.isfinite(w.phi[i])
            for j in range(n):
                hit = hit or not math.isfinite(w.lg[i, j])
        out[i] = 1.0 if hit else 0.0


# ------------------------------------------------------------------- tick
@kernel
def tick(sh, prm, st, speed, offset, w):
    """One supervisor tick (``Supervisor.tick``), without the plant.

    Reads ``st.q``, ``st.qdot`` and the memories; updates the memories,
    ``t``, ``s``, ``f_ar`` and the abort latch in place.

    Args:
        sh, prm, st: :class:`~tpsm_envs.fast.views.Shared`, ``Params``, ``State``.
        speed: Commanded path speed, the ceiling of ``f_AR`` (fraction of ``sdot_max``).
        offset: Level-2 set-point offset, shape (k,).
        w: :class:`~tpsm_envs.fast.views.Work`; on return holds the tick's
            ``qddot``, ``phi``, ``sigma``, ``active``, ``e``, ``edot``.

    Returns:
        ``(u_ar, sdot)``: eq. (42)'s decision and the path speed that moved s.
    """
    sp = prm.sp
    ts = sp[TS]
    q, qdot, phi = st.q, st.qdot, w.phi
    finite = level1_rows(sh, prm, q, qdot, st.t[0], w)

    # Eqs. (42)-(44): speed auto-regulation under the commanded ceiling, then s.
    violated = repeated_violation(sh, phi, st.phi_prev, sp[BAND_AR])
    u_ar = -1.0 if violated else 1.0
    aborted = st.aborted[0] != 0.0
    f_ar = update_speed_factor(st.f_ar[0], violated and sh.autoreg, speed, ts / sp[TAU_AR])
    if aborted or not finite:
        f_ar = 0.0
    sdot = f_ar * sp[SDOT_MAX]
    s = min(st.s[0] + ts * sdot, sp[S_END])
    st.s[0] = s

    reference_sample(sh.kind, s, ts, st, w)
    level2_rows(sh, prm, qdot, offset, st, w)
    qddot = w.qddot
    if finite:
        for i in range(sh.m):  # phi + drift (predictive switching)
            w.psi[i] = phi[i] + (phi[i] - st.phi_prev[i] - ts * st.lgx_prev[i])
        solve_or_brake(sh, prm, qdot, aborted, st, w)
    else:
        joint_brake(sp, qdot, qddot)
        w.amp[0] = 1.0
        for i in range(sh.m):  # eq | nan_to_num(phi) > 0
            w.active[i] = 1.0 if sh.eq[i] != 0 or (not math.isnan(phi[i]) and phi[i] > 0.0) else 0.0
    if not (finite and _all_finite(qddot)):
        # Non-finite rows, or a non-finite command from a non-finite memory: the
        # stop latches (Section 5.3.1) and the command never reaches the joints.
        if st.aborted[0] == 0.0:
            st.aborted[0] = 1.0
            st.reason[0] = REASON_NONFINITE
            stop_rows(sh, sp, REASON_NONFINITE, w, st.stop_rows)
        joint_brake(sp, qdot, qddot)
        w.amp[0] = 1.0
    if st.aborted[0] != 0.0:
        f_ar = 0.0

    st.f_ar[0] = f_ar
    for i in range(sh.m):
        st.phi_prev[i] = phi[i]
    if not finite:
        for i in range(_own_rows(sh)):
            st.lgx_prev[i] = 0.0
    elif sh.kind == PLANAR:
        planar_row_dots(w.lg, qddot, not _all_finite(qddot), st.lgx_prev)
    else:
        for i in range(_own_rows(sh)):
            st.lgx_prev[i] = _dot(w.lg[i], qddot)
    if has_speed_rows(sh):
        for i in range(sh.m_task, sh.m):
            st.lgx_prev[i] = _speed_row_dot(sh.speed[i], qddot) if finite else 0.0
    # (v_ref_prev, vdot_ref_prev and jac_prev are stored by reference_sample and level2_rows.)
    for j in range(sh.n):
        st.qddot_prev[j] = qddot[j]
    st.t[0] += ts
    st.ticks[0] += 1.0
    return u_ar, sdot


@kernel
def plant(prm, t, q, qdot, qddot):
    """Eqs. (5), (21): exact zero-order hold of ``qddot_c + d_c`` over ``Ts``,
    ``d_c,j = amplitude_j sin(omega_j t + phase_j)``."""
    ts = prm.sp[TS]
    dist = prm.dist
    disturbed = prm.sp[HAS_DIST] != 0.0
    for j in range(q.shape[0]):
        acc = qddot[j]
        if disturbed:
            acc = acc + dist[0, j] * math.sin(dist[1, j] * t + dist[2, j])
        q[j] = q[j] + ts * qdot[j] + (0.5 * ts * ts) * acc
        qdot[j] = qdot[j] + ts * acc


# ------------------------------------------------------------ the summary
@kernel
def _start_summary(sh, st, o):
    """A fresh :class:`~tpsm_envs.engine.StepSummary` (``ReferenceEngine.run``'s start values)."""
    o.ticks[0] = 0.0
    o.n_int[0] = 0.0
    o.s0[0] = st.s[0]
    o.f_ar_min[0] = st.f_ar[0]
    o.regulated[0] = 0.0
    o.max_excess[0] = 0.0
    o.max_sigma_ineq[0] = -math.inf
    o.max_abs_sigma_eq[0] = 0.0
    o.e_sq_sum[0] = 0.0
    o.max_abs_qdot[0] = 0.0
    o.peak_amplitude[0] = 1.0
    for i in range(sh.m):
        o.active[i] = 0.0
        o.active_last[i] = 0.0
        o.phi[i] = st.phi_last[i]
        o.sigma[i] = 0.0
    for r in range(sh.k):
        o.e[r] = 0.0
        o.edot[r] = 0.0


@kernel
def _add_to_summary(sh, prm, st, w, u_ar, o):
    """Account one tick (after the plant) in the summary: counts, sums and extrema (its
    last-tick values are copied once per call, :func:`_last_tick_to_summary`)."""
    eq = sh.eq
    o.ticks[0] += 1.0
    o.f_ar_min[0] = min(o.f_ar_min[0], st.f_ar[0])
    if u_ar < 0:
        o.regulated[0] = 1.0
    intervened = False
    mag = -math.inf
    sig_in = -math.inf
    sig_eq = -math.inf
    any_in = False
    any_eq = False
    if has_speed_rows(sh):
        for i in range(sh.m_task, sh.m):  # joint-speed rows: inequalities with sigma = phi
            any_in = True
            if w.active[i] != 0.0:
                o.active[i] = 1.0
                intervened = True
            pv = w.phi[i]
            mag = pv if (math.isnan(pv) or math.isnan(mag)) else max(mag, pv)
        sig_in = mag
    for i in range(_own_rows(sh)):
        act = w.active[i]
        if act != 0.0:
            o.active[i] = 1.0
        pv = abs(w.phi[i]) if eq[i] else w.phi[i]
        mag = pv if (math.isnan(pv) or math.isnan(mag)) else max(mag, pv)
        sg = w.sigma[i]
        if eq[i]:
            any_eq = True
            sg = abs(sg)
            sig_eq = sg if (math.isnan(sg) or math.isnan(sig_eq)) else max(sig_eq, sg)
        else:
            any_in = True
            intervened = intervened or act != 0.0
            sig_in = sg if (math.isnan(sg) or math.isnan(sig_in)) else max(sig_in, sg)
    if intervened:
        o.n_int[0] += 1.0
    excess = mag - prm.sp[BAND_SUMMARY]
    if excess > o.max_excess[0]:
        o.max_excess[0] = excess
    if any_in and sig_in > o.max_sigma_ineq[0]:
        o.max_sigma_ineq[0] = sig_in
    if any_eq and sig_eq > o.max_abs_sigma_eq[0]:
        o.max_abs_sigma_eq[0] = sig_eq
    esq = 0.0
    for r in range(sh.k):
        esq += prm.w2[r] * (w.e[r] * w.e[r])
    o.e_sq_sum[0] += esq
    qd = 0.0  # max |qdot|, inf if one is not finite (one pass)
    for v in st.qdot:
        if not math.isfinite(v):
            qd = math.inf
            break
        qd = max(qd, abs(v))
    if qd > o.max_abs_qdot[0]:
        o.max_abs_qdot[0] = qd
    if w.amp[0] > o.peak_amplitude[0]:
        o.peak_amplitude[0] = w.amp[0]


@kernel
def _last_tick_to_summary(sh, w, o):
    """The last tick's ``active``, ``phi``, ``sigma``, ``e``, ``e_dot`` into the summary
    (once per call, not per tick: ``w`` still holds them)."""
    for i in range(sh.m):
        o.active_last[i] = w.active[i]
        o.phi[i] = w.phi[i]
        o.sigma[i] = w.sigma[i]
    for r in range(sh.k):
        o.e[r] = w.e[r]
        o.edot[r] = w.edot[r]


@kernel
def _end_summary(st, o, finished, stopped):
    done = o.ticks[0]
    for i in range(st.phi_last.shape[0]):
        st.phi_last[i] = o.phi[i]
    o.t[0] = st.t[0]
    o.s[0] = st.s[0]
    o.ds[0] = st.s[0] - o.s0[0]
    o.f_ar[0] = st.f_ar[0]
    o.intervention[0] = o.n_int[0] / done if done else 0.0
    if not done:
        o.max_sigma_ineq[0] = math.nan
    o.aborted[0] = st.aborted[0]
    o.reason[0] = st.reason[0]
    o.finished[0] = 1.0 if finished else 0.0
    o.stopped[0] = 1.0 if stopped else 0.0


@kernel
def _record(ix, rec, t, st, w, u_ar, sdot):
    """One row of the per-tick record (:class:`~tpsm_envs.engine.Recorder` fields)."""
    rec[ix[R_T]] = t
    for j in range(st.q.shape[0]):
        rec[ix[R_Q] + j] = st.q[j]
        rec[ix[R_QDOT] + j] = st.qdot[j]
        rec[ix[R_QDDOT] + j] = w.qddot[j]
    rec[ix[R_S]] = st.s[0]
    rec[ix[R_SDOT]] = sdot
    rec[ix[R_FAR]] = st.f_ar[0]
    rec[ix[R_UAR]] = u_ar
    for r in range(w.e.shape[0]):
        rec[ix[R_E] + r] = w.e[r]
        rec[ix[R_EDOT] + r] = w.edot[r]
    for i in range(w.phi.shape[0]):
        rec[ix[R_PHI] + i] = w.phi[i]
        rec[ix[R_SIGMA] + i] = w.sigma[i]
        rec[ix[R_ACTIVE] + i] = w.active[i]
    rec[ix[R_ABORTED]] = st.aborted[0]
    rec[ix[R_AMP]] = w.amp[0]


# -------------------------------------------------------------- run loop
@kernel
def _advance(ix, sh, prm, st, speed, offset, w, o, rec, ticks, until_stopped, fresh):
    """Up to ``ticks`` ticks of one copy (``ReferenceEngine.run``)."""
    sp = prm.sp
    s_end, stop_speed = sp[S_END], sp[STOP_SPEED]
    if fresh:
        _start_summary(sh, st, o)
        finished = st.s[0] >= s_end
        stopped = st.aborted[0] != 0.0 and _max_abs(st.qdot) < stop_speed
    else:  # a continued call: where the previous one ended
        finished = o.finished[0] != 0.0
        stopped = o.stopped[0] != 0.0
    recording = rec.shape[0] > 0
    ticked = False
    for done in range(ticks):
        if finished or stopped:
            break
        ticked = True
        t = st.t[0]
        was_aborted = st.aborted[0] != 0.0
        u_ar, sdot = tick(sh, prm, st, speed, offset, w)
        if recording:
            _record(ix, rec[done], t, st, w, u_ar, sdot)
        plant(prm, t, st.q, st.qdot, w.qddot)
        _add_to_summary(sh, prm, st, w, u_ar, o)
        finished = st.s[0] >= s_end
        if st.aborted[0] != 0.0:
            stopped = (not _all_finite(st.qdot)) or _max_abs(st.qdot) < stop_speed
            if not until_stopped and not was_aborted:
                break
    if ticked:
        _last_tick_to_summary(sh, w, o)
    _end_summary(st, o, finished, stopped)


@kernel
def run(par, ix, st, cmd, out, buf, rec, ticks, until_stopped, fresh, variant):
    """Advance every copy up to ``ticks`` ticks (``ReferenceEngine.run``, per copy).

    Args:
        par: Parameter rows, shape (B, SIZE_PAR).
        ix: The index table (:class:`~tpsm_envs.fast.layout.Layout`).
        st: State rows, shape (B, SIZE_ST); updated.
        cmd: Command rows, shape (B, 1 + k): the path speed (the ceiling of
            f_AR, fraction of ``sdot_max``) and the level-2 set-point offset.
        out: Summary rows, shape (B, SIZE_OUT); written (continued unless ``fresh``).
        buf: The work buffer, shape (SIZE_WORK,).
        rec: Per-tick record rows of copy 0, shape (>= ticks, SIZE_REC), or
            (0, SIZE_REC) for none; row i is this call's tick i.
        ticks: Most ticks per copy.
        until_stopped: Keep braking after a safe stop latches.
        fresh: Start new summaries (else continue those in ``out``, for a
            call split in chunks).
        variant: The kernel variant (:data:`~tpsm_envs.fast.layout.LEAN`: no
            joint-speed rows, or ``SPEED_ROWS``); each is its own compilation.
    """
    sh = views.shared(ix, variant)
    w = views.work(buf, ix)
    for c in range(st.shape[0]):
        prm = views.params(par[c], ix)
        state = views.state(st[c], ix)
        o = views.summary(out[c], ix)
        command = cmd[c]
        _advance(ix, sh, prm, state, command[0], command[1:], w, o, rec, ticks, until_stopped, fresh)
