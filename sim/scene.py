"""The simulated ALOHA scene at run time: state, controls, forward kinematics, cameras, hand.

One :class:`AlohaScene` per episode, compiled from :func:`sim.model.build_model`. The human hand
holds an object through a weld equality that :meth:`AlohaScene.close_hand` switches on only when
the object is actually between thumb and index (:data:`sim.hand.PINCH_TOLERANCE_M` of the pinch
centre); otherwise the pinch closes on air and nothing is held.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ghost_logs.errors import SimError
from ghost_logs.geometry import intrinsics_from_fovy, make_transform, matrix_from_rotation_6d
from ghost_logs.log.records import CameraSpec, JointState
from sim.geometry import MJCAM_TO_OPTICAL, quat_wxyz_from_matrix
from sim.hand import PINCH_TOLERANCE_M, TOUCH_M, finger_points, hand_keypoints
from sim.model import (  # noqa: F401 - re-exported: the scene's public names
    ARM_HOME,
    ARM_JOINTS,
    EMBODIMENTS,
    FINGER_INNER_Y,
    FINGER_LINK_X,
    FINGER_Q_RANGE,
    FINGER_TIP_X,
    GRASP_CENTRE_X,
    GRIPPER_BASE_X,
    MAX_OPENING_M,
    WORKSPACE_CAMERAS,
    WRIST_CAMERA,
    Layout,
    SceneConfig,
    build_model,
)
from sim.objects import PROPS, Prop, Receptacle
from sim.render import RgbdRenderer

HAND_OPEN_M = 0.08
HAND_WIDEST_M = 0.12


class AlohaScene:
    """A compiled scene with its state, controls, forward kinematics and cameras."""

    def __init__(self, layout: Layout, embodiment: str, cfg: SceneConfig | None = None) -> None:
        self.cfg = cfg or SceneConfig()
        self.layout = layout
        self.embodiment = embodiment
        self.model = build_model(layout, embodiment, self.cfg)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.prop_body = {n: m.body(n).id for n in layout.props}
        self.prop_geoms = {n: {g for g in range(m.ngeom) if m.geom_bodyid[g] == b} for n, b in self.prop_body.items()}
        self.camera_names = list(WORKSPACE_CAMERAS) + ([WRIST_CAMERA] if embodiment == "robot" else [])
        self._renderer: mujoco.Renderer | None = None
        self._rgbd: RgbdRenderer | None = None
        self.hand_aperture_m = self.commanded_aperture_m = HAND_OPEN_M
        self.held_aperture_m = 0.0
        self.hand_shift_m = 0.0  # holding: the hand's offset along its pinch axis, centred on the object
        self.hand_pose_commanded = np.eye(4)
        self.attached: str | None = None
        if embodiment == "robot":
            self._mocap_r = m.body("mocap_right").mocapid[0]
            self._mocap_l = m.body("mocap_left").mocapid[0]
            self._gripper = m.body("vx300s_right/gripper_link").id
            self._lfinger = m.body("vx300s_right/left_finger_link").id
            self._rfinger = m.body("vx300s_right/right_finger_link").id
            self.finger_geoms = (
                m.geom("vx300s_right/10_left_gripper_finger").id, m.geom("vx300s_right/10_right_gripper_finger").id
            )
            self.joint_names = [f"vx300s_right/{j}" for j in ARM_JOINTS] + [
                "vx300s_right/left_finger", "vx300s_right/right_finger"
            ]
            self._jadr = np.array([m.joint(j).qposadr[0] for j in self.joint_names])
        else:
            self._mocap_palm = m.body("hand_palm").mocapid[0]
            self._mocap_thumb = m.body("hand_thumb").mocapid[0]
            self._mocap_index = m.body("hand_index").mocapid[0]
            self._mocap_pinch = m.body("hand_pinch").mocapid[0]
            self._pinch_geom = m.geom("hand/pinch").id
            self._thumb_geom, self._index_geom = m.geom("hand/thumb").id, m.geom("hand/index").id
            self._attach_eq = {n: m.equality(f"attach_{n}").id for n in layout.props}
            self.hand_pose = np.eye(4)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        if self.embodiment == "robot":
            for side in ("left", "right"):
                for j, q in zip(ARM_JOINTS, ARM_HOME, strict=True):
                    d.qpos[m.joint(f"vx300s_{side}/{j}").qposadr[0]] = q
                d.qpos[m.joint(f"vx300s_{side}/left_finger").qposadr[0]] = 0.05
                d.qpos[m.joint(f"vx300s_{side}/right_finger").qposadr[0]] = -0.05
            mujoco.mj_forward(m, d)
            for side, mid in (("left", self._mocap_l), ("right", self._mocap_r)):
                b = m.body(f"vx300s_{side}/gripper_link").id
                d.mocap_pos[mid] = d.xpos[b]
                d.mocap_quat[mid] = d.xquat[b]
            d.ctrl[:] = [0.05, -0.05, 0.05, -0.05]
        else:
            self.attached = None
            self.held_aperture_m = self.hand_shift_m = 0.0
            self.hand_aperture_m = self.commanded_aperture_m = HAND_OPEN_M
            for eq in self._attach_eq.values():
                d.eq_active[eq] = 0
        mujoco.mj_forward(m, d)
        self.initial_prop_pos = {n: d.xpos[b].copy() for n, b in self.prop_body.items()}

    @property
    def dt_s(self) -> float:
        return 1.0 / self.cfg.control_hz

    def settle(self, steps: int) -> None:
        """Run physics for ``steps`` control periods with the current commands (not logged)."""
        for _ in range(steps * self.cfg.substeps):
            mujoco.mj_step(self.model, self.data)
        self.initial_prop_pos = {n: self.data.xpos[b].copy() for n, b in self.prop_body.items()}

    # ------------------------------------------------------------------ robot control
    def apply_action(self, action: np.ndarray) -> None:
        """Robot: absolute 10-D action of the ``ee`` frame: position m (3), 6D rotation (6), gripper opening m (1).

        ``ee`` is the platform's gripper frame (``ghost_logs.geometry``): origin at the gripper-base
        keypoint, x towards the fingertips, y from the right to the left fingertip.
        """
        a = np.asarray(action, float)
        if a.shape != (10,) or not np.all(np.isfinite(a)):
            raise SimError(f"robot action must be 10 finite numbers (pos 3, rot6d 6, gripper 1), got shape {a.shape}")
        d = self.data
        R = matrix_from_rotation_6d(a[3:9])
        d.mocap_pos[self._mocap_r] = a[:3] - R[:, 0] * GRIPPER_BASE_X
        d.mocap_quat[self._mocap_r] = quat_wxyz_from_matrix(R)
        q = np.clip(a[9] / 2 + FINGER_INNER_Y, *FINGER_Q_RANGE)
        d.ctrl[2], d.ctrl[3] = q, -q

    def step_physics(self) -> None:
        mujoco.mj_step(self.model, self.data, nstep=self.cfg.substeps)

    def ee_pose(self) -> np.ndarray:
        """(4, 4) T_world_ee: the right gripper's ``ee`` frame (robot) or the hand frame (human)."""
        if self.embodiment == "human":
            return self.hand_pose.copy()
        d = self.data
        R = d.xmat[self._gripper].reshape(3, 3)
        return make_transform(R, d.xpos[self._gripper] + R[:, 0] * GRIPPER_BASE_X)

    def gripper_opening_m(self) -> float:
        """Distance between the inner finger pads (robot) or thumb and index tips (human), m."""
        kp = self.keypoints()
        return float(np.linalg.norm(kp[1] - kp[2]))

    def keypoints(self) -> np.ndarray:
        """(4, 3) world m. Robot: gripper base, left tip, right tip, grasp centre (forward kinematics).
        Human: palm, thumb tip, index tip, grasp centre (ground truth, before tracker noise)."""
        d = self.data
        if self.embodiment == "human":
            return hand_keypoints(self.hand_pose, self.hand_aperture_m)
        Rg, pg = d.xmat[self._gripper].reshape(3, 3), d.xpos[self._gripper]
        Rl, pl = d.xmat[self._lfinger].reshape(3, 3), d.xpos[self._lfinger]
        Rr, pr = d.xmat[self._rfinger].reshape(3, 3), d.xpos[self._rfinger]
        left = pl + Rl @ np.array([FINGER_TIP_X, -FINGER_INNER_Y, 0.0])
        right = pr + Rr @ np.array([FINGER_TIP_X, FINGER_INNER_Y, 0.0])
        base = pg + Rg @ np.array([GRIPPER_BASE_X, 0.0, 0.0])
        centre = pg + Rg @ np.array([GRASP_CENTRE_X, 0.0, 0.0])
        # The grasp centre lies between the pads: project onto the pad midline.
        mid = 0.5 * (left + right)
        centre = centre + (mid - centre) - Rg[:, 0] * ((mid - centre) @ Rg[:, 0])
        return np.stack([base, left, right, centre])

    def joint_state(self) -> JointState:
        return JointState(names=list(self.joint_names), position=self.data.qpos[self._jadr].copy())

    def finger_contacts(self, prop: str) -> tuple[bool, bool]:
        """Whether the left / right finger pad touches ``prop``."""
        d = self.data
        geoms = self.prop_geoms[prop]
        lf, rf = self.finger_geoms
        left = right = False
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom1, c.geom2
            if g1 in geoms or g2 in geoms:
                other = g2 if g1 in geoms else g1
                left |= other == lf
                right |= other == rf
        return left, right

    # ------------------------------------------------------------------ human hand
    def set_hand(self, T_world_hand: np.ndarray, aperture_m: float) -> None:
        """Human: place the hand (x towards the fingertips, y across the pinch) with a commanded
        thumb-index aperture. Holding an object, the fingers stop at its surface."""
        d = self.data
        self.hand_pose_commanded = np.array(T_world_hand, float)
        R = T_world_hand[:3, :3]
        p = T_world_hand[:3, 3] + (R[:, 1] * self.hand_shift_m if self.attached else 0.0)
        self.hand_pose = make_transform(R, p)
        self.commanded_aperture_m = float(aperture_m)
        shown = max(float(aperture_m), self.held_aperture_m) if self.attached else float(aperture_m)
        self.hand_aperture_m = shown
        tb, ib, tt, it = finger_points(shown)
        d.mocap_pos[self._mocap_palm] = p
        d.mocap_quat[self._mocap_palm] = quat_wxyz_from_matrix(R)
        for mid, base, tip in ((self._mocap_thumb, tb, tt), (self._mocap_index, ib, it)):
            x = (tip - base) / np.linalg.norm(tip - base)
            z = np.array([0.0, 0.0, 1.0])
            y = np.cross(z, x)
            Rf = R @ np.stack([x, y, np.cross(x, y)], axis=1)
            d.mocap_pos[mid] = p + R @ base
            d.mocap_quat[mid] = quat_wxyz_from_matrix(Rf)
        d.mocap_pos[self._mocap_pinch] = hand_keypoints(self.hand_pose, shown)[3]

    def _distance(self, geom: int, prop: str, distmax: float = 0.05) -> float:
        """Smallest signed distance (m) from ``geom`` to any geom of ``prop``, capped at ``distmax``."""
        return min(mujoco.mj_geomDistance(self.model, self.data, geom, g, distmax, None) for g in self.prop_geoms[prop])

    def pinch_distance_m(self, prop: str) -> float:
        """Distance from the pinch centre to ``prop``'s surface (negative: inside it)."""
        mujoco.mj_kinematics(self.model, self.data)
        return self._distance(self._pinch_geom, prop)

    def hand_contacts(self, prop: str) -> tuple[bool, bool]:
        """Whether the thumb / index capsule touches ``prop``: its surface within :data:`TOUCH_M`
        of the object's, outside or in (the capsules do not collide, so a finger can pass through)."""
        mujoco.mj_kinematics(self.model, self.data)
        return (abs(self._distance(self._thumb_geom, prop)) <= TOUCH_M,
                abs(self._distance(self._index_geom, prop)) <= TOUCH_M)

    def close_hand(self) -> str | None:
        """Human: the pinch closes. Attaches the prop whose surface is within
        :data:`PINCH_TOLERANCE_M` of the pinch centre (the nearest, if several) and returns its
        name; with nothing between thumb and index the fingers close on air and it returns None.

        Holding, the fingers rest on the object's surface: the hand closes and centres itself on it
        (the hand gives way, not the object) until thumb and index both touch.
        """
        mujoco.mj_kinematics(self.model, self.data)
        near = sorted((self._distance(self._pinch_geom, n), n) for n in self.prop_body)
        if not near or near[0][0] > PINCH_TOLERANCE_M:
            self.attach(None)
            return None
        prop = near[0][1]
        self.attached = prop  # so that set_hand shows the held aperture
        aperture = self.hand_aperture_m
        for _ in range(4):
            d_thumb, d_index = self._distance(self._thumb_geom, prop), self._distance(self._index_geom, prop)
            # thumb at -y, index at +y: shift towards the farther finger, close by both gaps
            self.hand_shift_m += 0.5 * (d_thumb - d_index)
            aperture = float(np.clip(aperture - d_thumb - d_index, 0.0, HAND_WIDEST_M))
            self.held_aperture_m = aperture
            self.set_hand(self.hand_pose_commanded, aperture)
            mujoco.mj_kinematics(self.model, self.data)
        self.attach(prop)
        return prop

    def attach(self, prop: str | None) -> None:
        """Human: hold ``prop`` rigidly in the hand from now on (None releases)."""
        m, d = self.model, self.data
        for eq in self._attach_eq.values():
            d.eq_active[eq] = 0
        self.attached = prop
        if prop is None:
            self.hand_shift_m = 0.0
            return
        mujoco.mj_forward(m, d)
        eq = self._attach_eq[prop]
        b1, b2 = m.eq_obj1id[eq], m.eq_obj2id[eq]
        # Weld data: anchor (3), relpose pos (3), relpose quat (4), torquescale. relpose = body2 in body1.
        R1, p1 = d.xmat[b1].reshape(3, 3), d.xpos[b1]
        R2, p2 = d.xmat[b2].reshape(3, 3), d.xpos[b2]
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = R1.T @ (p2 - p1)
        m.eq_data[eq, 6:10] = quat_wxyz_from_matrix(R1.T @ R2)
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1

    # ------------------------------------------------------------------ props
    def prop_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.prop_body[name]].copy()

    def prop_rot(self, name: str) -> np.ndarray:
        return self.data.xmat[self.prop_body[name]].reshape(3, 3).copy()

    def prop_speed(self, name: str) -> float:
        """Linear speed of the prop's body origin, m/s."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self.prop_body[name], vel, 0)
        return float(np.linalg.norm(vel[3:]))

    @property
    def receptacle(self) -> Receptacle:
        """The task's receptacle, where this layout placed it."""
        return self.layout.placed_receptacle(self.layout.receptacle)

    @property
    def receptacles(self) -> dict[str, Receptacle]:
        """Every receptacle in the scene, where this layout placed it."""
        return {n: self.layout.placed_receptacle(n) for n in self.layout.receptacles}

    @property
    def target(self) -> Prop:
        return PROPS[self.layout.target]

    # ------------------------------------------------------------------ cameras
    def camera_world_poses(self) -> dict[str, np.ndarray]:
        """``{cam: T_world_optical (4, 4)}`` of every camera as it renders now."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        out = {}
        for name in self.camera_names:
            cid = self.model.camera(name).id
            out[name] = make_transform(self.data.cam_xmat[cid].reshape(3, 3), self.data.cam_xpos[cid]) @ MJCAM_TO_OPTICAL
        return out

    def camera_specs(self) -> list[CameraSpec]:
        """Calibration of every camera. The workspace cameras are fixed in ``world``; the wrist
        camera is mounted on the gripper (``parent_frame="ee"``): its mount ``T_ee_optical`` is
        constant and its world pose per step follows from the logged ``ee`` pose."""
        poses = self.camera_world_poses()
        out = []
        for name in self.camera_names:
            K = intrinsics_from_fovy(float(self.model.cam_fovy[self.model.camera(name).id]), self.cfg.width, self.cfg.height)
            common = dict(name=name, K=K, width=self.cfg.width, height=self.cfg.height, D=np.zeros(5), color_format="jpeg")
            if name == WRIST_CAMERA:
                T_ee_optical = np.linalg.inv(self.ee_pose()) @ poses[name]
                out.append(CameraSpec(**common, has_depth=False, parent_frame="ee", T_parent_optical=T_ee_optical))
            else:
                out.append(CameraSpec(**common, has_depth=True, T_world_optical=poses[name]))
        return out

    @property
    def renderer(self) -> mujoco.Renderer:
        """MuJoCo's own renderer, for segmentation renders (tests, debugging)."""
        if self._renderer is None:
            r = mujoco.Renderer(self.model, self.cfg.height, self.cfg.width)
            # Software OpenGL: everything that costs fill rate and buys nothing for learning is off.
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                         mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG):
                r.scene.flags[flag] = 0
            self._renderer = r
        return self._renderer

    def render(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Render every camera: ``color[cam]`` (H, W, 3) uint8 RGB; ``depth_mm[cam]`` (H, W) uint16, 0 = invalid/far.

        Colour and depth of a camera come from one draw (:class:`sim.render.RgbdRenderer`).
        """
        if self._rgbd is None:
            self._rgbd = RgbdRenderer(self.model, self.cfg.width, self.cfg.height)
        color: dict[str, np.ndarray] = {}
        depth: dict[str, np.ndarray] = {}
        for name in self.camera_names:
            rgb, z_m = self._rgbd.render(self.data, name, depth=name != WRIST_CAMERA)
            color[name] = rgb
            if z_m is not None:
                depth[name] = depth_to_mm(z_m, self.cfg.depth_far_m)
        return color, depth

    def render_segmentation(self, camera: str, only_geoms: set[int] | None = None) -> np.ndarray:
        """(H, W, 2) int32: object id and object type per pixel (MuJoCo segmentation render).

        ``only_geoms``: render just these geoms (nothing occludes them), e.g. to check calibration.
        """
        r = self.renderer
        opt = None
        saved = self.model.geom_group.copy()
        if only_geoms is not None:
            hidden = np.array([g not in only_geoms for g in range(self.model.ngeom)])
            self.model.geom_group[hidden] = 5
            opt = mujoco.MjvOption()
            opt.geomgroup[5] = 0
        try:
            r.update_scene(self.data, camera=camera, scene_option=opt)
        finally:
            self.model.geom_group[:] = saved
        r.enable_segmentation_rendering()
        try:
            return r.render().copy()
        finally:
            r.disable_segmentation_rendering()

    def close(self) -> None:
        if self._rgbd is not None:
            self._rgbd.close()
            self._rgbd = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def depth_to_mm(z_m: np.ndarray, far_m: float) -> np.ndarray:
    """MuJoCo z-depth (m along the optical axis) -> uint16 mm; beyond ``far_m`` or non-finite -> 0."""
    z = np.asarray(z_m, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0) & (z < far_m)
    out = np.zeros(z.shape, dtype=np.uint16)
    out[valid] = np.clip(np.rint(z[valid] * 1000.0), 1, 65535).astype(np.uint16)
    return out
