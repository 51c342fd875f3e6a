"""Serial chains described by modified (Craig) Denavit-Hartenberg parameters.

Link transform (NOTES; Craig, *Introduction to Robotics*, eq. 3.6)::

    T_i = Rx(alpha_{i-1}) @ Tx(a_{i-1}) @ Rz(theta_i) @ Tz(d_i),   theta_i = q_i + offset_i

The tool pose is reported as a position plus roll-pitch-yaw angles
``(alpha, beta, gamma)`` with ``R = Rz(alpha) Ry(beta) Rx(gamma)`` (paper, eqs.
55-56, 64-65, 69), and its Jacobian is the analytic Jacobian of that 6-vector.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import is_number
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.kinematics.rotations import rpy_from_matrix, rpy_rate_matrix

__all__ = ["ChainState", "DHLink", "ModifiedDHChain"]


@dataclass(frozen=True)
class DHLink:
    """One row of a modified-DH table.

    Attributes:
        alpha: Twist alpha_{i-1} about the previous X axis, [rad].
        a: Length a_{i-1} along the previous X axis, [m].
        d: Offset d_i along the joint axis Z_i, [m].
        theta_offset: Constant added to q_i to give theta_i, [rad].
    """

    alpha: float
    a: float
    d: float
    theta_offset: float = 0.0

    def __post_init__(self) -> None:
        for name in ("alpha", "a", "d", "theta_offset"):
            value = getattr(self, name)
            if not (is_number(value) and np.isfinite(value)):
                raise ConfigurationError(name, f"must be a finite number, got {value!r}")


@dataclass(frozen=True)
class ChainState:
    """Kinematics of a chain at one configuration (computed once, read many times).

    Attributes:
        frames: World transforms of the joint frames 1..n, shape (n, 4, 4).
        tool: World transform of the tool frame, shape (4, 4).
        position: Tool position, shape (3,), [m].
        rotation: Tool rotation matrix (columns u, v, w), shape (3, 3).
        rpy: Tool angles ``(alpha, beta, gamma)``, shape (3,), [rad].
        jac_geometric: ``[J_v; J_w]``: linear and angular velocity of the tool
            in the world frame per joint speed, shape (6, n), [m/rad] / [1].
        jac_pose: Analytic Jacobian of ``[position; rpy]``, shape (6, n). Its
            angle rows grow as ``1 / cos(beta)``: roll-pitch-yaw is singular at
            ``|beta| = pi/2`` (gimbal lock), where they are huge but finite.
            A tracking task with angle weights there sees one enormous
            direction, and the priority solve's relative rank tolerance then
            counts the ordinary ones as zero: the task stops moving, position
            included, without a safe stop. Choose base and tool frames so the
            tracked orientation keeps ``|beta|`` well below pi/2 (the paper's
            tasks have beta = 0), or track tool axes (``rotation``) instead.
    """

    frames: NDArray[np.float64]
    tool: NDArray[np.float64]
    position: NDArray[np.float64]
    rotation: NDArray[np.float64]
    rpy: NDArray[np.float64]
    jac_geometric: NDArray[np.float64]
    jac_pose: NDArray[np.float64]

    @property
    def pose(self) -> NDArray[np.float64]:
        """``[x, y, z, alpha, beta, gamma]``, shape (6,), [m] / [rad]."""
        return np.concatenate([self.position, self.rpy])

    @property
    def jac_angular(self) -> NDArray[np.float64]:
        """World angular velocity Jacobian J_w, shape (3, n)."""
        return self.jac_geometric[3:]

    def axis_jacobian(self, k: int) -> NDArray[np.float64]:
        """Jacobian of tool axis k (0: u, 1: v, 2: w), shape (3, n).

        ``d(axis)/dt = omega x axis = -skew(axis) @ J_w @ qdot``.
        """
        axis = self.rotation[:, k]
        jw = self.jac_angular
        return np.cross(jw.T, axis).T


@dataclass(frozen=True)
class ModifiedDHChain:
    """A serial chain of revolute joints with a modified-DH table.

    Attributes:
        links: The DH rows, one per joint.
        base: World transform of the chain's frame 0, shape (4, 4).
        tool: Transform from the last joint frame to the tool frame, shape (4, 4).
        name: Label used in messages and plots.
    """

    links: tuple[DHLink, ...]
    base: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    tool: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    name: str = "chain"

    def __post_init__(self) -> None:
        if len(self.links) == 0:
            raise ConfigurationError("links", "needs at least one DH row")
        for name in ("base", "tool"):
            t = np.array(getattr(self, name), dtype=float)  # a copy: the caller's array may change
            if t.shape != (4, 4) or not np.all(np.isfinite(t)):
                raise ConfigurationError(name, "must be a finite 4x4 homogeneous transform")
            r = t[:3, :3]
            if not np.allclose(r @ r.T, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0:
                raise ConfigurationError(name, "rotation part is not a proper rotation")
            object.__setattr__(self, name, t)
        object.__setattr__(self, "links", tuple(self.links))
        for i, link in enumerate(self.links):
            if not isinstance(link, DHLink):
                raise ConfigurationError(f"links[{i}]", f"must be a DHLink, got {type(link).__name__} {link!r}")

    @property
    def dof(self) -> int:
        """Number of joints n."""
        return len(self.links)

    def link_transform(self, i: int, qi: float) -> NDArray[np.float64]:
        """``T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i + offset_i) Tz(d_i)``, shape (4, 4)."""
        link = self.links[i]
        ca, sa = np.cos(link.alpha), np.sin(link.alpha)
        th = qi + link.theta_offset
        ct, st = np.cos(th), np.sin(th)
        return np.array(
            [
                [ct, -st, 0.0, link.a],
                [st * ca, ct * ca, -sa, -sa * link.d],
                [st * sa, ct * sa, ca, ca * link.d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )

    def compute(self, q: ArrayLike) -> ChainState:
        """All kinematic quantities of the chain at configuration q.

        Args:
            q: Joint angles, shape (n,), [rad].

        Returns:
            The :class:`ChainState` at q.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof,):
            raise ValueError(f"{self.name}: q must have shape ({self.dof},), got {q.shape}")
        frames = np.empty((self.dof, 4, 4))
        t = self.base
        for i in range(self.dof):
            t = t @ self.link_transform(i, q[i])
            frames[i] = t
        tool = t @ self.tool
        p = tool[:3, 3]
        r = tool[:3, :3]
        z = frames[:, :3, 2]  # joint axes, (n, 3)
        o = frames[:, :3, 3]  # joint origins, (n, 3)
        jv = np.cross(z, p - o).T
        jw = z.T.copy()
        jac = np.vstack([jv, jw])
        rpy = rpy_from_matrix(r)
        jac_pose = np.vstack([jv, np.linalg.solve(rpy_rate_matrix(rpy), jw)])
        return ChainState(frames, tool, p.copy(), r.copy(), rpy, jac, jac_pose)

    def tool_pose(self, q: ArrayLike) -> NDArray[np.float64]:
        """``[x, y, z, alpha, beta, gamma]`` of the tool, shape (6,), [m] / [rad]."""
        return self.compute(q).pose
