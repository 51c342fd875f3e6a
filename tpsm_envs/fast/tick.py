"""The compiled supervisor tick plus plant, and the run loop over many ticks and copies.

Line by line the same method as :meth:`tpsm_envs.supervisor.Supervisor.tick`
(the specification) and :meth:`tpsm_envs.engine.ReferenceEngine.run`:

1. level-1 rows ``phi = sigma + K_1 (grad sigma qdot + d sigma/dt)``,
   ``L_g phi = K_1 grad sigma`` (eqs. 24-28);
2. speed auto-regulation (eqs. 42-44, equalities counted by the band) and s;
3. the path and its discrete derivatives, ``Jdot_pq`` by differences;
4. level 1 with "predictive" or "current" switching and the row-adding loop,
   level 2 (eq. 39, or eq. 35 in "switching" mode), level 3 (eq. 40), the
   priority solve (eq. 13) with per-level damping (eq. 14);
5. the safe stop of Section 5.3.1 (abort reasons, brake);
6. the double-integrator plant (eqs. 5, 21, exact zero-order hold) with the
   sinusoidal disturbance ``d_c``.

Everything a tick touches is preallocated once per :func:`run_batch` call.
"""

from __future__ import annotations

import math

import numpy as np

from tpsm_envs.fast._jit import inline_kernel, kernel
from tpsm_envs.fast.layout import (
    AUTOREG,
    BAND_AR,
    BAND_SUMMARY,
    BRAKE,
    COUNT_EQ,
    K2P,
    K2V,
    K3,
    K21,
    KIND,
    L1_TOL,
    L2_SWITCHING,
    LAM1,
    LAM2,
    LAM3,
    MAX_EXC,
    PLANAR,
    PREDICTIVE,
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
    Kinematics,
    Work,
)
from tpsm_envs.fast.linalg import make_solve_work, priority_solve
from tpsm_envs.fast.scenarios import evaluate, path, wrap_angle

__all__ = ["make_work", "run_batch", "tick"]


@inline_kernel
def _sign(x):
    """``np.sign`` of a float (0 at 0)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


@kernel
def make_work(kind, n, m, k):
    """The per-tick scratch :class:`~tpsm_envs.fast.layout.Work` of a scenario."""
    if kind == PLANAR:
        kin = Kinematics(
            np.zeros((6, 2)),
            np.zeros((6, 2, n)),
            np.zeros((0, 0, 0, 0)),
            np.zeros((0, 0, 0)),
            np.zeros((0, 0)),
            np.zeros((0, 0, 0)),
            np.zeros((0, 0, 0)),
            np.zeros((0, 0, 0)),
        )
    else:
        kin = Kinematics(
            np.zeros((0, 0)),
            np.zeros((0, 0, 0)),
            np.zeros((2, 6, 3, 4)),
            np.zeros((2, 3, 4)),
            np.zeros((2, 3)),
            np.zeros((2, 3, 6)),
            np.zeros((2, 3, 6)),
            np.zeros((3, 3, n)),
        )
    rows = m + k + n
    a = np.zeros((rows, n))
    for i in range(n):
        a[m + k + i, i] = 1.0  # level 3 (eq. 40) and the brake: A = I
    return Work(
        np.zeros(m),
        np.zeros((m, n)),
        np.zeros(m),
        np.zeros(m),
        np.zeros((m, n)),
        np.zeros(k),
        np.zeros((k, n)),
        np.zeros(k),
        np.zeros(k),
        np.zeros(k),
        np.zeros(k),
        np.zeros(k),
        np.zeros(n),
        np.zeros(m, dtype=np.bool_),
        np.zeros(m),
        np.zeros(m),
        a,
        np.zeros(rows),
        np.zeros((3, 3), dtype=np.int64),
        np.zeros(3),
        np.zeros(3, dtype=np.int64),
        kin,
        make_solve_work(rows, n),
    )


@inline_kernel
def _solve(sp, flags, eq, w, qdot, brake):
    """Level 1 by sliding-mode conditioning, then the lower levels (eq. 13).

    Mirrors ``Supervisor._solve``: active rows are the equalities and the
    inequalities with ``phi > 0``; with "predictive" switching, equality signs
    come from ``psi = phi + drift`` (``w.psi``, phi(k+1) predicted with no command along the row) and
    rows whose prediction ``psi + Ts L_g phi x`` would pass zero join the
    active set until none does. The lower levels are level 2 and level 3, or
    the brake ``qddot = -k qdot`` (``brake``).

    Returns:
        ``max |A_1 x - b_1|`` over the active rows; ``w.qddot`` holds x,
        ``w.active`` the active set, ``w.ranks`` the rank per level.
    """
    m, n = w.lg.shape
    k = w.v.shape[0]
    ts = sp[TS]
    u1p = sp[U1P]
    predictive = flags[PREDICTIVE] == 1
    lg, phi, psi, sgn, active = w.lg, w.phi, w.psi, w.sgn, w.active
    for i in range(m):
        active[i] = eq[i] or phi[i] > 0.0
        sgn[i] = (_sign(psi[i]) if predictive else _sign(phi[i])) if eq[i] else 1.0
    a, b, lev, lams = w.a, w.b, w.starts, w.lams
    gain = -sp[BRAKE] if brake else -sp[K3]
    for i in range(n):
        b[m + k + i] = gain * qdot[i]
    lams[0] = sp[LAM1]
    lams[1] = sp[LAM2]
    lams[2] = sp[LAM3]
    if brake:
        lev[1, 0], lev[1, 1], lev[1, 2] = m + k, m + k + n, 1
        nlev = 2
    else:
        lev[1, 0], lev[1, 1], lev[1, 2] = m, m + k, 0
        lev[2, 0], lev[2, 1], lev[2, 2] = m + k, m + k + n, 1
        nlev = 3
    x = w.qddot
    while True:
        m1 = 0
        for i in range(m):
            if active[i]:
                for j in range(n):
                    a[m1, j] = lg[i, j]
                b[m1] = -u1p * sgn[i]
                m1 += 1
        lev[0, 0], lev[0, 1] = 0, m1
        priority_solve(a, b, lev, nlev, lams, sp[RTOL], x, w.ranks, w.solve, False)
        if not predictive:
            break
        entering = False
        for i in range(m):
            if not active[i]:
                acc = 0.0
                for j in range(n):
                    acc += lg[i, j] * x[j]
                if psi[i] + ts * acc > 0.0:
                    active[i] = True
                    entering = True
        if not entering:
            break
    residual = 0.0
    for i in range(m1):
        acc = 0.0
        for j in range(n):
            acc += a[i, j] * x[j]
        residual = max(residual, abs(acc - b[i]))
    return residual


@inline_kernel
def _abort_reason(sp, eq, phi, finite, residual):
    """Section 5.3.1: why level 1 is not met (``Supervisor._abort_reason``), or REASON_NONE."""
    if not finite:
        return REASON_NONFINITE
    if residual > sp[L1_TOL] * sp[U1P]:
        return REASON_LEVEL1
    for i in range(phi.shape[0]):
        excess = abs(phi[i]) if eq[i] else phi[i]
        if excess > sp[MAX_EXC]:
            return REASON_EXCURSION
    return REASON_NONE


@inline_kernel
def tick(c, prm, st, speed, offset, w):
    """One supervisor tick of copy c (``Supervisor.tick``), without the plant.

    Reads ``st.q[c]``, ``st.qdot[c]`` and the memories, updates the memories,
    ``t``, ``s``, ``f_ar`` and the abort latch in place.

    Args:
        c: Copy index.
        prm: :class:`~tpsm_envs.fast.layout.Params`.
        st: :class:`~tpsm_envs.fast.layout.State`.
        speed: Commanded path speed, fraction of ``sdot_max``.
        offset: Level-2 set-point offset, shape (k,).
        w: :class:`~tpsm_envs.fast.layout.Work`; on return holds the tick's
            ``qddot``, ``phi``, ``sigma``, ``active``, ``e``, ``edot``.

    Returns:
        ``(u_ar, sdot)``: eq. (42)'s decision and the reported path speed.
    """
    sp = prm.sp[c]
    flags = prm.flags
    eq = prm.equality
    k1 = prm.k1[c]
    w2 = prm.w2[c]
    ang = prm.angular
    kind = flags[KIND]
    ts = sp[TS]
    q = st.q[c]
    qdot = st.qdot[c]
    m, n = w.lg.shape
    k = w.v.shape[0]
    evaluate(kind, prm.geo[c], q, st.t[c], w)
    sigma, grad, dsdt, phi, lg = w.sigma, w.grad, w.dsdt, w.phi, w.lg
    finite = True
    for j in range(n):
        finite = finite and math.isfinite(qdot[j])
    for i in range(m):
        rate = 0.0
        for j in range(n):
            rate += grad[i, j] * qdot[j]
            lg[i, j] = k1[i] * grad[i, j]
            finite = finite and math.isfinite(lg[i, j])
        phi[i] = sigma[i] + k1[i] * (rate + dsdt[i])
        finite = finite and math.isfinite(phi[i])

    # Eqs. (42)-(44): speed auto-regulation, then the path parameter.
    phi_prev = st.phi_prev[c]
    band = sp[BAND_AR]
    violated = False
    for i in range(m):
        if eq[i]:
            if flags[COUNT_EQ] == 1 and abs(phi[i]) > band and abs(phi_prev[i]) > band:
                violated = True
        elif phi[i] > 0.0 and phi_prev[i] > 0.0:
            violated = True
    u_ar = -1.0 if violated else 1.0
    f_ar = min(1.0, max(0.0, st.f_ar[c] + (ts / sp[TAU_AR]) * u_ar)) if flags[AUTOREG] == 1 else 1.0
    aborted = st.aborted[c]
    if aborted or not finite:
        f_ar = 0.0
    sdot = f_ar * speed * sp[SDOT_MAX]
    s = min(st.s[c] + ts * sdot, sp[S_END])
    st.s[c] = s

    # Reference and its discrete-time derivatives (Appendix).
    vpath, vdot, vddot = w.vpath, w.vdot, w.vddot
    path(kind, s, vpath)
    vrp = st.v_ref_prev[c]
    vdp = st.vdot_ref_prev[c]
    for r in range(k):
        vdot[r] = (vpath[r] - vrp[r]) / ts
        vddot[r] = (vdot[r] - vdp[r]) / ts

    # Level 2: eq. (39), or eq. (35) in "switching" mode.
    v, jac, e, edot = w.v, w.jac, w.e, w.edot
    jp = st.jac_prev[c]
    a, b = w.a, w.b
    kp, kv = sp[K2P], sp[K2V]
    switching = flags[L2_SWITCHING] == 1
    for r in range(k):
        err = (vpath[r] + offset[r]) - v[r]
        e[r] = wrap_angle(err) if ang[r] else err
        jq = 0.0
        jdq = 0.0
        for j in range(n):
            jq += jac[r, j] * qdot[j]
            jdq += ((jac[r, j] - jp[r, j]) / ts) * qdot[j]
        edot[r] = vdot[r] - jq
        if switching:
            scale = -sp[K21] * w2[r]
            for j in range(n):
                a[m + r, j] = scale * jac[r, j]
            b[m + r] = -w2[r] * _sign(e[r] + sp[K21] * edot[r]) * sp[U2P]
        else:
            for j in range(n):
                a[m + r, j] = w2[r] * jac[r, j]
            b[m + r] = w2[r] * ((vddot[r] + kv * edot[r] + kp * e[r]) - jdq)

    qddot, active = w.qddot, w.active
    if finite:
        lgx = st.lgx_prev[c]
        for i in range(m):
            w.psi[i] = phi[i] + (phi[i] - phi_prev[i] - ts * lgx[i])  # phi + drift
    # The solve, and after a new safe stop (Section 5.3.1) the solve of the brake.
    brake = aborted
    check = not aborted
    while True:
        if finite:
            residual = _solve(sp, flags, eq, w, qdot, brake)
        else:
            for j in range(n):
                qj = qdot[j]
                if math.isnan(qj):
                    qj = 0.0
                elif math.isinf(qj):
                    qj = 1.7976931348623157e308 if qj > 0 else -1.7976931348623157e308
                qddot[j] = -sp[BRAKE] * qj
            for i in range(m):
                active[i] = eq[i] or (not math.isnan(phi[i]) and phi[i] > 0.0)
            residual = math.inf
        if not check:
            break
        check = False
        reason = _abort_reason(sp, eq, phi, finite, residual)
        if reason == REASON_NONE:
            break
        st.aborted[c] = True
        st.reason[c] = reason
        f_ar = 0.0
        if not finite:
            break
        brake = True

    st.f_ar[c] = f_ar
    lgx = st.lgx_prev[c]
    for i in range(m):
        phi_prev[i] = phi[i]
        acc = 0.0
        if finite:
            for j in range(n):
                acc += lg[i, j] * qddot[j]
        lgx[i] = acc
    for r in range(k):
        vrp[r] = vpath[r]
        vdp[r] = vdot[r]
        for j in range(n):
            jp[r, j] = jac[r, j]
    for j in range(n):
        st.qddot_prev[c, j] = qddot[j]
    st.t[c] += ts
    st.ticks[c] += 1
    return u_ar, (0.0 if st.aborted[c] else sdot)


@inline_kernel
def _max_abs(x):
    """``max |x|``, NaN if x holds a NaN (as ``np.max(np.abs(x))``)."""
    out = 0.0
    for v in x:
        if math.isnan(v):
            return v
        out = max(out, abs(v))
    return out


@inline_kernel
def _all_finite(x):
    for v in x:  # noqa: SIM110 (no generator expressions in hot Numba code)
        if not math.isfinite(v):
            return False
    return True


@kernel
def run_batch(prm, st, ticks, speed, offset, until_stopped, out, rec, rec_start):
    """Advance every copy up to ``ticks`` ticks (``ReferenceEngine.run``, per copy).

    Args:
        prm: :class:`~tpsm_envs.fast.layout.Params` of B copies.
        st: :class:`~tpsm_envs.fast.layout.State` of B copies (updated).
        ticks: Most ticks per copy.
        speed: Commanded path speed per copy, shape (B,).
        offset: Level-2 set-point offset per copy, shape (B, k).
        until_stopped: Keep braking after a safe stop latches.
        out: :class:`~tpsm_envs.fast.layout.Summary` of B copies (written).
        rec: :class:`~tpsm_envs.fast.layout.Record` for copy 0, or one with
            zero rows (no recording).
        rec_start: Row of ``rec`` the first tick goes to.
    """
    n_copies, n = st.q.shape
    m = st.phi_prev.shape[1]
    k = st.v_ref_prev.shape[1]
    kind = prm.flags[KIND]
    eq = prm.equality
    w = make_work(kind, n, m, k)
    recording = rec.t.shape[0] > 0
    for c in range(n_copies):
        sp = prm.sp[c]
        ts = sp[TS]
        s_end = sp[S_END]
        stop_speed = sp[STOP_SPEED]
        band = sp[BAND_SUMMARY]
        w2 = prm.w2[c]
        dist = prm.dist[c]
        q = st.q[c]
        qdot = st.qdot[c]
        s0 = st.s[c]
        f_min = st.f_ar[c]
        regulated = False
        for i in range(m):
            out.active[c, i] = False
            out.active_last[c, i] = False
            out.phi[c, i] = st.phi_last[c, i]
            out.sigma[c, i] = 0.0
        for r in range(k):
            out.e[c, r] = 0.0
            out.edot[c, r] = 0.0
        n_int = 0
        max_excess = 0.0
        max_sig_in = -math.inf
        max_sig_eq = 0.0
        e_sq = 0.0
        max_qd = 0.0
        done = 0
        finished = st.s[c] >= s_end
        stopped = st.aborted[c] and _max_abs(qdot) < stop_speed
        for _ in range(ticks):
            if finished or stopped:
                break
            t = st.t[c]
            was_aborted = st.aborted[c]
            u_ar, sdot = tick(c, prm, st, speed[c], offset[c], w)
            if recording:
                i = rec_start + done
                rec.t[i] = t
                for j in range(n):
                    rec.q[i, j] = q[j]
                    rec.qdot[i, j] = qdot[j]
                    rec.qddot[i, j] = w.qddot[j]
                rec.s[i] = st.s[c]
                rec.sdot[i] = sdot
                rec.f_ar[i] = st.f_ar[c]
                rec.u_ar[i] = u_ar
                for r in range(k):
                    rec.e[i, r] = w.e[r]
                    rec.edot[i, r] = w.edot[r]
                for r in range(m):
                    rec.phi[i, r] = w.phi[r]
                    rec.sigma[i, r] = w.sigma[r]
                    rec.active[i, r] = w.active[r]
                rec.aborted[i] = st.aborted[c]
            # The plant, eqs. (5), (21): exact zero-order hold with d_c.
            for j in range(n):
                acc = w.qddot[j]
                if prm.has_dist[c]:
                    acc = acc + dist[0, j] * math.sin(dist[1, j] * t + dist[2, j])
                q[j] = q[j] + ts * qdot[j] + (0.5 * ts * ts) * acc
                qdot[j] = qdot[j] + ts * acc
            done += 1
            # The step summary.
            f_min = min(f_min, st.f_ar[c])
            regulated = regulated or u_ar < 0
            intervened = False
            mag = -math.inf
            sig_in = -math.inf
            sig_eq = -math.inf
            any_in = False
            any_eq = False
            for i in range(m):
                act = w.active[i]
                out.active[c, i] = out.active[c, i] or act
                out.active_last[c, i] = act
                out.phi[c, i] = w.phi[i]
                out.sigma[c, i] = w.sigma[i]
                pv = abs(w.phi[i]) if eq[i] else w.phi[i]
                mag = pv if (math.isnan(pv) or math.isnan(mag)) else max(mag, pv)
                sg = w.sigma[i]
                if eq[i]:
                    any_eq = True
                    sg = abs(sg)
                    sig_eq = sg if (math.isnan(sg) or math.isnan(sig_eq)) else max(sig_eq, sg)
                else:
                    any_in = True
                    intervened = intervened or act
                    sig_in = sg if (math.isnan(sg) or math.isnan(sig_in)) else max(sig_in, sg)
            n_int += 1 if intervened else 0
            ex = mag - band
            if ex > max_excess:
                max_excess = ex
            if any_in and sig_in > max_sig_in:
                max_sig_in = sig_in
            if any_eq and sig_eq > max_sig_eq:
                max_sig_eq = sig_eq
            esq = 0.0
            for r in range(k):
                out.e[c, r] = w.e[r]
                out.edot[c, r] = w.edot[r]
                esq += w2[r] * (w.e[r] * w.e[r])
            e_sq += esq
            qd = _max_abs(qdot) if _all_finite(qdot) else math.inf
            if qd > max_qd:
                max_qd = qd
            finished = st.s[c] >= s_end
            if st.aborted[c]:
                stopped = (not _all_finite(qdot)) or _max_abs(qdot) < stop_speed
                if not until_stopped and not was_aborted:
                    break
        for i in range(m):
            st.phi_last[c, i] = out.phi[c, i]
        out.ticks[c] = done
        out.t[c] = st.t[c]
        out.s[c] = st.s[c]
        out.ds[c] = st.s[c] - s0
        out.f_ar[c] = st.f_ar[c]
        out.f_ar_min[c] = f_min
        out.regulated[c] = regulated
        out.intervention[c] = n_int / done if done else 0.0
        out.max_excess[c] = max_excess
        out.max_sigma_ineq[c] = max_sig_in if done else math.nan
        out.max_abs_sigma_eq[c] = max_sig_eq
        out.e_sq_sum[c] = e_sq
        out.max_abs_qdot[c] = max_qd
        out.aborted[c] = st.aborted[c]
        out.reason[c] = st.reason[c]
        out.finished[c] = finished
        out.stopped[c] = stopped
