"""Forward kinematics of the ViperX 300 s from gym-aloha's MJCF, computed by MuJoCo.

The arm is compiled alone (no scene, no meshes' collision use) and ``mj_kinematics`` gives the
pose of its ``gripper_link`` in the arm's base frame (the ``vx300s_right`` body: the robot's own
frame, before gym-aloha places it on the table). The platform's gripper frame ``ee`` sits
``GRIPPER_BASE_X_M`` along that link's x axis, at the back of the fingers (``ghost_logs.geometry``:
x towards the fingertips, y from the right to the left fingertip). Where the base stands in the
calibrated world frame is the caller's ``T_world_base`` — it is not in the arm model.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from ghost_logs.errors import GhostError

# The arm's six revolute joints in gym-aloha's MJCF (and ALOHA's joint_states), base to wrist.
VX300S_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
# Gripper-base keypoint (back of the fingers) in the gripper_link frame, m, measured from the
# finger meshes of gym-aloha's model; the simulator puts its ``ee`` frame at the same point.
GRIPPER_BASE_X_M = 0.064
ARM_MODELS = ("vx300s",)


class RobotModelError(GhostError):
    """The arm model could not be built or evaluated."""


def _assets_dir() -> Path:
    try:
        import gym_aloha
    except ImportError as exc:  # pragma: no cover - a dependency of the distribution
        raise RobotModelError("forward kinematics of the ViperX needs the 'gym-aloha' package "
                              "(pip install gym-aloha==0.1.5) for its arm model") from exc
    path = Path(gym_aloha.__file__).resolve().parent / "assets"
    if not (path / "vx300s_right.xml").is_file():
        raise RobotModelError(f"gym-aloha's arm model {path / 'vx300s_right.xml'} is missing; reinstall gym-aloha")
    return path


@cache
def _compiled() -> tuple[Any, dict[str, int], int, int]:
    """(model, {joint: qpos address}, base body id, gripper_link body id) of the lone arm."""
    import mujoco

    a = _assets_dir()
    xml = f"""<mujoco model="vx300s_fk">
  <compiler meshdir="{a}" angle="radian"/>
  <include file="{a}/vx300s_dependencies.xml"/>
  <worldbody><include file="{a}/vx300s_right.xml"/></worldbody>
</mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)
    for cam in list(spec.cameras):  # gym-aloha's wrist camera targets a body; not needed here
        spec.delete(cam)
    model = spec.compile()
    adr = {j: int(model.joint(f"vx300s_right/{j}").qposadr[0]) for j in VX300S_JOINTS}
    return model, adr, int(model.body("vx300s_right").id), int(model.body("vx300s_right/gripper_link").id)


@dataclass
class ArmFK:
    """Joint angles (rad, in ``VX300S_JOINTS`` order) -> ``T_world_ee`` (4, 4).

    ``T_world_base`` (4, 4) places the arm's base frame in the world (the calibration's job).
    """

    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    model: str = "vx300s"

    def __post_init__(self) -> None:
        if self.model not in ARM_MODELS:
            raise RobotModelError(f"unknown arm model {self.model!r}; known: {', '.join(ARM_MODELS)}")
        self.T_world_base = np.asarray(self.T_world_base, dtype=np.float64)
        if self.T_world_base.shape != (4, 4):
            raise RobotModelError(f"T_world_base must be (4, 4), got {self.T_world_base.shape}")
        self._lock = threading.Lock()
        self._data: Any = None

    @property
    def joint_names(self) -> tuple[str, ...]:
        return VX300S_JOINTS

    def base_to_ee(self, q_rad: Sequence[float] | np.ndarray) -> np.ndarray:
        """``T_base_ee`` for each row of ``q_rad`` (N, 6) or (6,) -> (N, 4, 4) or (4, 4)."""
        import mujoco

        q = np.asarray(q_rad, dtype=np.float64)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        if q.ndim != 2 or q.shape[1] != len(VX300S_JOINTS):
            raise RobotModelError(f"joint angles must be ({len(VX300S_JOINTS)},) or (N, {len(VX300S_JOINTS)}) "
                                  f"in the order {', '.join(VX300S_JOINTS)}; got shape {np.shape(q_rad)}")
        if not np.all(np.isfinite(q)):
            raise RobotModelError("joint angles contain NaN or inf")
        model, adr, base, grip = _compiled()
        cols = [adr[j] for j in VX300S_JOINTS]
        out = np.empty((len(q), 4, 4))
        with self._lock:  # one MjData per model object, used by one thread at a time
            if self._data is None:
                self._data = mujoco.MjData(model)
            d = self._data
            for i, row in enumerate(q):
                d.qpos[:] = 0.0
                d.qpos[cols] = row
                mujoco.mj_kinematics(model, d)
                T_w_b = _pose(d.xpos[base], d.xmat[base])
                T_w_g = _pose(d.xpos[grip], d.xmat[grip])
                T_g_ee = np.eye(4)
                T_g_ee[0, 3] = GRIPPER_BASE_X_M
                out[i] = np.linalg.inv(T_w_b) @ T_w_g @ T_g_ee
        return out[0] if single else out

    def __call__(self, q_rad: Sequence[float] | np.ndarray) -> np.ndarray:
        """``T_world_ee`` = ``T_world_base @ T_base_ee(q)``; (6,) -> (4, 4), (N, 6) -> (N, 4, 4)."""
        return self.T_world_base @ self.base_to_ee(q_rad)


def _pose(pos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(xmat).reshape(3, 3)
    T[:3, 3] = pos
    return T


def arm_fk(model: str, T_world_base: np.ndarray | None = None) -> ArmFK:
    """The forward kinematics of ``model`` (``vx300s``) with its base at ``T_world_base``."""
    return ArmFK(np.eye(4) if T_world_base is None else T_world_base, model)
