"""The simulated human demonstrator: the robot teleoperator's sub-goal structure (reach, grasp,
carry, place, release, withdraw), a person's behaviour.

What differs from :class:`sim.expert.Planner`, all drawn per episode from the generator:

- *where the hand takes the object*: a mug across its body, by the rim (thumb inside, index
  outside the wall) or by the handle; a plate by the rim anywhere on the side facing the person;
- *approach*: from a random direction and height above the grasp point, in one slanted reach;
- *speed*: faster on average, with the velocity peak early in each movement (a person's reach
  accelerates hard and homes in slowly) rather than minimum jerk's symmetric bell;
- *pauses*: now and then a hesitation before a movement;
- *aim*: a few millimetres of scatter; the pinch only holds when the object is between thumb and
  index (``sim.scene.AlohaScene.close_hand``), so a bad aim is a failed grasp;
- *carry and withdraw*: lift and carry in one arc, withdraw up and back towards the person.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ghost_logs.errors import SimError
from sim.expert import TIP_BELOW_CENTRE_M, Command, ExpertConfig, MissAim, Planner, jaw_yaw, with_tilt
from sim.geometry import top_down_rotation
from sim.model import MAX_OPENING_M
from sim.objects import PROPS
from sim.scene import AlohaScene

GRASPS = ("body", "rim", "handle")
PERSON_XY = np.array([0.25, 0.05])  # where the person stands, in front of the table


@dataclass
class HumanConfig:
    """Randomisation of the simulated human's demonstrations (metres, m/s, steps)."""

    speed_mps: tuple[float, float] = (0.22, 0.40)        # per-episode mean speed
    peak_skew: tuple[float, float] = (0.55, 1.0)         # profile exponent k: s = minjerk(t^k), 1 = symmetric
    mug_grasp_probs: tuple[float, float, float] = (0.5, 0.25, 0.25)  # body, rim, handle
    aim_noise_m: float = 0.006                           # std of the pinch point, per horizontal axis
    aim_bias_m: float = 0.0                              # a constant miss in a random direction (a clumsy hand)
    approach_offset_m: tuple[float, float] = (0.0, 0.08)  # horizontal offset of the pre-grasp point
    approach_height_m: tuple[float, float] = (0.04, 0.14)
    pause_prob: float = 0.25                             # chance of a hesitation before a movement
    pause_steps: tuple[int, int] = (2, 8)
    tilt_std_rad: float = 0.12                           # the pinch tilted about its axis and the palm normal
    place_noise_m: float = 0.02
    miss_prob: float = 0.05                              # chance that the first pinch misses (then retried)

    def __post_init__(self) -> None:
        if not 0 < self.speed_mps[0] <= self.speed_mps[1]:
            raise SimError(f"human speed range must satisfy 0 < low <= high, got {self.speed_mps}")
        if not 0 < self.peak_skew[0] <= self.peak_skew[1]:
            raise SimError(f"human peak_skew must satisfy 0 < low <= high, got {self.peak_skew}")
        p = np.asarray(self.mug_grasp_probs, float)
        if p.shape != (3,) or np.any(p < 0) or not np.isclose(p.sum(), 1.0):
            raise SimError(f"mug_grasp_probs must be 3 probabilities (body, rim, handle) summing to 1, got {self.mug_grasp_probs}")
        if not 0 <= self.pause_prob <= 1:
            raise SimError(f"pause_prob must lie in [0, 1], got {self.pause_prob}")
        if not 0 <= self.miss_prob <= 1:
            raise SimError(f"human miss_prob must lie in [0, 1], got {self.miss_prob}")
        for what, v in (("aim_noise_m", self.aim_noise_m), ("aim_bias_m", self.aim_bias_m),
                        ("tilt_std_rad", self.tilt_std_rad), ("place_noise_m", self.place_noise_m)):
            if v < 0:
                raise SimError(f"human {what} must be >= 0, got {v}")


def _tilt(rng: np.random.Generator, std_rad: float) -> np.ndarray:
    """A random tilt of the hand about its pinch axis (y) and its palm normal (z); the pinch
    direction itself (a rotation about x, the pointing axis) stays aligned with the object."""
    a, b = rng.normal(0, std_rad, 2)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    return Ry @ Rz


class HumanPlanner(Planner):
    """Streams the simulated human's hand commands (grasp centre, orientation, aperture)."""

    def __init__(self, scene: AlohaScene, rng: np.random.Generator, cfg: ExpertConfig,
                 human: HumanConfig | None = None) -> None:
        super().__init__(scene, rng, cfg)
        self.hcfg = human or HumanConfig()
        self.speed = float(rng.uniform(*self.hcfg.speed_mps))
        self.skew = float(rng.uniform(*self.hcfg.peak_skew))
        self.grasp = ""  # where the hand took the object: body | rim | handle

    def profile(self, t: float) -> float:
        return super().profile(t**self.skew)

    def maybe_pause(self) -> Iterator[Command]:
        h = self.hcfg
        if self.rng.random() < h.pause_prob:
            yield from self.hold(int(self.rng.integers(h.pause_steps[0], h.pause_steps[1] + 1)))

    def grasp_target(self) -> tuple[np.ndarray, float, float]:
        """Pinch point (3,), jaw yaw (rad), pre-grasp aperture (m) for where this person takes it."""
        sc, rng, h = self.scene, self.rng, self.hcfg
        prop = PROPS[sc.layout.target]
        c, Rb = sc.prop_pos(prop.name), sc.prop_rot(prop.name)
        body_yaw = float(np.arctan2(Rb[1, 0], Rb[0, 0]))
        if prop.kind == "mug":
            self.grasp = GRASPS[int(rng.choice(3, p=h.mug_grasp_probs))]
            if self.grasp == "body":
                local, yaw, aperture = np.array([0.0, 0.0, prop.grasp_height_m]), body_yaw, prop.grasp_width_m + 0.03
            elif self.grasp == "rim":  # anywhere on the rim but over the handle (body +y)
                phi = float(rng.uniform(np.deg2rad(135), np.deg2rad(405)))
                r = prop.radius_m - 0.004
                local = np.array([r * np.cos(phi), r * np.sin(phi), prop.height_m - 0.008])
                yaw, aperture = body_yaw + phi, 0.035
            else:  # the handle's outer bar, pinched across it
                local = np.array([0.0, prop.radius_m + 0.016, 0.55 * prop.height_m])
                yaw, aperture = body_yaw, 0.035
            p = c + Rb @ local
        else:  # a plate by the rim, on the side facing the person
            self.grasp = "rim"
            to_person = PERSON_XY - c[:2]
            phi = float(np.arctan2(to_person[1], to_person[0]) + rng.uniform(-1.0, 1.0))
            r = prop.grasp_offset_m[0]
            p = c + with_tilt(Rb, np.array([r * np.cos(phi), r * np.sin(phi), prop.grasp_height_m]))
            yaw, aperture = phi, prop.grasp_width_m + 0.03
        p[:2] += rng.normal(0, h.aim_noise_m, 2)
        if h.aim_bias_m > 0:
            a = rng.uniform(-np.pi, np.pi)
            p[:2] += h.aim_bias_m * np.array([np.cos(a), np.sin(a)])
        return p, jaw_yaw(yaw), min(aperture, MAX_OPENING_M)

    def pick(self, miss: MissAim | None = None) -> Iterator[Command]:
        """Reach for the object where it stands now and pinch (``miss``: beside and above it)."""
        rng, h = self.rng, self.hcfg
        self.phase = "approach"
        g, yaw, pre_open = self.grasp_target()
        self.pre_open = pre_open
        if miss is not None:
            g = miss.point(g, self.scene, TIP_BELOW_CENTRE_M)
        R_grasp = top_down_rotation(yaw) @ _tilt(rng, h.tilt_std_rad)
        # reach: to a pre-grasp point off to one side and above, then a slanted descent
        az = rng.uniform(-np.pi, np.pi)
        off = rng.uniform(*h.approach_offset_m)
        pre = g + np.array([off * np.cos(az), off * np.sin(az), rng.uniform(*h.approach_height_m)])
        yield from self.maybe_pause()
        yield from self.move(pre, R_grasp, pre_open, min_steps=4)
        yield from self.maybe_pause()
        self.phase = "descend"
        yield from self.move(g, min_steps=int(rng.integers(5, 10)))
        self.phase = "close"
        yield from self.gripper(0.0, True)  # the fingers stop at the object, if it is there

    def place(self) -> Iterator[Command]:
        rng, sc, h = self.rng, self.scene, self.hcfg
        pre_open = self.pre_open
        self.phase = "lift"
        # lift and carry in one arc over the walls, the object hanging below the pinch
        rec = self.target_receptacle()
        prop = PROPS[sc.layout.target]
        hang = self.pos[2] - sc.prop_pos(prop.name)[2]
        walls = max([rec.wall_top_z_m] + [r.wall_top_z_m for r in sc.receptacles.values()])
        carry_z = max(0.15, walls + hang + rng.uniform(0.03, 0.08))
        in_hand = self.pos[:2] - sc.prop_pos(prop.name)[:2]
        spot = np.array(rec.pos) + np.clip(rng.normal(0, h.place_noise_m, 2), -0.035, 0.035)
        above = np.array([*(spot + in_hand), carry_z])
        lift = np.array([*(self.pos[:2] + 0.25 * (above[:2] - self.pos[:2])), carry_z - rng.uniform(0.0, 0.03)])
        yield from self.move(lift, min_steps=int(rng.integers(5, 9)))
        self.phase = "carry"
        yield from self.move(above, min_steps=5)
        yield from self.maybe_pause()
        # set it down just above the surface and let go
        self.phase = "lower"
        hang = self.pos[2] - sc.prop_pos(prop.name)[2]
        down = np.array([*above[:2], rec.surface_z_m + hang + rng.uniform(0.004, 0.012)])
        yield from self.move(down, min_steps=int(rng.integers(5, 10)))
        self.phase = "release"
        yield from self.gripper(pre_open, False)
        yield from self.withdraw()

    def withdraw(self) -> Iterator[Command]:
        """Withdraw up and back towards the person, then rest."""
        rng = self.rng
        self.phase = "retreat"
        back = PERSON_XY - self.pos[:2]
        back = back / np.linalg.norm(back) * rng.uniform(0.02, 0.08)
        yield from self.move(self.pos + np.array([*back, rng.uniform(0.07, 0.12)]), min_steps=int(rng.integers(5, 9)))
        self.phase = "settle"
        yield from self.hold(int(rng.integers(self.cfg.settle_steps[0], self.cfg.settle_steps[1] + 1)))
