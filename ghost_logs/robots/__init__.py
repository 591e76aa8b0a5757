"""Arm models the importers need: forward kinematics of the ViperX 300 s (ALOHA's arm).

Imports ``mujoco`` and ``gym_aloha`` (for the arm's MJCF) only when a model is first built; imports
nothing of ``sim``. ``ghost_logs.ingest`` uses it for recordings that carry joint states but no
end-effector pose (ACT's HDF5 files, bags without ``robot_state_publisher``).
"""

from __future__ import annotations

from ghost_logs.robots.fk import ARM_MODELS, ArmFK, arm_fk

__all__ = ["ARM_MODELS", "ArmFK", "arm_fk"]
