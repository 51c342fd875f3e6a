"""Two PUMA-762 robots carrying a bar past a sphere obstacle (paper, Section 8).

Level 1: six rigid-body equalities (eqs. 58-63), collision avoidance of the bar's
characteristic points with the sphere (eq. 67) and the bar tilt limit (eq. 68).
Level 2: the bar midpoint and orientation track the straight line of eq. (70).
Level 3: eq. (40).

Conventions (NOTES): Table 1 is modified DH; robot B's base is
``Trans(0, 2, 0) Rz(pi)``; orientation is roll-pitch-yaw with
``R = Rz(alpha) Ry(beta) Rx(gamma)``; ``w_A`` (the tool Z axis of A) points along
the bar from A to B; angle differences are wrapped.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.kinematics.dh import ChainState, ModifiedDHChain
from tpsm_envs.kinematics.models.puma762 import puma762
from tpsm_envs.kinematics.rotations import rot_z, transform, wrap_angle
from tpsm_envs.scenarios.base import (
    ContextBuilder,
    Scenario,
    SupervisorParams,
    assemble,
    check_nonnegative,
    check_positive,
    check_vector,
)
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import AbsoluteLimit, PositionConstraint

__all__ = ["PAPER_QA0", "PAPER_QB0", "PumaBarParams", "PumaContext", "PumaCoordination", "PumaPath", "build_puma"]

#: Start configurations of Section 8.3 v [rad].
PAPER_QA0 = (0.6226, -1.2196, 0.0976, -1.2689, -1.0176, 2.6065)
PAPER_QB0 = (2.1998, -1.4427, 0.3852, 0.9771, -0.7893, -2.3775)

#: Most characteristic points on the bar (a sanity bound: the paper uses 7).
N_CP_MAX = 1000
#: Largest |entry| of ``base_B`` [m], ``obstacle_center`` [m] and ``obstacle_velocity`` [m/s]
#: (a sphere 1e200 m away made the collision rows' phi -inf: a ``nonfinite`` stop on tick 0).
COORDINATE_LIMIT = 1e6

#: An upper bound of the distance from a PUMA-762 shoulder to its tool [m]
#: (sum of |a| and |d| of Table 1).
PUMA762_REACH = 0.65 + 0.19 + 0.6 + 0.211


@dataclass(frozen=True)
class PumaBarParams(SupervisorParams):
    """Parameters of the PUMA bar task; defaults are the paper's (Sections 7.3, 8.3).

    Attributes:
        Ts: Supervisor sampling period [s] (8.3 iv: 0.2 ms).
        L_bar: Bar length [m] (8.3 i: 0.6).
        bar_width, bar_height: Bar cross-section [m] (8.3 i: 0.08, 0.04), for drawing.
        base_B: Position of robot B's base [m] (8.1: 2 m along Y); B is rotated by pi about Z.
        obstacle_center: Sphere centre at t = 0 [m] (8.3 ii: (0, 0.95, 0.2)).
        obstacle_velocity: Sphere velocity [m/s], for a moving obstacle
            (Section 6.4); the paper's is fixed (zero). The entries of these three
            lie within +-:data:`COORDINATE_LIMIT`.
        R_so: Sphere radius [m] (8.3 ii: 0.25).
        d_sm: Security margin [m] (8.3 ii: 0.1).
        N_cp: Number of characteristic points on the bar axis (8.3 ii: 7), at most :data:`N_CP_MAX`.
        theta_max: Bar tilt limit [rad] (8.3 ii: 0.5).
        W2: Diagonal of W_2 (8.3 iii: 1, 1, 1, 0.1, 0.1, 0.1).
        s_end: End of the path parameter (8.2.2: 10).
        qA0, qB0: Start configurations [rad] (8.3 v).
        qdot0: Start joint speed [rad/s] (zero), shape (12,).
        disturbance: Optional ``d_c`` of eq. (5) (the paper: none).
        (and the shared supervisor parameters of :class:`SupervisorParams`).
    """

    Ts: float = 2e-4
    L_bar: float = 0.6
    bar_width: float = 0.08
    bar_height: float = 0.04
    base_B: tuple[float, float, float] = (0.0, 2.0, 0.0)
    obstacle_center: tuple[float, float, float] = (0.0, 0.95, 0.2)
    obstacle_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    R_so: float = 0.25
    d_sm: float = 0.1
    N_cp: int = 7
    theta_max: float = 0.5
    W2: tuple[float, ...] = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)
    s_end: float = 10.0
    qA0: tuple[float, ...] = PAPER_QA0
    qB0: tuple[float, ...] = PAPER_QB0
    qdot0: tuple[float, ...] = (0.0,) * 12
    disturbance: SinusoidalDisturbance | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        self._validate_supervisor()
        for name in ("L_bar", "bar_width", "bar_height", "R_so", "theta_max", "s_end"):
            self._set(name, check_positive(name, getattr(self, name)))
        self._set("d_sm", check_nonnegative("d_sm", self.d_sm))
        n_cp = self.N_cp
        if (
            isinstance(n_cp, (bool, np.bool_))
            or not isinstance(n_cp, (int, float, np.integer, np.floating))
            or not float(n_cp).is_integer()
            or not 2 <= n_cp <= N_CP_MAX
        ):
            raise ConfigurationError("N_cp", f"must be an integer in [2, {N_CP_MAX}], got {self.N_cp!r}")
        self._set("N_cp", int(n_cp))
        for name in ("base_B", "obstacle_center", "obstacle_velocity"):
            value = check_vector(name, getattr(self, name), 3)
            if max(map(abs, value)) > COORDINATE_LIMIT:  # squared distances would overflow
                raise ConfigurationError(name, f"entries must be within +-{COORDINATE_LIMIT:g}, got {value}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "W2", check_vector("W2", self.W2, 6, nonnegative=True))
        object.__setattr__(self, "qA0", check_vector("qA0", self.qA0, 6))
        object.__setattr__(self, "qB0", check_vector("qB0", self.qB0, 6))
        object.__setattr__(self, "qdot0", check_vector("qdot0", self.qdot0, 12))
        if self.theta_max >= np.pi / 2:
            raise ConfigurationError("theta_max", f"must be below pi/2, got {self.theta_max}")
        span = float(np.linalg.norm(self.base_B)) + 2 * PUMA762_REACH
        if self.L_bar > span:
            raise ConfigurationError("L_bar", f"{self.L_bar} m is longer than the arms can reach ({span:.3f} m)")
        self._check_speed_limit(12)
        self._check_disturbance(self.disturbance, 12)

    @property
    def q0(self) -> NDArray[np.float64]:
        """Start configuration of both robots, shape (12,), [rad]."""
        return np.concatenate([self.qA0, self.qB0])

    def obstacle_at(self, t: float) -> NDArray[np.float64]:
        """Sphere centre at time t [m], shape (3,)."""
        return np.asarray(self.obstacle_center) + t * np.asarray(self.obstacle_velocity)


class PumaContext:
    """Kinematics of both PUMAs at one (q, qdot, t), computed once per tick.

    Attributes:
        q, qdot, t: The state (q shape (12,)).
        a, b: :class:`~tpsm_envs.kinematics.dh.ChainState` of robot A and B.
        jac_pos_a, jac_pos_b: Tool position Jacobians in the 12 joints, (3, 12).
        jac_rpy_a, jac_rpy_b: Tool RPY-angle Jacobians in the 12 joints, (3, 12).
        w, jac_w: Tool Z axis of A (along the bar) and its Jacobian, (3,), (3, 12).
    """

    __slots__ = ("a", "axes_jac_a", "b", "jac_pos_a", "jac_pos_b", "jac_rpy_a", "jac_rpy_b", "q", "qdot", "t")

    def __init__(self, chains: tuple[ModifiedDHChain, ModifiedDHChain], q, qdot, t: float) -> None:
        self.q, self.qdot, self.t = q, qdot, t
        self.a: ChainState = chains[0].compute(q[:6])
        self.b: ChainState = chains[1].compute(q[6:])
        z = np.zeros((3, 6))
        self.jac_pos_a = np.hstack([self.a.jac_pose[:3], z])
        self.jac_pos_b = np.hstack([z, self.b.jac_pose[:3]])
        self.jac_rpy_a = np.hstack([self.a.jac_pose[3:], z])
        self.jac_rpy_b = np.hstack([z, self.b.jac_pose[3:]])
        self.axes_jac_a = [np.hstack([self.a.axis_jacobian(k), z]) for k in range(3)]

    @property
    def w(self) -> NDArray[np.float64]:
        return self.a.rotation[:, 2]

    @property
    def jac_w(self) -> NDArray[np.float64]:
        return self.axes_jac_a[2]


class RigidBody(PositionConstraint):
    """The six rigid-body equalities of eqs. (58)-(63)."""

    ROWS = ["rigid.L", "rigid.u", "rigid.v", "rigid.alpha", "rigid.beta", "rigid.gamma"]

    def __init__(self, length: float, approach_time: float) -> None:
        super().__init__("rigid_body", 6, approach_time, equality=True, row_names=list(self.ROWS))
        self.length = length

    def compute(self, ctx: PumaContext):
        d = ctx.b.position - ctx.a.position
        jd = ctx.jac_pos_b - ctx.jac_pos_a
        u, v = ctx.a.rotation[:, 0], ctx.a.rotation[:, 1]
        sigma = np.array(
            [
                self.length**2 - d @ d,  # (58)
                d @ u,  # (59)
                d @ v,  # (60)
                wrap_angle(ctx.b.rpy[0] - ctx.a.rpy[0]),  # (61)
                wrap_angle(ctx.b.rpy[1] - ctx.a.rpy[1]),  # (62)
                wrap_angle(ctx.b.rpy[2] + np.pi - ctx.a.rpy[2]),  # (63), wrapped (NOTES)
            ]
        )
        grad = np.vstack(
            [
                -2.0 * d @ jd,
                u @ jd + d @ ctx.axes_jac_a[0],
                v @ jd + d @ ctx.axes_jac_a[1],
                ctx.jac_rpy_b - ctx.jac_rpy_a,
            ]
        )
        return sigma, grad, None


class SphereAvoidance(PositionConstraint):
    """Eq. (67) for the characteristic points ``p_A + (i / (N-1)) L_bar w_A``, i = 0..N-1.

    The sphere may move with constant velocity (Section 6.4): the explicit time
    derivative of sigma enters phi.
    """

    def __init__(self, params: PumaBarParams, approach_time: float) -> None:
        n = params.N_cp
        super().__init__("collision", n, approach_time, row_names=[f"collision[P{i + 1}]" for i in range(n)])
        self.params = params
        self.fractions = np.linspace(0.0, 1.0, n) * params.L_bar

    def points(self, ctx: PumaContext) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Characteristic points (N, 3) and their Jacobians (N, 3, 12)."""
        pts = ctx.a.position + self.fractions[:, None] * ctx.w
        jac = ctx.jac_pos_a[None] + self.fractions[:, None, None] * ctx.jac_w[None]
        return pts, jac

    def compute(self, ctx: PumaContext):
        p = self.params
        pts, jac = self.points(ctx)
        rel = pts - p.obstacle_at(ctx.t)
        dist = np.linalg.norm(rel, axis=1)
        unit = rel / dist[:, None]
        sigma = p.d_sm + p.R_so - dist
        grad = -np.einsum("ij,ijk->ik", unit, jac)
        dsdt = unit @ np.asarray(p.obstacle_velocity)
        return sigma, grad, dsdt


class BarTilt(AbsoluteLimit):
    """Eq. (68): ``|arctan(w_z / sqrt(w_x^2 + w_y^2))| - theta_max <= 0``, as two
    smooth one-sided rows (:class:`~tpsm_envs.supervisor.AbsoluteLimit`)."""

    def __init__(self, theta_max: float, approach_time: float) -> None:
        super().__init__("bar_tilt", theta_max, approach_time)
        self.theta_max = theta_max

    def value(self, ctx: PumaContext):
        w, jw = ctx.w, ctx.jac_w
        rho2 = w[0] ** 2 + w[1] ** 2
        rho = np.sqrt(rho2)
        theta = float(np.arctan2(w[2], rho))
        r2 = rho2 + w[2] ** 2
        dtheta_dw = np.array([-w[2] * w[0] / (rho * r2), -w[2] * w[1] / (rho * r2), rho / r2])
        return theta, dtheta_dw @ jw


@dataclass(frozen=True)
class PumaPath:
    """Reference path of eq. (70): a straight line along -X (third entry is z, NOTES)."""

    s_end: float = 10.0

    def __call__(self, s: float) -> NDArray[np.float64]:
        return np.array([0.51 - s / 10.0, 1.111, 0.35, 0.0, 0.0, -np.pi / 2])


class PumaCoordination:
    """Coordination vector of eq. (57) from robot A's pose (Section 8.1):
    ``ctx -> ([p_A + (L_bar/2) w_A, rpy_A] (6,), its Jacobian (6, 12))``.

    Args:
        length: ``L_bar`` [m].
    """

    __slots__ = ("length",)

    def __init__(self, length: float) -> None:
        self.length = float(length)

    def __call__(self, ctx: PumaContext) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        length = self.length
        v = np.concatenate([ctx.a.position + 0.5 * length * ctx.w, ctx.a.rpy])
        jac = np.vstack([ctx.jac_pos_a + 0.5 * length * ctx.jac_w, ctx.jac_rpy_a])
        return v, jac

    def __repr__(self) -> str:
        return f"PumaCoordination(length={self.length})"


def puma_coordination(length: float) -> PumaCoordination:
    """The coordination function of eq. (57) for a bar of ``length`` [m] (:class:`PumaCoordination`)."""
    return PumaCoordination(length)


def chains(p: PumaBarParams) -> tuple[ModifiedDHChain, ModifiedDHChain]:
    """Robot A (base = world frame) and robot B (base ``Trans(base_B) Rz(pi)``), Section 8.1."""
    return puma762(name="robot_A"), puma762(transform(rot_z(np.pi), p.base_B), name="robot_B")


def puma_geometry(params: PumaBarParams, q, t: float = 0.0) -> dict[str, Any]:
    """Drawable geometry at configuration q: the base, the six joint frames' origins and
    the tool point of each robot (8, 3), bar ends (2, 3), characteristic points and the sphere."""
    robots = chains(params)
    q = np.asarray(q, dtype=float)
    out: dict[str, Any] = {}
    for r, (chain, sl) in enumerate(zip(robots, (slice(0, 6), slice(6, 12)), strict=False)):
        st = chain.compute(q[sl])
        out[f"robot_{r}"] = np.vstack([chain.base[:3, 3], st.frames[:, :3, 3], st.position])
        if r == 0:
            w = st.rotation[:, 2]
            out["bar"] = np.vstack([st.position, st.position + params.L_bar * w])
            out["bar_rotation"] = st.rotation
            out["points"] = st.position + np.linspace(0, 1, params.N_cp)[:, None] * params.L_bar * w
    out["obstacle_center"] = params.obstacle_at(t)
    out["obstacle_radius"] = params.R_so
    return out


def build_puma(params: PumaBarParams) -> Scenario:
    """The Section 8 scenario with its reference supervisor."""
    p = params
    return assemble(
        "puma",
        p,
        ContextBuilder(PumaContext, chains(p)),
        [RigidBody(p.L_bar, p.K1), SphereAvoidance(p, p.K1), BarTilt(p.theta_max, p.K1)],
        puma_coordination(p.L_bar),
        PumaPath(p.s_end),
        angular=(False, False, False, True, True, True),
        q0=p.q0,
        joints=(slice(0, 6), slice(6, 12)),
        geometry=functools.partial(puma_geometry, p),
        start_parameter="qA0/qB0",
    )
