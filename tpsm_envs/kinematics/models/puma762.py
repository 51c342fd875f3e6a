"""PUMA-762 kinematic model.

Source: the paper's Table 1 (Section 8.1). Its columns are alpha_{i-1}, a_{i-1},
d_i, theta_i, i.e. Craig's *modified* DH convention, whatever the caption says
(NOTES). ``d_6 = 0.211 m`` includes the gripper. Units: rad and m.

The model is data only; the algorithms live in
:class:`tpsm_envs.kinematics.dh.ModifiedDHChain`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.kinematics.dh import DHLink, ModifiedDHChain

__all__ = ["PUMA762_DH", "puma762"]

#: Table 1: (alpha_{i-1} [rad], a_{i-1} [m], d_i [m]); theta_i = q_i.
PUMA762_DH: tuple[DHLink, ...] = (
    DHLink(alpha=0.0, a=0.0, d=0.0),
    DHLink(alpha=-np.pi / 2, a=0.0, d=0.0),
    DHLink(alpha=0.0, a=0.65, d=0.19),
    DHLink(alpha=-np.pi / 2, a=0.0, d=0.6),
    DHLink(alpha=np.pi / 2, a=0.0, d=0.0),
    DHLink(alpha=-np.pi / 2, a=0.0, d=0.211),
)


def puma762(base: NDArray[np.float64] | None = None, name: str = "puma762") -> ModifiedDHChain:
    """A PUMA-762 chain with the given world base transform (default: identity)."""
    return ModifiedDHChain(PUMA762_DH, base=np.eye(4) if base is None else base, name=name)
