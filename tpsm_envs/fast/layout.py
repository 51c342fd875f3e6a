"""Array layouts shared by the Python side and the kernels of the fast path.

Scenario data reaches the kernels as plain arrays (so a new obstacle, gain or
disturbance never recompiles anything): the index constants below name their
entries, and the named tuples group the arrays a kernel reads or writes. This
module imports no Numba.
"""

from __future__ import annotations

from collections import namedtuple

# ----------------------------------------------------------------- kinds
#: Scenario kinds (``flags[KIND]``).
PLANAR, PUMA = 0, 1

#: Abort reason codes, in the order of :attr:`tpsm_envs.supervisor.AbortReason.ALL` (0: none).
REASON_NONE, REASON_LEVEL1, REASON_EXCURSION, REASON_NONFINITE = 0, 1, 2, 3

# ------------------------------------------- supervisor parameters (float)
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
N_SUPERVISOR = 20

# ---------------------------------------------------------- flags (int)
KIND, PREDICTIVE, L2_SWITCHING, AUTOREG, COUNT_EQ = 0, 1, 2, 3, 4
N_FLAGS = 5

# ------------------------------------------------- planar geometry (float)
#: Per robot c: base ``(x, y, angle)`` at ``PL_BASE + 3c``, links at ``PL_LINKS + 3c``.
PL_BASE, PL_LINKS = 0, 6
#: Bar length, x_max, y_min, theta_max.
PL_LBAR, PL_XMAX, PL_YMIN, PL_THMAX = 12, 13, 14, 15
N_PLANAR = 16

# --------------------------------------------------- PUMA geometry (float)
#: Per robot c: DH rows ``(alpha, a, d, offset)`` x 6 at ``PU_DH + 24c``, base and tool
#: transforms (top 3 rows, row-major 3x4) at ``PU_BASE + 12c`` and ``PU_TOOL + 12c``.
PU_DH, PU_BASE, PU_TOOL = 0, 48, 72
#: Bar length; sphere centre at t = 0 (3) and velocity (3); radius; margin; tilt limit.
PU_LBAR, PU_CENTER, PU_VEL, PU_RSO, PU_DSM, PU_THMAX = 96, 97, 100, 103, 104, 105
#: Positions of the characteristic points along the bar, ``(i / (N-1)) L_bar`` (N entries).
PU_FRAC = 106

# ------------------------------------------------------------ named tuples
#: Parameters of B copies: ``sp`` (B, N_SUPERVISOR), ``flags`` (N_FLAGS,) int,
#: ``k1`` (B, m) approach times, ``equality`` (m,) bool, ``w2`` (B, k),
#: ``angular`` (k,) bool, ``geo`` (B, G), ``dist`` (B, 3, n) disturbance
#: amplitude / angular frequency / phase, ``has_dist`` (B,) bool.
Params = namedtuple("Params", "sp flags k1 equality w2 angular geo dist has_dist")

#: Engine state of B copies (see :class:`~tpsm_envs.supervisor.SupervisorState`);
#: ``phi_last`` is the engine's last level-1 phi.
State = namedtuple(
    "State",
    "q qdot t s f_ar phi_prev v_ref_prev vdot_ref_prev jac_prev qddot_prev lgx_prev aborted reason ticks phi_last",
)

#: The per-tick series of :class:`~tpsm_envs.engine.Recorder` (same names).
Record = namedtuple("Record", "t q qdot qddot s sdot f_ar u_ar e edot phi sigma active aborted")

#: Per-copy :class:`~tpsm_envs.engine.StepSummary` fields as arrays (same names; ``reason`` a code).
Summary = namedtuple(
    "Summary",
    "ticks t s ds f_ar f_ar_min regulated phi sigma active active_last intervention max_excess "
    "max_sigma_ineq max_abs_sigma_eq e edot e_sq_sum max_abs_qdot aborted reason finished stopped",
)

#: Workspace of :func:`tpsm_envs.fast.linalg.priority_solve`: matrices ``c g v t``
#: (p, n) / (p, p), vectors ``sv res rdiag beta rhs u y`` (p,), ``perm`` (p,) int, bases
#: ``wk z`` (n, n), and ``use_qr`` (1,) bool (False: always the SVD path, for tests).
SolveWork = namedtuple("SolveWork", "c g v sv res wk z perm rdiag beta t rhs u y use_qr")

#: Kinematics scratch: planar link-end points (6, 2) and Jacobians (6, 2, 6);
#: PUMA joint frames (2, 6, 3, 4), tool frames (2, 3, 4), RPY angles (2, 3),
#: tool position and RPY Jacobians (2, 3, 6), robot A's tool-axis Jacobians (3, 3, 12).
Kinematics = namedtuple("Kinematics", "pts pjac frames tool rpy jpos jrpy jaxes")

#: Per-tick scratch of the tick kernel.
Work = namedtuple(
    "Work",
    "sigma grad dsdt phi lg v jac vpath vdot vddot e edot qddot active psi sgn a b starts lams ranks kin solve",
)
