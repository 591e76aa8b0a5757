"""The simulated ALOHA scene: gym-aloha ViperX arms and table, props, cameras, hand.

One :class:`AlohaScene` per episode. Robot embodiment: the right arm is driven through a mocap
weld by absolute end-effector poses, the left arm is parked (welded to a fixed mocap). Human
embodiment: the arms are not in the model at all (so they are neither rendered nor in the way)
and a floating, skin-coloured hand of capsules is moved by mocap; it holds an object through a
weld equality switched on at the grasp, as a stand-in for a human pinch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from ghost_logs.errors import SimError
from ghost_logs.geometry import intrinsics_from_fovy, make_transform, matrix_from_rotation_6d
from ghost_logs.log.records import CameraSpec, JointState
from sim.assets import aloha_assets_dir
from sim.geometry import MJCAM_TO_OPTICAL, look_at_xyaxes, quat_wxyz_from_matrix
from sim.objects import PROPS, RECEPTACLES, Prop, Receptacle
from sim.render import RgbdRenderer

EMBODIMENTS = ("robot", "human")
MIN_RESOLUTION, MAX_RESOLUTION = 32, 1280

# Right ViperX gripper geometry, measured from the finger meshes (gripper_link frame: x towards
# the fingertips). The finger links slide along y; q = finger joint position in [0.021, 0.057].
FINGER_Q_RANGE = (0.021, 0.057)
FINGER_INNER_Y = 0.02245      # inner pad face, |y| in the finger-link frame
FINGER_TIP_X = 0.0803         # a point 5 mm behind the tip, finger-link frame
FINGER_LINK_X = 0.0687        # finger-link origin in the gripper_link frame
GRIPPER_BASE_X = 0.064        # back of the fingers, gripper_link frame
GRASP_CENTRE_X = 0.135        # between the finger pads, gripper_link frame
MAX_OPENING_M = 2 * (FINGER_Q_RANGE[1] - FINGER_INNER_Y)
# Finger position gain: gym-aloha uses 200; the active arm squeezes harder so a plate held by its
# rim does not swing out of the pinch.
FINGER_KP = 1000
# ... but not so hard that a tall, light mug is squeezed out sideways: cap the pinch force.
FINGER_FORCE_N = 14.0

# Home pose of each arm (gym-aloha START_ARM_POSE), joints waist..wrist_rotate.
ARM_HOME = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])
ARM_FRICTIONLOSS = 1.0  # N m, active arm (see build_model)
ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")

# Workspace cameras: in front of the table on either side, like two tripod Kinects.
WORKSPACE_CAMERAS = {
    "left": (np.array([-0.20, 0.08, 0.46]), np.array([0.08, 0.54, 0.03])),
    "right": (np.array([0.36, 0.06, 0.46]), np.array([0.06, 0.55, 0.03])),
}
WRIST_CAMERA = "wrist"
# Wrist camera on the gripper, above the fingers looking along them (gripper_link frame).
WRIST_CAM_POS = np.array([-0.02, 0.0, 0.09])
WRIST_CAM_TARGET = np.array([0.26, 0.0, 0.0])

NEAR_PLANE_M = 0.01
SKIN_RGBA = "0.87 0.68 0.56 1"
# Hand geometry (hand frame, same convention as the gripper: x towards the fingertips, y across the pinch).
HAND_FINGER_BASE_Y = 0.018
HAND_FINGER_LEN = 0.07
HAND_FINGER_BASE_X = 0.03
HAND_GRASP_BACK = 0.012       # grasp centre sits this far behind the tip midpoint


@dataclass
class SceneConfig:
    """Scene and rendering settings. Defaults are sized for software OpenGL on a laptop CPU."""

    width: int = 160                 # pixels, all cameras
    height: int = 120
    control_hz: float = 15.0
    substeps: int = 30               # physics steps per control step -> timestep 1/450 s
    render: bool = True
    workspace_fovy_deg: float = 58.0  # Azure Kinect colour, vertical
    wrist_fovy_deg: float = 58.0      # RealSense D405-like
    depth_far_m: float = 3.0          # depth beyond this is logged as 0 (invalid/far)
    jpeg_quality: int = 90

    def __post_init__(self) -> None:
        for what, v in (("width", self.width), ("height", self.height)):
            if not isinstance(v, int | np.integer) or not MIN_RESOLUTION <= v <= MAX_RESOLUTION:
                raise SimError(
                    f"camera {what} {v!r} is not valid: use an integer from {MIN_RESOLUTION} to {MAX_RESOLUTION} "
                    f"pixels (default {SceneConfig.width}x{SceneConfig.height})"
                )
        if not self.control_hz > 0:
            raise SimError(f"control_hz must be positive, got {self.control_hz}")
        if self.substeps < 1:
            raise SimError(f"substeps must be >= 1, got {self.substeps}")
        if not 0 < self.workspace_fovy_deg < 170 or not 0 < self.wrist_fovy_deg < 170:
            raise SimError("camera fovy must lie in (0, 170) degrees")

    @property
    def timestep_s(self) -> float:
        return 1.0 / (self.control_hz * self.substeps)


@dataclass
class Layout:
    """Where the props are at the start of an episode: ``{name: (x, y, yaw_rad)}``."""

    props: dict[str, tuple[float, float, float]]
    receptacle: str
    target: str
    extra: dict[str, float] = field(default_factory=dict)


def _fmt(v: np.ndarray) -> str:
    return " ".join(f"{x:.6f}" for x in np.asarray(v, float).ravel())


def _scene_xml(layout: Layout, embodiment: str, cfg: SceneConfig) -> str:
    A = aloha_assets_dir()
    props = "\n    ".join(PROPS[n].body_xml(np.array(p[:2]), p[2]) for n, p in layout.props.items())
    rec = RECEPTACLES[layout.receptacle].body_xml()
    cams = []
    for name, (pos, target) in WORKSPACE_CAMERAS.items():
        xy = look_at_xyaxes(pos, target, np.array([0.0, 0.0, 1.0]))
        cams.append(f'<camera name="{name}" pos="{_fmt(pos)}" xyaxes="{_fmt(xy)}" fovy="{cfg.workspace_fovy_deg}"/>')
    cams_xml = "\n    ".join(cams)
    if embodiment == "robot":
        robot_assets = f'<include file="{A}/vx300s_dependencies.xml"/>'
        robot = f"""<include file="{A}/vx300s_left.xml"/>
    <include file="{A}/vx300s_right.xml"/>
    <body mocap="true" name="mocap_left" pos="-0.2 0.5 0.3"/>
    <body mocap="true" name="mocap_right" pos="0.2 0.5 0.3"/>"""
        # relpose given explicitly: the mocap pose *is* the gripper_link pose target.
        equality = """<weld body1="mocap_left" body2="vx300s_left/gripper_link" relpose="0 0 0 1 0 0 0" solref="0.01 1" solimp="0.9 0.95 0.001"/>
    <weld body1="mocap_right" body2="vx300s_right/gripper_link" relpose="0 0 0 1 0 0 0" solref="0.01 1" solimp="0.9 0.95 0.001"/>"""
        actuators = f"""<position ctrllimited="true" ctrlrange="0.021 0.057" joint="vx300s_left/left_finger" kp="200"/>
    <position ctrllimited="true" ctrlrange="-0.057 -0.021" joint="vx300s_left/right_finger" kp="200"/>
    <position ctrllimited="true" ctrlrange="0.021 0.057" joint="vx300s_right/left_finger" kp="{FINGER_KP}" forcelimited="true" forcerange="-{FINGER_FORCE_N} {FINGER_FORCE_N}"/>
    <position ctrllimited="true" ctrlrange="-0.057 -0.021" joint="vx300s_right/right_finger" kp="{FINGER_KP}" forcelimited="true" forcerange="-{FINGER_FORCE_N} {FINGER_FORCE_N}"/>"""
    else:
        robot_assets = ""
        # Visual-only capsules (no contacts): the hand holds objects through the welds below.
        vis = f'contype="0" conaffinity="0" rgba="{SKIN_RGBA}"'
        robot = f"""<body mocap="true" name="hand_palm" pos="0.2 0.45 0.3">
      <geom name="hand/palm" type="box" size="0.012 0.03 0.04" pos="0 0 -0.01" {vis}/>
      <geom name="hand/forearm" type="capsule" size="0.024" fromto="-0.03 0 -0.02 -0.3 0 -0.12" {vis}/>
    </body>
    <body mocap="true" name="hand_thumb" pos="0.2 0.45 0.3">
      <geom name="hand/thumb" type="capsule" size="0.009" fromto="0 0 0 {HAND_FINGER_LEN} 0 0" {vis}/>
    </body>
    <body mocap="true" name="hand_index" pos="0.2 0.45 0.3">
      <geom name="hand/index" type="capsule" size="0.008" fromto="0 0 0 {HAND_FINGER_LEN} 0 0" {vis}/>
    </body>"""
        equality = "\n    ".join(
            f'<weld name="attach_{n}" body1="hand_palm" body2="{n}" active="false" solref="0.005 1"/>' for n in layout.props
        )
        actuators = ""
    return f"""<mujoco model="ghost_aloha_{embodiment}">
  <compiler meshdir="{A}" angle="radian"/>
  <option timestep="{cfg.timestep_s:.8f}"/>
  <include file="{A}/scene.xml"/>
  {robot_assets}
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="{max(cfg.width, 640)}" offheight="{max(cfg.height, 480)}"/></visual>
  <worldbody>
    {robot}
    {rec}
    {props}
    {cams_xml}
  </worldbody>
  <equality>
    {equality}
  </equality>
  <actuator>
    {actuators}
  </actuator>
</mujoco>"""


def build_model(layout: Layout, embodiment: str, cfg: SceneConfig) -> mujoco.MjModel:
    """Compose the MJCF (gym-aloha files included from the installed package) and compile it."""
    if embodiment not in EMBODIMENTS:
        raise SimError(f"embodiment {embodiment!r} is not valid; choose one of {', '.join(EMBODIMENTS)}")
    spec = mujoco.MjSpec.from_string(_scene_xml(layout, embodiment, cfg))
    # gym-aloha's own cameras are not used (and some target arm bodies the human scene lacks).
    for cam in list(spec.cameras):
        if cam.name not in WORKSPACE_CAMERAS:
            spec.delete(cam)
    if embodiment == "robot":
        # gym-aloha's joint friction (30-60 N m) is tuned for its joint-space position control;
        # against a mocap weld it makes the gripper lag and tilt by ~15 deg in transport, which
        # swings held mugs out of line. A servo-driven follower holds its pose: keep it small.
        for j in ARM_JOINTS:
            spec.joint(f"vx300s_right/{j}").frictionloss = ARM_FRICTIONLOSS
        d = WRIST_CAM_TARGET - WRIST_CAM_POS
        d /= np.linalg.norm(d)
        up = np.array([0.0, 0.0, 1.0])
        x = np.cross(d, up)
        x /= np.linalg.norm(x)
        y = np.cross(x, d)
        R = np.stack([x, y, np.cross(x, y)], axis=1)
        spec.body("vx300s_right/gripper_link").add_camera(
            name=WRIST_CAMERA, pos=WRIST_CAM_POS.tolist(), quat=quat_wxyz_from_matrix(R).tolist(), fovy=cfg.wrist_fovy_deg
        )
    for light in spec.lights:
        light.castshadow = False
    model = spec.compile()
    # gym-aloha's near plane is 0.1 x extent (~0.2 m): it clips the fingers out of the wrist view.
    model.vis.map.znear = NEAR_PLANE_M / model.stat.extent
    return model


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
        self.hand_aperture_m = 0.08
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
            return self._hand_keypoints(self.hand_pose, self.hand_aperture_m)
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
    @staticmethod
    def _hand_keypoints(T: np.ndarray, aperture_m: float) -> np.ndarray:
        R, p = T[:3, :3], T[:3, 3]
        thumb_base, index_base, thumb_tip, index_tip = AlohaScene._finger_points(aperture_m)
        thumb = p + R @ thumb_tip
        index = p + R @ index_tip
        palm = p + R @ np.array([0.0, 0.0, 0.0])
        centre = 0.5 * (thumb + index) - R[:, 0] * HAND_GRASP_BACK
        return np.stack([palm, thumb, index, centre])

    @staticmethod
    def _finger_points(aperture_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        s = np.clip((aperture_m / 2 - HAND_FINGER_BASE_Y) / HAND_FINGER_LEN, -0.5, 0.9)
        c = np.sqrt(1 - s * s)
        tb = np.array([HAND_FINGER_BASE_X, -HAND_FINGER_BASE_Y, 0.0])
        ib = np.array([HAND_FINGER_BASE_X, HAND_FINGER_BASE_Y, 0.0])
        return tb, ib, tb + HAND_FINGER_LEN * np.array([c, -s, 0.0]), ib + HAND_FINGER_LEN * np.array([c, s, 0.0])

    def set_hand(self, T_world_hand: np.ndarray, aperture_m: float) -> None:
        """Human: place the hand (x towards the fingertips, y across the pinch) with a thumb-index aperture."""
        d = self.data
        R, p = T_world_hand[:3, :3], T_world_hand[:3, 3]
        self.hand_pose = np.array(T_world_hand, float)
        self.hand_aperture_m = float(aperture_m)
        tb, ib, tt, it = self._finger_points(aperture_m)
        d.mocap_pos[self._mocap_palm] = p
        d.mocap_quat[self._mocap_palm] = quat_wxyz_from_matrix(R)
        for mid, base, tip in ((self._mocap_thumb, tb, tt), (self._mocap_index, ib, it)):
            x = (tip - base) / np.linalg.norm(tip - base)
            z = np.array([0.0, 0.0, 1.0])
            y = np.cross(z, x)
            Rf = R @ np.stack([x, y, np.cross(x, y)], axis=1)
            d.mocap_pos[mid] = p + R @ base
            d.mocap_quat[mid] = quat_wxyz_from_matrix(Rf)

    def attach(self, prop: str | None) -> None:
        """Human: hold ``prop`` rigidly in the hand from now on (None releases)."""
        m, d = self.model, self.data
        for eq in self._attach_eq.values():
            d.eq_active[eq] = 0
        self.attached = prop
        if prop is None:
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
        return RECEPTACLES[self.layout.receptacle]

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
