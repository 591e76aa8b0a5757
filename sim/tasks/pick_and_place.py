"""Pick-and-place (paper, appendix "Task Descriptions"): a mug or plate, randomly placed on the
front of the table, goes into the bin or onto the toy table.

Two layouts. ``default``: both receptacles stand at the back, one left and one right of the
centre (which side is which drawn per episode, a few centimetres of jitter), and besides the three
props of the task's kind there is one of the other kind, so only the instruction says what goes
where. ``paper``: the paper's single receptacle at the centre-back and only the task's kind.
"""

from __future__ import annotations

import numpy as np

from ghost_logs.errors import SimError
from sim.checks import check_grasped, check_placed, prop_state
from sim.config import LAYOUTS
from sim.objects import MUGS, PLATES, PROPS, RECEPTACLES
from sim.scene import AlohaScene, Layout
from sim.tasks.base import Task, TaskStep, register

# Where props start: in front of the receptacles, within the right arm's comfortable reach.
# Plates are pinched at the rim facing the robot (+x), so their centres may sit further left.
REGION = {"mug": ((0.0, 0.22), (0.30, 0.52)), "plate": ((-0.08, 0.20), (0.28, 0.54))}
MIN_GAP_M = 0.035  # clearance between props' footprints (room for a finger)
# Default layout: receptacle centres left-back and right-back of the centre, each jittered
# uniformly by up to RECEPTACLE_JITTER_M per axis (the two never touch: >= 18 mm apart).
BACK_LEFT, BACK_RIGHT = (-0.02, 0.68), (0.24, 0.68)
RECEPTACLE_JITTER_M = 0.015
DISTRACTORS_OF_OTHER_KIND = 1


def _receptacles(rng: np.random.Generator) -> dict[str, tuple[float, float]]:
    """Bin and toy table at the back, the side of each drawn per episode (50/50)."""
    sides = [BACK_LEFT, BACK_RIGHT]
    if rng.random() < 0.5:
        sides.reverse()
    out = {}
    for name, (x, y) in zip(("bin", "toy_table"), sides, strict=True):
        j = rng.uniform(-RECEPTACLE_JITTER_M, RECEPTACLE_JITTER_M, 2)
        out[name] = (round(float(x + j[0]), 5), round(float(y + j[1]), 5))
    return out


def _place_props(order: list[str], rng: np.random.Generator, task: str) -> dict[str, tuple[float, float, float]]:
    """Positions and yaws without overlap, in ``order`` (the target first, so its distribution
    does not depend on the others); the whole set is redrawn when one does not fit."""
    for _ in range(200):
        placed: dict[str, tuple[float, float, float]] = {}
        for name in order:
            rx, ry = REGION[PROPS[name].kind]
            r = PROPS[name].radius_m
            for _ in range(50):
                x, y = rng.uniform(*rx), rng.uniform(*ry)
                if all(np.hypot(x - px, y - py) > r + PROPS[o].radius_m + MIN_GAP_M
                       for o, (px, py, _) in placed.items()):
                    placed[name] = (float(x), float(y), float(rng.uniform(-np.pi, np.pi)))
                    break
            else:
                break
        if len(placed) == len(order):
            return placed
    raise SimError(f"task {task}: could not place {', '.join(order)} without overlap")  # pragma: no cover


class PickAndPlace(Task):
    family = "pick-and-place"
    steps = (
        TaskStep("grasp", "the object is lifted and held between the fingers"),
        TaskStep("place", "the object rests upright in/on the target and is released"),
    )

    def __init__(self, name: str, kind: str, receptacle: str, robot_data: bool = True) -> None:
        self.name = name
        self.kind = kind
        self.receptacle = receptacle
        self.robot_data = robot_data
        self.variants = tuple(MUGS if kind == "mug" else PLATES)
        where = "in the bin" if receptacle == "bin" else "on the table"
        self.description = f"put one of three {kind}s {where}" + ("" if robot_data else " (held out for robot data)")

    def instruction(self, variant: str) -> str:
        where = "in the bin" if self.receptacle == "bin" else "on the table"
        return f"put the {PROPS[variant].colour} {self.kind} {where}"

    def sample_layout(self, rng: np.random.Generator, variant: str | None = None, layout: str = "default") -> Layout:
        """Target drawn uniformly from the variants, then the receptacles (default layout), then
        the props: the target first, the other two of its kind, and (default layout) one of the other kind."""
        if layout not in LAYOUTS:
            raise SimError(f"layout {layout!r} is not valid; choose one of {', '.join(LAYOUTS)}")
        # Drawn even when given, so a seed's layout does not depend on whether its variant was
        # drawn or named: SimEnv(seed, variant=info.variant) rebuilds the recorded scene.
        drawn = self.variants[int(rng.integers(len(self.variants)))]
        if variant is None:
            variant = drawn
        elif variant not in self.variants:
            raise SimError(f"task {self.name}: unknown object {variant!r}; valid: {', '.join(self.variants)}")
        order = [variant] + [v for v in self.variants if v != variant]
        if layout == "paper":
            receptacles = {self.receptacle: RECEPTACLES[self.receptacle].pos}
        else:
            receptacles = _receptacles(rng)
            others = list(PLATES if self.kind == "mug" else MUGS)
            pick = rng.choice(len(others), DISTRACTORS_OF_OTHER_KIND, replace=False)
            order += [others[int(i)] for i in sorted(pick)]
        return Layout(props=_place_props(order, rng, self.name), receptacle=self.receptacle, target=variant,
                      receptacles=receptacles, name=layout)

    def check_step(self, index: int, scene: AlohaScene) -> tuple[bool, str]:
        s = prop_state(scene, scene.layout.target)
        if self.steps[index].label == "grasp":
            return check_grasped(s)
        ok, why = check_placed(s, scene.receptacle)
        if not ok:  # resting in/on the other receptacle is its own failure
            for name, rec in scene.receptacles.items():
                if name != self.receptacle and check_placed(s, rec)[0]:
                    return False, f"wrong receptacle: placed {_where(name)}, not {_where(self.receptacle)}"
        return ok, why


def _where(receptacle: str) -> str:
    return "in the bin" if receptacle == "bin" else "on the toy table"


register(PickAndPlace("mug-in-bin", "mug", "bin"))
register(PickAndPlace("plate-on-table", "plate", "toy_table"))
register(PickAndPlace("plate-in-bin", "plate", "bin"))
register(PickAndPlace("mug-on-table", "mug", "toy_table", robot_data=False))
