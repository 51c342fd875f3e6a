"""The kernels' named views of the flat rows of :mod:`tpsm_envs.fast.layout`.

Each function cuts one row into the named blocks the index table ``ix``
places (block ``X`` is ``row[ix[X] : ix[X] + size]``); views cost nothing (no copy, and no reference counting, see
:mod:`tpsm_envs.fast._jit`), so the kernels can pass them around by name.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from tpsm_envs.fast import layout as L
from tpsm_envs.fast._jit import kernel
from tpsm_envs.fast.linalg import solve_views

__all__ = ["Kinematics", "Params", "Shared", "State", "Summary", "Work", "params", "shared", "state", "summary", "work"]

#: What all copies share: kind and switches (bool), sizes, the row masks
#: ``eq`` (m), ``absolute`` (m), ``ang`` (k) as int64 0/1, the joint-speed row codes
#: ``speed`` (m, :data:`~tpsm_envs.fast.layout.X_SPD`) and the scenario's own rows ``m_task``;
#: ``variant``, the kernel variant (:data:`~tpsm_envs.fast.layout.LEAN`, a compile-time switch).
Shared = namedtuple(
    "Shared", "kind predictive l2_switching autoreg count_eq n m k eq absolute ang speed m_task variant"
)

#: One copy's parameters: the scalars ``sp`` (the whole row, indexed by the
#: layout's scalar constants), ``k1`` (m), ``limit`` (m), ``w2`` (k), ``dist`` (3, n), ``geo``.
Params = namedtuple("Params", "sp k1 limit w2 dist geo")

#: One copy's state: q, qdot (n); t, s, f_ar (1-element views); the memories; the
#: abort latch, reason code and tick count (1-element views); the engine's last phi; the
#: rows behind the latched stop (m, 0/1).
State = namedtuple(
    "State",
    "q qdot t s f_ar phi_prev v_ref_prev vdot_ref_prev jac_prev qddot_prev lgx_prev aborted reason ticks phi_last "
    "stop_rows",
)

#: One copy's step summary (1-element views for the scalars, see the layout).
Summary = namedtuple(
    "Summary",
    "ticks n_int t s s0 ds f_ar f_ar_min regulated intervention max_excess max_sigma_ineq max_abs_sigma_eq "
    "e_sq_sum max_abs_qdot aborted reason finished stopped phi sigma active active_last e edot peak_amplitude",
)

#: The kinematics scratch (:data:`~tpsm_envs.fast.layout.KIN_SIZE`): planar ``pts`` (6, 2),
#: ``pjac`` (6, 2, 6); PUMA ``frames`` (2, 6, 3, 4), ``tool`` (2, 3, 4), ``rpy`` (2, 3),
#: ``jpos`` and ``jrpy`` (2, 3, 6), ``jaxes`` (3, 3, 12).
Kinematics = namedtuple("Kinematics", "pts pjac frames tool rpy jpos jrpy jaxes")

#: The tick's scratch (see the layout's ``W_*`` blocks); ``solve`` is the
#: :class:`~tpsm_envs.fast.linalg.SolveWork`, ``kin`` the :class:`Kinematics`, ``amp``
#: the tick's largest switching amplitude (1-element view, multiples of u_1+; see the
#: layout's ``W_AMP``).
Work = namedtuple(
    "Work",
    "sigma grad dsdt phi lg psi sgn active v jac vpath vdot vddot e edot qddot a b levels lams ranks solve kin amp",
)


@kernel
def shared(ix, variant):
    """The :class:`Shared` of an index table, compiled for a kernel variant."""
    m, k = ix[L.M], ix[L.K]
    return Shared(
        ix[L.KIND],
        ix[L.PREDICTIVE] == 1,
        ix[L.L2_SWITCHING] == 1,
        ix[L.AUTOREG] == 1,
        ix[L.COUNT_EQ] == 1,
        ix[L.N],
        m,
        k,
        ix[ix[L.X_EQ] : ix[L.X_EQ] + m],
        ix[ix[L.X_ABS] : ix[L.X_ABS] + m],
        ix[ix[L.X_ANG] : ix[L.X_ANG] + k],
        ix[ix[L.X_SPD] : ix[L.X_SPD] + m],
        ix[L.M_TASK],
        variant,
    )


@kernel
def params(row, ix):
    """The :class:`Params` of one copy's parameter row."""
    n, m, k = ix[L.N], ix[L.M], ix[L.K]
    return Params(
        row,
        row[ix[L.P_K1] : ix[L.P_K1] + m],
        row[ix[L.P_LIMIT] : ix[L.P_LIMIT] + m],
        row[ix[L.P_W2] : ix[L.P_W2] + k],
        row[ix[L.P_DIST] : ix[L.P_DIST] + 3 * n].reshape((3, n)),
        row[ix[L.P_GEO] :],
    )


@kernel
def state(row, ix):
    """The :class:`State` of one copy's state row."""
    n, m, k = ix[L.N], ix[L.M], ix[L.K]
    return State(
        row[ix[L.S_Q] : ix[L.S_Q] + n],
        row[ix[L.S_QDOT] : ix[L.S_QDOT] + n],
        row[ix[L.S_T] : ix[L.S_T] + 1],
        row[ix[L.S_S] : ix[L.S_S] + 1],
        row[ix[L.S_FAR] : ix[L.S_FAR] + 1],
        row[ix[L.S_PHI_PREV] : ix[L.S_PHI_PREV] + m],
        row[ix[L.S_VREF_PREV] : ix[L.S_VREF_PREV] + k],
        row[ix[L.S_VDOT_PREV] : ix[L.S_VDOT_PREV] + k],
        row[ix[L.S_JAC_PREV] : ix[L.S_JAC_PREV] + k * n].reshape((k, n)),
        row[ix[L.S_QDDOT_PREV] : ix[L.S_QDDOT_PREV] + n],
        row[ix[L.S_LGX_PREV] : ix[L.S_LGX_PREV] + m],
        row[ix[L.S_ABORTED] : ix[L.S_ABORTED] + 1],
        row[ix[L.S_REASON] : ix[L.S_REASON] + 1],
        row[ix[L.S_TICKS] : ix[L.S_TICKS] + 1],
        row[ix[L.S_PHI_LAST] : ix[L.S_PHI_LAST] + m],
        row[ix[L.S_STOP_ROWS] : ix[L.S_STOP_ROWS] + m],
    )


@kernel
def summary(row, ix):
    """The :class:`Summary` of one copy's summary row."""
    m, k = ix[L.M], ix[L.K]
    return Summary(
        row[ix[L.O_TICKS] : ix[L.O_TICKS] + 1],
        row[ix[L.O_N_INT] : ix[L.O_N_INT] + 1],
        row[ix[L.O_T] : ix[L.O_T] + 1],
        row[ix[L.O_S] : ix[L.O_S] + 1],
        row[ix[L.O_S0] : ix[L.O_S0] + 1],
        row[ix[L.O_DS] : ix[L.O_DS] + 1],
        row[ix[L.O_FAR] : ix[L.O_FAR] + 1],
        row[ix[L.O_FAR_MIN] : ix[L.O_FAR_MIN] + 1],
        row[ix[L.O_REGULATED] : ix[L.O_REGULATED] + 1],
        row[ix[L.O_INTERVENTION] : ix[L.O_INTERVENTION] + 1],
        row[ix[L.O_MAX_EXCESS] : ix[L.O_MAX_EXCESS] + 1],
        row[ix[L.O_MAX_SIG_IN] : ix[L.O_MAX_SIG_IN] + 1],
        row[ix[L.O_MAX_SIG_EQ] : ix[L.O_MAX_SIG_EQ] + 1],
        row[ix[L.O_E_SQ] : ix[L.O_E_SQ] + 1],
        row[ix[L.O_MAX_QD] : ix[L.O_MAX_QD] + 1],
        row[ix[L.O_ABORTED] : ix[L.O_ABORTED] + 1],
        row[ix[L.O_REASON] : ix[L.O_REASON] + 1],
        row[ix[L.O_FINISHED] : ix[L.O_FINISHED] + 1],
        row[ix[L.O_STOPPED] : ix[L.O_STOPPED] + 1],
        row[ix[L.O_PHI] : ix[L.O_PHI] + m],
        row[ix[L.O_SIGMA] : ix[L.O_SIGMA] + m],
        row[ix[L.O_ACTIVE] : ix[L.O_ACTIVE] + m],
        row[ix[L.O_ACTIVE_LAST] : ix[L.O_ACTIVE_LAST] + m],
        row[ix[L.O_E] : ix[L.O_E] + k],
        row[ix[L.O_EDOT] : ix[L.O_EDOT] + k],
        row[ix[L.O_AMP] : ix[L.O_AMP] + 1],
    )


@kernel
def work(buf, ix):
    """The :class:`Work` views of the work buffer."""
    n, m, k = ix[L.N], ix[L.M], ix[L.K]
    rows = m + k + n
    return Work(
        buf[ix[L.W_SIGMA] : ix[L.W_SIGMA] + m],
        buf[ix[L.W_GRAD] : ix[L.W_GRAD] + m * n].reshape((m, n)),
        buf[ix[L.W_DSDT] : ix[L.W_DSDT] + m],
        buf[ix[L.W_PHI] : ix[L.W_PHI] + m],
        buf[ix[L.W_LG] : ix[L.W_LG] + m * n].reshape((m, n)),
        buf[ix[L.W_PSI] : ix[L.W_PSI] + m],
        buf[ix[L.W_SGN] : ix[L.W_SGN] + m],
        buf[ix[L.W_ACTIVE] : ix[L.W_ACTIVE] + m],
        buf[ix[L.W_V] : ix[L.W_V] + k],
        buf[ix[L.W_JAC] : ix[L.W_JAC] + k * n].reshape((k, n)),
        buf[ix[L.W_VPATH] : ix[L.W_VPATH] + k],
        buf[ix[L.W_VDOT] : ix[L.W_VDOT] + k],
        buf[ix[L.W_VDDOT] : ix[L.W_VDDOT] + k],
        buf[ix[L.W_E] : ix[L.W_E] + k],
        buf[ix[L.W_EDOT] : ix[L.W_EDOT] + k],
        buf[ix[L.W_QDDOT] : ix[L.W_QDDOT] + n],
        buf[ix[L.W_A] : ix[L.W_A] + rows * n].reshape((rows, n)),
        buf[ix[L.W_B] : ix[L.W_B] + rows],
        buf[ix[L.W_LEVELS] : ix[L.W_LEVELS] + 9].view(np.int64).reshape((3, 3)),
        buf[ix[L.W_LAMS] : ix[L.W_LAMS] + 3],
        buf[ix[L.W_RANKS] : ix[L.W_RANKS] + 3].view(np.int64),
        solve_views(buf[ix[L.W_SOLVE] :], rows, n),
        _kinematics(buf[ix[L.W_KIN] : ix[L.W_KIN] + L.KIN_SIZE]),
        buf[ix[L.W_AMP] : ix[L.W_AMP] + 1],
    )


@kernel
def _kinematics(kin):
    return Kinematics(
        kin[:12].reshape((6, 2)),
        kin[12:84].reshape((6, 2, 6)),
        kin[84:228].reshape((2, 6, 3, 4)),
        kin[228:252].reshape((2, 3, 4)),
        kin[252:258].reshape((2, 3)),
        kin[258:294].reshape((2, 3, 6)),
        kin[294:330].reshape((2, 3, 6)),
        kin[330:438].reshape((3, 3, 12)),
    )
