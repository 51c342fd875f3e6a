"""Planar serial chains of revolute joints (paper, Section 7, eqs. 45-46)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tpsm_envs._checks import is_number, real_array
from tpsm_envs.errors import ConfigurationError

__all__ = ["PlanarChain"]


@dataclass(frozen=True)
class PlanarChain:
    """A planar nR chain: n revolute joints about the world Z axis.

    Joint angles are relative (each measured from the previous link), so the
    absolute angle of link ``j`` is ``base_angle + q_1 + ... + q_j``, as in the
    paper's eqs. (45)-(46).

    Attributes:
        link_lengths: Length of each moving link, shape (n,), [m].
        base: Position of the first joint in the world frame, shape (2,), [m].
        base_angle: Angle of the zero direction of joint 1, [rad]; the paper
            uses 0 (the world X axis).
    """

    link_lengths: tuple[float, ...]
    base: tuple[float, float] = (0.0, 0.0)
    base_angle: float = 0.0

    def __post_init__(self) -> None:
        lengths = real_array(self.link_lengths)
        if lengths is None or lengths.ndim != 1 or lengths.size == 0:
            raise ConfigurationError(
                "link_lengths", f"must be a sequence of one length per link (at least one), got {self.link_lengths!r}"
            )
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0.0):
            raise ConfigurationError("link_lengths", f"must be finite and > 0, got {self.link_lengths}")
        base = real_array(self.base)
        if base is None or base.shape != (2,) or not np.all(np.isfinite(base)):
            raise ConfigurationError("base", f"must be two finite numbers, got {self.base!r}")
        if not (is_number(self.base_angle) and np.isfinite(self.base_angle)):
            raise ConfigurationError("base_angle", f"must be a finite number [rad], got {self.base_angle!r}")
        object.__setattr__(self, "link_lengths", tuple(float(x) for x in lengths))
        object.__setattr__(self, "base", (float(base[0]), float(base[1])))

    @property
    def dof(self) -> int:
        """Number of joints n."""
        return len(self.link_lengths)

    @property
    def reach(self) -> float:
        """Largest distance from the base any link end can reach, [m]."""
        return float(sum(self.link_lengths))

    def _angles(self, q: ArrayLike) -> NDArray[np.float64]:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof,):
            raise ValueError(f"q must have shape ({self.dof},), got {q.shape}")
        return self.base_angle + np.cumsum(q)

    def points(self, q: ArrayLike) -> NDArray[np.float64]:
        """End points of the moving links, eqs. (45)-(46).

        Args:
            q: Joint angles, shape (n,), [rad].

        Returns:
            Positions ``[x_i, y_i]`` of the end of link i = 1..n, shape (n, 2), [m].
        """
        theta = self._angles(q)
        steps = np.asarray(self.link_lengths)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        return np.asarray(self.base) + np.cumsum(steps, axis=0)

    def point_jacobians(self, q: ArrayLike) -> NDArray[np.float64]:
        """Jacobians of the link end points with respect to q.

        Args:
            q: Joint angles, shape (n,), [rad].

        Returns:
            ``J[i, :, j] = d(point_i) / d(q_j)``, shape (n, 2, n), [m/rad].
            Zero for j > i (a joint does not move the links before it).
        """
        theta = self._angles(q)
        steps = np.asarray(self.link_lengths)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        pts = np.cumsum(steps, axis=0)
        n = self.dof
        jac = np.zeros((n, 2, n))
        # Joint j sits at the end of link j-1 (the base for j = 0); rotating it
        # moves point i (i >= j) by z x (p_i - p_joint_j).
        joints = np.vstack([np.zeros((1, 2)), pts[:-1]])
        for j in range(n):
            rel = pts[j:] - joints[j]
            jac[j:, 0, j] = -rel[:, 1]
            jac[j:, 1, j] = rel[:, 0]
        return jac
