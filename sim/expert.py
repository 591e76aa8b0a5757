"""Scripted demonstrators: a waypoint expert that plays the teleoperator, and the same skill
performed by a simulated human hand.

The plan is a sequence of grasp-centre waypoints (approach, descend, close, lift, transport,
lower, release, retreat, settle) read off the scene as a teleoperator would see it, with
randomised timing, noise on the waypoints and occasional corrections (an aim that misses by a
few centimetres and is corrected). All randomness comes from the ``np.random.Generator`` passed in.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

from ghost_logs.errors import SimError
from ghost_logs.geometry import rotation_6d_from_matrix
from sim.geometry import slerp_rotation, top_down_rotation
from sim.model import GRASP_CENTRE_X, GRIPPER_BASE_X, MAX_OPENING_M
from sim.objects import PROPS, Receptacle
from sim.scene import AlohaScene

ROBOT_BASE_XY = np.array([0.469, 0.5])  # right arm base; plates are pinched at the rim facing it
# How far the fingertips reach below the grasp centre, pointing down (measured: 14 mm robot, 12 mm hand).
TIP_BELOW_CENTRE_M = 0.015


@dataclass
class ExpertConfig:
    """Randomisation of the scripted demonstrations (metres, seconds, m/s)."""

    speed_mps: tuple[float, float] = (0.16, 0.26)   # per-episode mean speed, uniform range
    segment_jitter: float = 0.25                    # per-segment duration factor in [1-j, 1+j]
    waypoint_noise_m: float = 0.01                  # std of the free-space waypoints
    aim_noise_m: float = 0.0015                     # std of the grasp point (the operator's aim)
    place_noise_m: float = 0.015                    # std of where in/on the target it is put
    correction_prob: float = 0.3                    # chance of a missed aim that gets corrected
    correction_m: tuple[float, float] = (0.015, 0.035)
    dwell_steps: tuple[int, int] = (3, 6)           # pause at close/open, inclusive range
    settle_steps: tuple[int, int] = (6, 9)          # still at the end so the object comes to rest
    hover_m: float = 0.09                           # approach height above the grasp point

    def __post_init__(self) -> None:
        lo, hi = self.speed_mps
        if not 0 < lo <= hi:
            raise SimError(f"expert speed range must satisfy 0 < low <= high, got {self.speed_mps}")
        if not 0 <= self.segment_jitter < 1:
            raise SimError(f"segment_jitter must lie in [0, 1), got {self.segment_jitter}")
        if not 0 <= self.correction_prob <= 1:
            raise SimError(f"correction_prob must lie in [0, 1], got {self.correction_prob}")
        for what, v in (("waypoint_noise_m", self.waypoint_noise_m), ("aim_noise_m", self.aim_noise_m),
                        ("place_noise_m", self.place_noise_m)):
            if v < 0:
                raise SimError(f"{what} must be >= 0, got {v}")


@dataclass
class Command:
    """One control step of the plan: grasp-centre target (3,), orientation (3, 3), opening m, event."""

    grasp_centre: np.ndarray
    R: np.ndarray
    opening_m: float
    closed: bool
    event: str = ""    # "close" | "open" at the step the gripper is commanded to change


# A prop tilted less than this lies flat for the planners (its grasp point is read as if level).
FLAT_TILT_RAD = np.deg2rad(2.0)


def with_tilt(R_body: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """A grasp point's offset (3,) from a prop's origin, planned as if the prop lay level, turned
    with the prop's tilt (the rotation taking world z to its up axis): a plate resting at a slant
    on something is pinched where its rim is. Exactly ``offset`` for a prop lying flat."""
    up = R_body[:, 2]
    tilt = float(np.arccos(np.clip(up[2], -1.0, 1.0)))
    if tilt < FLAT_TILT_RAD:
        return offset
    axis = np.cross([0.0, 0.0, 1.0], up)
    q, M = np.zeros(4), np.zeros(9)
    mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), tilt)
    mujoco.mju_quat2Mat(M, q)
    return M.reshape(3, 3) @ offset


def _min_jerk(s: float) -> float:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def jaw_yaw(theta: float) -> float:
    """The gripper is symmetric under 180 degrees: pick the jaw yaw closest to -pi/2 (the arm's natural)."""
    cands = [np.arctan2(np.sin(theta + k * np.pi), np.cos(theta + k * np.pi)) for k in (0, 1)]
    return float(min(cands, key=lambda y: abs(np.arctan2(np.sin(y + np.pi / 2), np.cos(y + np.pi / 2)))))


class Planner:
    """Plans and streams :class:`Command`s for one pick-and-place episode."""

    def __init__(self, scene: AlohaScene, rng: np.random.Generator, cfg: ExpertConfig) -> None:
        self.scene, self.rng, self.cfg = scene, rng, cfg
        self.speed = float(rng.uniform(*cfg.speed_mps))
        self.pos = np.zeros(3)
        self.R = np.eye(3)
        self.opening = MAX_OPENING_M
        self.closed = False
        self.step = 0
        self.events: list[tuple[int, str]] = []
        self.phase = ""  # the segment of the last command: approach, descend, close, lift, carry, lower, ...
        self.pre_open = min(PROPS[scene.layout.target].grasp_width_m + 0.02, MAX_OPENING_M)

    # -------------------------------------------------------------- motion primitives
    def _n_steps(self, dist_m: float, min_steps: int = 3) -> int:
        j = self.cfg.segment_jitter
        dur = dist_m / self.speed * self.rng.uniform(1 - j, 1 + j)
        return max(min_steps, int(np.ceil(dur * self.scene.cfg.control_hz)))

    def move(self, target: np.ndarray, R: np.ndarray | None = None, opening: float | None = None,
             min_steps: int = 3) -> Iterator[Command]:
        p0, R0, o0 = self.pos.copy(), self.R.copy(), self.opening
        R1 = self.R if R is None else R
        o1 = self.opening if opening is None else opening
        ang = np.arccos(np.clip((np.trace(R0.T @ R1) - 1) / 2, -1, 1))
        n = self._n_steps(float(np.linalg.norm(target - p0)) + 0.05 * ang, min_steps)
        for i in range(1, n + 1):
            s = self.profile(i / n)
            self.pos = p0 + s * (target - p0)
            self.R = slerp_rotation(R0, R1, s)
            self.opening = o0 + s * (o1 - o0)
            yield self._cmd()

    def profile(self, t: float) -> float:
        """Progress along a segment at normalised time ``t`` in [0, 1]: minimum jerk."""
        return _min_jerk(t)

    def hold(self, n: int, event: str = "") -> Iterator[Command]:
        for i in range(n):
            yield self._cmd(event if i == 0 else "")

    def gripper(self, opening: float, closed: bool) -> Iterator[Command]:
        """Command the gripper at once (a teleoperator squeezing the leader's trigger) and dwell."""
        self.opening, self.closed = opening, closed
        event = "close" if closed else "open"
        self.events.append((self.step, event))
        yield from self.hold(int(self.rng.integers(self.cfg.dwell_steps[0], self.cfg.dwell_steps[1] + 1)), event)

    def current(self) -> Command:
        """The command for the current target, without advancing the step clock."""
        return Command(self.pos.copy(), self.R.copy(), float(self.opening), self.closed)

    def _cmd(self, event: str = "") -> Command:
        self.step += 1
        return Command(self.pos.copy(), self.R.copy(), float(self.opening), self.closed, event)

    # -------------------------------------------------------------- the skill
    def grasp_target(self) -> tuple[np.ndarray, float, float]:
        """Grasp-centre point (3,), jaw yaw (rad) and the width to close onto, read off the scene."""
        sc = self.scene
        prop = PROPS[sc.layout.target]
        c = sc.prop_pos(prop.name)
        Rb = sc.prop_rot(prop.name)
        if prop.kind == "mug":
            yaw = jaw_yaw(float(np.arctan2(Rb[1, 0], Rb[0, 0])))  # jaw across body x, clear of the handle
            p = np.array([c[0], c[1], c[2] + prop.grasp_height_m])
        else:  # plate: pinch the rim on the side facing the robot, jaw radial
            to_robot = ROBOT_BASE_XY - c[:2]
            phi = float(np.arctan2(to_robot[1], to_robot[0]) + self.rng.normal(0, 0.25))
            r = prop.grasp_offset_m[0]
            p = c + with_tilt(Rb, np.array([r * np.cos(phi), r * np.sin(phi), prop.grasp_height_m]))
            yaw = jaw_yaw(phi)
        p[:2] += self.rng.normal(0, self.cfg.aim_noise_m, 2)
        return p, yaw, prop.grasp_width_m

    def target_receptacle(self) -> Receptacle:
        """Where the demonstrator believes the object goes (the task's receptacle, as placed)."""
        return self.scene.receptacle

    def run(self, start_pos: np.ndarray, start_R: np.ndarray) -> Iterator[Command]:
        """The whole demonstration from a start pose with the gripper open: pick, then place."""
        self.pos, self.R = start_pos.copy(), start_R.copy()
        yield from self.pick()
        yield from self.place()

    def pick(self, miss: MissAim | None = None) -> Iterator[Command]:
        """Approach the object where it stands now, descend and close. ``miss``: close that far
        off and above the object instead (a deliberate miss, see :class:`MissAim`)."""
        cfg, rng = self.cfg, self.rng
        self.phase = "approach"
        g, yaw, width = self.grasp_target()
        R_grasp = top_down_rotation(yaw)
        self.pre_open = pre_open = min(width + 0.02, MAX_OPENING_M)
        if miss is not None:
            g = miss.point(g, self.scene, TIP_BELOW_CENTRE_M)
        hover = g + np.array([0.0, 0.0, cfg.hover_m])
        # approach, maybe with a missed aim that is corrected
        if rng.random() < cfg.correction_prob:
            d = rng.normal(size=2)
            d = d / np.linalg.norm(d) * rng.uniform(*cfg.correction_m)
            off = hover + np.array([d[0], d[1], rng.uniform(-0.02, 0.0)])
            yield from self.move(off, R_grasp, pre_open)
            yield from self.hold(int(rng.integers(1, 4)))
            yield from self.move(hover, min_steps=4)
        else:
            noisy = hover + rng.normal(0, cfg.waypoint_noise_m, 3) * np.array([1, 1, 0.5])
            yield from self.move(noisy, R_grasp, pre_open)
            yield from self.move(hover, min_steps=3)
        self.phase = "descend"
        yield from self.move(g, min_steps=int(rng.integers(8, 13)))
        self.phase = "close"
        yield from self.gripper(0.0, True)

    def place(self) -> Iterator[Command]:
        """With the object in hand, wherever it is: lift, carry, lower, release, retreat, settle."""
        cfg, rng, sc = self.cfg, self.rng, self.scene
        pre_open = self.pre_open
        self.phase = "lift"
        # lift to a carry height that clears the receptacle with the object hanging below
        rec = self.target_receptacle()
        prop = PROPS[sc.layout.target]
        obj = sc.prop_pos(prop.name)
        hang = self.pos[2] - obj[2]  # grasp centre above the object's bottom, as held
        walls = max([rec.wall_top_z_m] + [r.wall_top_z_m for r in sc.receptacles.values()])
        carry_z = max(0.17, walls + hang + 0.05)
        yield from self.move(np.array([self.pos[0], self.pos[1], carry_z]), min_steps=int(rng.integers(8, 12)))
        # transport above the place point
        self.phase = "carry"
        in_hand = self.pos[:2] - sc.prop_pos(prop.name)[:2]
        spot = np.array(rec.pos) + np.clip(rng.normal(0, cfg.place_noise_m, 2), -0.03, 0.03)
        above = np.array([*(spot + in_hand), carry_z])
        mid = 0.5 * (self.pos + above) + rng.normal(0, cfg.waypoint_noise_m, 3) * np.array([1, 1, 0.3])
        mid[2] = carry_z + rng.uniform(0.0, 0.03)
        yield from self.move(mid)
        yield from self.move(above, min_steps=4)
        # lower until the object is just above the surface, then release
        self.phase = "lower"
        clearance = rng.uniform(0.006, 0.014)
        hang = self.pos[2] - sc.prop_pos(prop.name)[2]
        yield from self.move(np.array([*above[:2], rec.surface_z_m + hang + clearance]), min_steps=int(rng.integers(8, 12)))
        self.phase = "release"
        yield from self.gripper(pre_open, False)
        yield from self.withdraw()

    def withdraw(self) -> Iterator[Command]:
        """After the release: retreat straight up, then settle."""
        rng = self.rng
        self.phase = "retreat"
        yield from self.move(self.pos + np.array([0.0, 0.0, rng.uniform(0.08, 0.12)]), min_steps=int(rng.integers(6, 10)))
        self.phase = "settle"
        yield from self.hold(int(rng.integers(self.cfg.settle_steps[0], self.cfg.settle_steps[1] + 1)))

    def let_go(self, rise_to_z: float) -> Iterator[Command]:
        """Recovery: open if closed, then go straight up to ``rise_to_z`` if below it (clear of
        the props before any sideways move)."""
        self.phase = "open"
        if self.closed:
            yield from self.gripper(self.pre_open, False)
        if self.pos[2] < rise_to_z:
            self.phase = "rise"
            yield from self.move(np.array([self.pos[0], self.pos[1], rise_to_z]), min_steps=4)

    def hover_z(self) -> float:
        """Height of the grasp centre from which an approach to the object starts."""
        sc = self.scene
        prop = PROPS[sc.layout.target]
        return float(sc.prop_pos(prop.name)[2] + prop.height_m + TIP_BELOW_CENTRE_M + 0.03)


@dataclass(frozen=True)
class MissAim:
    """A deliberate miss: close ``lateral_m`` beside the grasp point (direction ``angle_rad`` from
    world +x) with the grasp centre ``clearance_m`` above the object's top plus the fingers' reach
    below it, so that the fingers close on air."""

    lateral_m: float
    angle_rad: float
    clearance_m: float

    @classmethod
    def draw(cls, rng: np.random.Generator) -> MissAim:
        return cls(float(rng.uniform(0.01, 0.03)), float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.015, 0.03)))

    def point(self, grasp: np.ndarray, scene: AlohaScene, reach_below_m: float) -> np.ndarray:
        prop = PROPS[scene.layout.target]
        top = scene.prop_pos(prop.name)[2] + prop.height_m
        d = self.lateral_m * np.array([np.cos(self.angle_rad), np.sin(self.angle_rad)])
        return np.array([grasp[0] + d[0], grasp[1] + d[1], top + reach_below_m + self.clearance_m])


def robot_action(cmd: Command) -> np.ndarray:
    """Command -> 10-D absolute ``ee`` action: the ``ee`` origin sits behind the grasp centre along x."""
    ee = cmd.grasp_centre - cmd.R[:, 0] * (GRASP_CENTRE_X - GRIPPER_BASE_X)
    return np.concatenate([ee, rotation_6d_from_matrix(cmd.R), [cmd.opening_m]])
