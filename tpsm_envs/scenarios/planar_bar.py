"""Two planar 3R robots carrying a bar (paper, Section 7).

Level 1: the bar length (eq. 50, equality), the workspace limits on every link
end (eqs. 51-52) and the bar angle (eq. 53). Level 2: the bar midpoint and
angle track the reference path of eq. (54). Level 3: eq. (40).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.kinematics.planar import PlanarChain
from tpsm_envs.scenarios.base import (
    ContextBuilder,
    Scenario,
    SupervisorParams,
    assemble,
    check_finite,
    check_positive,
    check_vector,
)
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import AbsoluteLimit, PositionConstraint

__all__ = ["PAPER_Q0_PLANAR", "PlanarBarParams", "PlanarContext", "PlanarPath", "build_planar"]

#: Start configuration of Section 7.3 viii [rad].
PAPER_Q0_PLANAR = (np.pi / 2, 0.4930, -1.9056, np.pi / 2, -1.4126, 1.9056)


@dataclass(frozen=True)
class PlanarBarParams(SupervisorParams):
    """Parameters of the 3R bar task; defaults are the paper's (Section 7.3).

    Attributes:
        Ts: Supervisor sampling period [s] (vii: 0.5 ms).
        damping: Damping of eq. (14) per level, (0.001, 0.3): level 2 damped
            more than in the PUMA task, whose arms never stretch; see
            :class:`~tpsm_envs.scenarios.SupervisorParams` and docs/reproduction.md.
        links: Link lengths of each robot [m] (i: 1, 1, 1).
        L_bar: Bar length [m] (i: 1).
        L_sep: Distance between the robots' first joints [m] (i: 1).
        x_max: Workspace limit on x of every link end [m] (iii: 2.2).
        y_min: Workspace limit on y of every link end [m] (iii: -2.2).
        theta_max: Bar angle limit [rad] (iii: 0.1).
        W2: Diagonal of W_2 (iv: 1, 1, 0.1).
        s_end: End of the path parameter (7.2.2: 2 pi - 0.1).
        q0: Start configuration [rad] (viii).
        qdot0: Start joint speed [rad/s] (zero).
        disturbance: Optional ``d_c`` of eq. (5) (the paper: none).
        (and the shared supervisor parameters of :class:`SupervisorParams`).
    """

    Ts: float = 5e-4
    damping: float | tuple[float, ...] = (1e-3, 0.3)
    links: tuple[float, float, float] = (1.0, 1.0, 1.0)
    L_bar: float = 1.0
    L_sep: float = 1.0
    x_max: float = 2.2
    y_min: float = -2.2
    theta_max: float = 0.1
    W2: tuple[float, float, float] = (1.0, 1.0, 0.1)
    s_end: float = 2 * np.pi - 0.1
    q0: tuple[float, ...] = PAPER_Q0_PLANAR
    qdot0: tuple[float, ...] = (0.0,) * 6
    disturbance: SinusoidalDisturbance | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        self._validate_supervisor()
        object.__setattr__(self, "links", check_vector("links", self.links, 3, positive=True))
        for name in ("L_bar", "L_sep", "theta_max", "s_end"):
            self._set(name, check_positive(name, getattr(self, name)))
        for name in ("x_max", "y_min"):
            self._set(name, check_finite(name, getattr(self, name)))
        object.__setattr__(self, "W2", check_vector("W2", self.W2, 3, nonnegative=True))
        object.__setattr__(self, "q0", check_vector("q0", self.q0, 6))
        object.__setattr__(self, "qdot0", check_vector("qdot0", self.qdot0, 6))
        reach = sum(self.links)
        if self.L_bar > self.L_sep + 2 * reach:
            raise ConfigurationError(
                "L_bar",
                f"{self.L_bar} m is longer than the arms can reach (L_sep + 2 * reach = {self.L_sep + 2 * reach} m)",
            )
        if self.theta_max >= np.pi / 2:
            raise ConfigurationError("theta_max", f"must be below pi/2, got {self.theta_max}")
        self._check_speed_limit(6)
        self._check_disturbance(self.disturbance, 6)


class PlanarContext:
    """Kinematics of the two 3R robots at one (q, qdot, t), computed once per tick.

    Attributes:
        q, qdot, t: The state (q shape (6,)).
        points: Link-end points ``(x_i, y_i)``, i = 1..6, eqs. (45)-(46), shape (6, 2).
        jac: ``d(point_i)/dq``, shape (6, 2, 6) (block-diagonal over robots).
    """

    __slots__ = ("jac", "points", "q", "qdot", "t")

    def __init__(self, chains: tuple[PlanarChain, PlanarChain], q, qdot, t: float) -> None:
        self.q, self.qdot, self.t = q, qdot, t
        self.points = np.vstack([chains[0].points(q[:3]), chains[1].points(q[3:])])
        jac = np.zeros((6, 2, 6))
        jac[:3, :, :3] = chains[0].point_jacobians(q[:3])
        jac[3:, :, 3:] = chains[1].point_jacobians(q[3:])
        self.jac = jac

    @property
    def bar(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bar vector ``p6 - p3`` (2,) and its Jacobian (2, 6)."""
        return self.points[5] - self.points[2], self.jac[5] - self.jac[2]

    def bar_angle(self) -> tuple[float, NDArray[np.float64]]:
        """theta_V of eq. (49) and its gradient (6,). ``atan2`` equals the paper's
        ``arctan(dy/dx)`` for ``dx > 0``, the only case level 1 allows."""
        d, jd = self.bar
        r2 = d @ d
        theta = np.arctan2(d[1], d[0])
        grad = (d[0] * jd[1] - d[1] * jd[0]) / r2
        return float(theta), grad


class BarLength(PositionConstraint):
    """Rigid bar, eq. (50): ``sigma = L_bar^2 - |p6 - p3|^2 = 0``."""

    def __init__(self, length: float, approach_time: float) -> None:
        super().__init__("bar_length", 1, approach_time, equality=True)
        self.length = length

    def compute(self, ctx: PlanarContext):
        d, jd = ctx.bar
        return np.array([self.length**2 - d @ d]), (-2.0 * d @ jd)[None, :], None


class WorkspaceX(PositionConstraint):
    """Eq. (51): ``x_i - x_max <= 0`` for the six link ends."""

    def __init__(self, x_max: float, approach_time: float) -> None:
        super().__init__("x_max", 6, approach_time, row_names=[f"x_max[{i + 1}]" for i in range(6)])
        self.x_max = x_max

    def compute(self, ctx: PlanarContext):
        return ctx.points[:, 0] - self.x_max, ctx.jac[:, 0, :], None


class WorkspaceY(PositionConstraint):
    """Eq. (52): ``-y_i + y_min <= 0`` for the six link ends."""

    def __init__(self, y_min: float, approach_time: float) -> None:
        super().__init__("y_min", 6, approach_time, row_names=[f"y_min[{i + 1}]" for i in range(6)])
        self.y_min = y_min

    def compute(self, ctx: PlanarContext):
        return self.y_min - ctx.points[:, 1], -ctx.jac[:, 1, :], None


class BarAngle(AbsoluteLimit):
    """Eq. (53): ``|theta_V| - theta_max <= 0``, as two smooth one-sided rows
    (:class:`~tpsm_envs.supervisor.AbsoluteLimit`)."""

    def __init__(self, theta_max: float, approach_time: float) -> None:
        super().__init__("bar_angle", theta_max, approach_time)
        self.theta_max = theta_max

    def value(self, ctx: PlanarContext):
        return ctx.bar_angle()


@dataclass(frozen=True)
class PlanarPath:
    """Reference path of eq. (54) for the bar midpoint and angle."""

    s_end: float = 2 * np.pi - 0.1

    def __call__(self, s: float) -> NDArray[np.float64]:
        a = s + np.pi / 4
        return np.array([2.0 * np.cos(a) - 2.0 * np.sin(a) ** 2, 2.6 * np.sin(a), 0.0])


def planar_coordination(ctx: PlanarContext) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coordination vector of eq. (49) ``[x_V, y_V, theta_V]`` and ``J_pq`` (3, 6)."""
    p3, p6 = ctx.points[2], ctx.points[5]
    theta, grad = ctx.bar_angle()
    v = np.array([(p3[0] + p6[0]) / 2, (p3[1] + p6[1]) / 2, theta])
    jac = np.vstack([(ctx.jac[2] + ctx.jac[5]) / 2, grad[None, :]])
    return v, jac


def planar_geometry(params: PlanarBarParams, q) -> dict:
    """Drawable geometry at configuration q: joints of each robot, bar ends."""
    robots = chains(params)
    q = np.asarray(q, dtype=float)
    out = {}
    for r, (chain, sl) in enumerate(zip(robots, (slice(0, 3), slice(3, 6)), strict=False)):
        out[f"robot_{r}"] = np.vstack([np.asarray(chain.base), chain.points(q[sl])])
    out["bar"] = np.vstack([out["robot_0"][-1], out["robot_1"][-1]])
    return out


def chains(p: PlanarBarParams) -> tuple[PlanarChain, PlanarChain]:
    """The two 3R robots, bases at (-L_sep/2, 0) and (+L_sep/2, 0) (Section 7.1)."""
    return PlanarChain(p.links, (-p.L_sep / 2, 0.0)), PlanarChain(p.links, (p.L_sep / 2, 0.0))


def build_planar(params: PlanarBarParams) -> Scenario:
    """The Section 7 scenario with its reference supervisor."""
    p = params
    constraints = [
        BarLength(p.L_bar, p.K1),
        WorkspaceX(p.x_max, p.K1),
        WorkspaceY(p.y_min, p.K1),
        BarAngle(p.theta_max, p.K1),
    ]
    return assemble(
        "planar",
        p,
        ContextBuilder(PlanarContext, chains(p)),
        constraints,
        planar_coordination,
        PlanarPath(p.s_end),
        angular=(False, False, True),
        q0=np.array(p.q0),
        joints=(slice(0, 3), slice(3, 6)),
        geometry=functools.partial(planar_geometry, p),
    )
