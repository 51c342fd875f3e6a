"""Array layouts shared by the Python side and the kernels of the fast path.

A kernel call takes a handful of flat float64 arrays (so it dispatches in about a
microsecond and never allocates): per copy one row of parameters ``par``, of
state ``st``, of command ``cmd`` and of step summary ``out``; one work buffer;
and the index table ``ix`` (int64) that says where every named block of those
rows starts, since the sizes depend on the scenario (n joints, m level-1 rows,
k coordination entries). The constants below are positions in ``ix`` (or, for
the fixed scalars, in the rows themselves); :class:`Layout` fills the table.
This module imports no Numba.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

# ----------------------------------------------------------------- kinds
#: Scenario kinds (``ix[KIND]``).
PLANAR, PUMA = 0, 1

#: Abort reason codes, in the order of :attr:`tpsm_envs.supervisor.AbortReason.ALL` (0: none).
REASON_NONE, REASON_LEVEL1, REASON_EXCURSION, REASON_NONFINITE = 0, 1, 2, 3

# ------------------------------------- per-copy parameters par[c]: scalars
#: ``Ts`` [s]; ``u_1+``; ``sdot_max`` [1/s]; ``tau_AR`` [s].
TS, U1P, SDOT_MAX, TAU_AR = 0, 1, 2, 3
#: Band of eq. (42) (supervisor) and of the step summary (engine), both ``(1 + tol) Ts u_1+``.
BAND_AR, BAND_SUMMARY = 4, 5
#: Safe-stop thresholds: level-1 tolerance (fraction of u_1+), max excursion (inf: none).
L1_TOL, MAX_EXC = 6, 7
#: Brake gain [1/s] and the speed counted as stopped [rad/s].
BRAKE, STOP_SPEED = 8, 9
#: ``K_3,red`` [1/s], ``K_2,p`` [1/s^2], ``K_2,v`` [1/s], ``u_2+``, ``K_2,1`` [s].
K3, K2P, K2V, U2P, K21 = 10, 11, 12, 13, 14
#: Projector rank tolerance; lambda of levels 1, 2, 3; end of the path parameter.
RTOL, LAM1, LAM2, LAM3, S_END = 15, 16, 17, 18, 19
#: 1.0 when the copy has a disturbance d_c.
HAS_DIST = 20
#: Ceiling of the level-1 switching amplitude, multiples of u_1+ (SupervisorConfig.max_amplitude).
MAX_AMP = 21
N_SCALARS = 22

# --------------------------------------------------- the index table ix
#: Scenario kind and switches (0/1).
KIND, PREDICTIVE, L2_SWITCHING, AUTOREG, COUNT_EQ = 0, 1, 2, 3, 4
#: Sizes: joints n, level-1 rows m, coordination entries k.
N, M, K = 5, 6, 7
#: Where the row masks start in ix itself: equality rows (m), angular entries of v (k),
#: rows that are an :class:`~tpsm_envs.supervisor.AbsoluteLimit` (m).
X_EQ, X_ANG, X_ABS = 8, 9, 10
#: Blocks of par[c]: ``K_1`` per row (m), the limit of each AbsoluteLimit row (m),
#: ``W_2`` (k), d_c amplitude / angular frequency / phase (3, n), geometry (G).
P_K1, P_LIMIT, P_W2, P_DIST, P_GEO = 11, 12, 13, 14, 15
#: Blocks of st[c] (see :class:`~tpsm_envs.supervisor.SupervisorState`): q, qdot (n);
#: t, s, f_AR (1); the memories phi (m), v_ref, vdot_ref (k), J_pq (k, n), qddot (n),
#: L_g phi qddot (m); the abort latch and reason code, ticks (1); the engine's last phi (m).
S_Q, S_QDOT, S_T, S_S, S_FAR = 16, 17, 18, 19, 20
S_PHI_PREV, S_VREF_PREV, S_VDOT_PREV, S_JAC_PREV, S_QDDOT_PREV, S_LGX_PREV = 21, 22, 23, 24, 25, 26
S_ABORTED, S_REASON, S_TICKS, S_PHI_LAST = 27, 28, 29, 30
#: Blocks of out[c], the :class:`~tpsm_envs.engine.StepSummary` of a call (same names;
#: ``n_int`` counts the ticks with an active inequality, ``s0`` is s at the start).
O_TICKS, O_N_INT, O_T, O_S, O_S0, O_DS, O_FAR, O_FAR_MIN, O_REGULATED = 31, 32, 33, 34, 35, 36, 37, 38, 39
O_INTERVENTION, O_MAX_EXCESS, O_MAX_SIG_IN, O_MAX_SIG_EQ, O_E_SQ, O_MAX_QD = 40, 41, 42, 43, 44, 45
O_ABORTED, O_REASON, O_FINISHED, O_STOPPED = 46, 47, 48, 49
O_PHI, O_SIGMA, O_ACTIVE, O_ACTIVE_LAST, O_E, O_EDOT = 50, 51, 52, 53, 54, 55
#: Blocks of one recorded tick (a row of the record buffer; :class:`~tpsm_envs.engine.Recorder` names).
R_T, R_Q, R_QDOT, R_QDDOT, R_S, R_SDOT, R_FAR, R_UAR = 56, 57, 58, 59, 60, 61, 62, 63
R_E, R_EDOT, R_PHI, R_SIGMA, R_ACTIVE, R_ABORTED = 64, 65, 66, 67, 68, 69
#: Blocks of the work buffer: level-1 rows (sigma, grad sigma, d sigma/dt, phi, L_g phi),
#: their predicted phi(k+1) and equality signs, the active rows (0/1); v, J_pq,
#: v_ref and its differences, e, e_dot; qddot_c; the stacked levels A, b (m + k + n
#: rows), their row ranges (3, 3) int, lambdas (3) and ranks (3) int; the solver's
#: workspace; the kinematics scratch.
W_SIGMA, W_GRAD, W_DSDT, W_PHI, W_LG, W_PSI, W_SGN, W_ACTIVE = 70, 71, 72, 73, 74, 75, 76, 77
W_V, W_JAC, W_VPATH, W_VDOT, W_VDDOT, W_E, W_EDOT, W_QDDOT, W_A, W_B = 78, 79, 80, 81, 82, 83, 84, 85, 86, 87
W_LEVELS, W_LAMS, W_RANKS, W_SOLVE, W_KIN = 88, 89, 90, 91, 92
#: Sizes of the rows: par, st, out, a record row, the work buffer.
SIZE_PAR, SIZE_ST, SIZE_OUT, SIZE_REC, SIZE_WORK = 93, 94, 95, 96, 97
#: Where the joint-speed row codes start in ix (m): ``j + 1`` for a row ``qdot_j - limit``,
#: ``-(j + 1)`` for ``-qdot_j - limit`` (a :class:`~tpsm_envs.supervisor.JointSpeedLimits`
#: group, the limit in ``P_LIMIT``), 0 for the scenario's own rows; and how many of those
#: own rows there are (they come first: the scenario kernels fill rows ``0:M_TASK``).
X_SPD, M_TASK = 98, 99
#: The largest level-1 switching amplitude of the active rows, in multiples of u_1+
#: (:attr:`~tpsm_envs.supervisor.TickInfo.amplitude`): the tick's (work, 1; the last
#: solve's, 1 after the pure brake or on a non-finite tick), over the ticks (out, 1:
#: ``peak_amplitude``) and per recorded tick (record, 1).
W_AMP, O_AMP, R_AMP = 100, 101, 102
#: Block of st[c] (m, 0/1): the level-1 rows behind the latched safe stop
#: (:attr:`~tpsm_envs.supervisor.SupervisorState.stop_rows`; zeros while none is latched).
S_STOP_ROWS = 103
N_INDEX = 104

# ------------------------------------------------------ kernel variants
#: The kernel variant, the last argument of :func:`tpsm_envs.fast.tick.run`: a tuple
#: whose length is part of its Numba type, so the kernels test it while compiling
#: (:func:`tpsm_envs.fast.tick.has_speed_rows`) and the code it rules out compiles
#: away. One source, two compilations (and cache entries) of it: ``LEAN`` for a
#: structure without joint-speed rows (the paper runs), ``SPEED_ROWS`` for one with
#: them (:meth:`Layout.variant`).
LEAN, SPEED_ROWS = (), (True,)

# ------------------------------------------------- planar geometry (float)
#: Per robot c: base ``(x, y, angle)`` at ``PL_BASE + 3c``, links at ``PL_LINKS + 3c``.
PL_BASE, PL_LINKS = 0, 6
#: Bar length, x_max, y_min.
PL_LBAR, PL_XMAX, PL_YMIN = 12, 13, 14
N_PLANAR = 15

# --------------------------------------------------- PUMA geometry (float)
#: Per robot c: DH rows ``(cos alpha, sin alpha, a, d, offset)`` x 6 at ``PU_DH + 30c``,
#: base and tool transforms (top 3 rows, row-major 3x4) at ``PU_BASE + 12c`` and ``PU_TOOL + 12c``.
PU_DH, PU_BASE, PU_TOOL = 0, 60, 84
#: Bar length; sphere centre at t = 0 (3) and velocity (3); radius; margin.
PU_LBAR, PU_CENTER, PU_VEL, PU_RSO, PU_DSM = 108, 109, 112, 115, 116
#: Positions of the characteristic points along the bar, ``(i / (N-1)) L_bar`` (N entries).
PU_FRAC = 117

#: Kinematics scratch (floats, both kinds' blocks; carved by :func:`tpsm_envs.fast.views.work`):
#: planar link-end points (6, 2) and their Jacobians (6, 2, 6); PUMA joint frames
#: (2, 6, 3, 4), tool frames (2, 3, 4), RPY angles (2, 3), tool position and RPY
#: Jacobians (2, 3, 6) each, robot A's tool-axis Jacobians (3, 3, 12).
KIN_SIZE = 6 * 2 + 6 * 2 * 6 + 2 * 6 * 12 + 2 * 12 + 2 * 3 + 2 * 2 * 18 + 3 * 3 * 12


def solve_work_size(rows: int, n: int) -> int:
    """Floats of the priority solve's workspace for at most ``rows`` rows per level on n joints.

    An (n, P) matrix (P = max(rows, n)), three (n, n) matrices, eight P-vectors
    (one holds the int64 pivot permutation), the null-space basis (n, n) and
    its Householder chain (n, n) and (n,); carved by
    :func:`tpsm_envs.fast.linalg.solve_views`.
    """
    p = max(rows, n)
    return n * p + 5 * n * n + 8 * p + n


def _blocks(ix: NDArray[np.int64], blocks: list[tuple[int, int]]) -> int:
    """Consecutive offsets: ``ix[name] = start`` for each ``(name, size)``; returns the total size."""
    start = 0
    for name, size in blocks:
        ix[name] = start
        start += size
    return start


class Layout:
    """The index table ``ix`` of one scenario structure, and the row sizes.

    Args:
        kind: :data:`PLANAR` or :data:`PUMA`.
        flags: ``(predictive, l2_switching, autoregulation, count_equalities)``.
        equality, absolute: Level-1 row masks, shape (m,).
        speed: Joint-speed row codes (see :data:`X_SPD`), shape (m,) int;
            nonzero only on the last rows.
        angular: Angle entries of the coordination vector, shape (k,).
        n: Joints.
        geometry_size: Floats of the geometry block.
    """

    def __init__(
        self,
        kind: int,
        flags: tuple[bool, bool, bool, bool],
        equality: NDArray[np.bool_],
        absolute: NDArray[np.bool_],
        angular: NDArray[np.bool_],
        n: int,
        geometry_size: int,
        speed: NDArray[np.int64] | None = None,
    ) -> None:
        m, k = int(equality.size), int(angular.size)
        self.n, self.m, self.k = n, m, k
        speed = np.zeros(m, dtype=np.int64) if speed is None else np.asarray(speed, dtype=np.int64)
        task = int(np.count_nonzero(speed == 0))
        if speed.shape != (m,) or np.any(speed[:task] != 0) or np.any(np.abs(speed) > n):
            raise ValueError(f"speed row codes must be (m,) = ({m},), zero on the first rows, |code| <= n")
        ix = np.zeros(N_INDEX + 3 * m + k, dtype=np.int64)
        ix[X_SPD], ix[M_TASK] = N_INDEX + 2 * m + k, task
        ix[N_INDEX + 2 * m + k :] = speed
        ix[KIND] = kind
        ix[[PREDICTIVE, L2_SWITCHING, AUTOREG, COUNT_EQ]] = [int(bool(f)) for f in flags]
        ix[N], ix[M], ix[K] = n, m, k
        ix[X_EQ], ix[X_ABS], ix[X_ANG] = N_INDEX, N_INDEX + m, N_INDEX + 2 * m
        ix[N_INDEX : N_INDEX + m] = equality
        ix[N_INDEX + m : N_INDEX + 2 * m] = absolute
        ix[N_INDEX + 2 * m : N_INDEX + 2 * m + k] = angular
        par = [(P_K1, m), (P_LIMIT, m), (P_W2, k), (P_DIST, 3 * n), (P_GEO, geometry_size)]
        ix[SIZE_PAR] = N_SCALARS + _blocks(ix, par)
        ix[[P_K1, P_LIMIT, P_W2, P_DIST, P_GEO]] += N_SCALARS
        st = [(S_Q, n), (S_QDOT, n), (S_T, 1), (S_S, 1), (S_FAR, 1), (S_PHI_PREV, m), (S_VREF_PREV, k)]
        st += [(S_VDOT_PREV, k), (S_JAC_PREV, k * n), (S_QDDOT_PREV, n), (S_LGX_PREV, m)]
        st += [(S_ABORTED, 1), (S_REASON, 1), (S_TICKS, 1), (S_PHI_LAST, m), (S_STOP_ROWS, m)]
        ix[SIZE_ST] = _blocks(ix, st)
        scalars = [O_TICKS, O_N_INT, O_T, O_S, O_S0, O_DS, O_FAR, O_FAR_MIN, O_REGULATED, O_INTERVENTION]
        scalars += [O_MAX_EXCESS, O_MAX_SIG_IN, O_MAX_SIG_EQ, O_E_SQ, O_MAX_QD, O_ABORTED, O_REASON]
        scalars += [O_FINISHED, O_STOPPED, O_AMP]
        out = [(name, 1) for name in scalars]
        out += [(O_PHI, m), (O_SIGMA, m), (O_ACTIVE, m), (O_ACTIVE_LAST, m), (O_E, k), (O_EDOT, k)]
        ix[SIZE_OUT] = _blocks(ix, out)
        rec = [(R_T, 1), (R_Q, n), (R_QDOT, n), (R_QDDOT, n), (R_S, 1), (R_SDOT, 1), (R_FAR, 1), (R_UAR, 1)]
        rec += [(R_E, k), (R_EDOT, k), (R_PHI, m), (R_SIGMA, m), (R_ACTIVE, m), (R_ABORTED, 1), (R_AMP, 1)]
        ix[SIZE_REC] = _blocks(ix, rec)
        rows = m + k + n
        work = [(W_SIGMA, m), (W_GRAD, m * n), (W_DSDT, m), (W_PHI, m), (W_LG, m * n), (W_PSI, m)]
        work += [(W_SGN, m), (W_ACTIVE, m), (W_V, k), (W_JAC, k * n), (W_VPATH, k), (W_VDOT, k)]
        work += [(W_VDDOT, k), (W_E, k), (W_EDOT, k), (W_QDDOT, n), (W_A, rows * n), (W_B, rows)]
        work += [(W_LEVELS, 9), (W_LAMS, 3), (W_RANKS, 3), (W_SOLVE, solve_work_size(rows, n))]
        work += [(W_KIN, KIN_SIZE), (W_AMP, 1)]
        ix[SIZE_WORK] = _blocks(ix, work)
        self.ix = ix

    @property
    def variant(self) -> tuple[bool, ...]:
        """The kernel variant of this structure: :data:`SPEED_ROWS` if it has
        joint-speed rows, else :data:`LEAN`."""
        return SPEED_ROWS if self.ix[M_TASK] < self.m else LEAN

    def block(self, name: int, size: int) -> slice:
        """The slice of block ``name`` (an index constant) of ``size`` entries."""
        start = int(self.ix[name])
        return slice(start, start + size)

    @property
    def sizes(self) -> dict[str, int]:
        """Row sizes: ``par``, ``st``, ``out``, ``rec``, ``work``."""
        ix = self.ix
        return {
            "par": int(ix[SIZE_PAR]),
            "st": int(ix[SIZE_ST]),
            "out": int(ix[SIZE_OUT]),
            "rec": int(ix[SIZE_REC]),
            "work": int(ix[SIZE_WORK]),
        }
