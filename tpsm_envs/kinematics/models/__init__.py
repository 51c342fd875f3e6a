"""Robot models as data (DH tables with units and sources)."""

from tpsm_envs.kinematics.models.puma762 import PUMA762_DH, puma762

__all__ = ["PUMA762_DH", "puma762"]
