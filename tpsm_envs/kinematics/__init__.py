"""Robot kinematics: planar nR chains and modified-DH serial chains.

Never imports gymnasium, pettingzoo or torch (DESIGN, contracts).
"""

from tpsm_envs.kinematics.dh import ChainState, DHLink, ModifiedDHChain
from tpsm_envs.kinematics.models.puma762 import PUMA762_DH, puma762
from tpsm_envs.kinematics.planar import PlanarChain

__all__ = ["PUMA762_DH", "ChainState", "DHLink", "ModifiedDHChain", "PlanarChain", "puma762"]
