"""Pick-and-place (paper, appendix "Task Descriptions"): a mug or plate, randomly placed on the
front of the table, goes into the bin or onto the toy table fixed at the centre-back."""

from __future__ import annotations

import numpy as np

from ghost_logs.errors import SimError
from sim.checks import check_grasped, check_placed, prop_state
from sim.objects import MUGS, PLATES, PROPS
from sim.scene import AlohaScene, Layout
from sim.tasks.base import Task, TaskStep, register

# Where props start: in front of the receptacle, within the right arm's comfortable reach.
# Plates are pinched at the rim facing the robot (+x), so their centres may sit further left.
REGION = {"mug": ((0.0, 0.22), (0.30, 0.52)), "plate": ((-0.08, 0.20), (0.28, 0.54))}
MIN_GAP_M = 0.035  # clearance between props' footprints (room for a finger)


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

    def sample_layout(self, rng: np.random.Generator, variant: str | None = None, layout: str = "paper") -> Layout:
        """Target drawn uniformly from the variants; all three props placed without overlap,
        the target first so its distribution does not depend on the others."""
        if variant is None:
            variant = self.variants[int(rng.integers(len(self.variants)))]
        elif variant not in self.variants:
            raise SimError(f"task {self.name}: unknown object {variant!r}; valid: {', '.join(self.variants)}")
        order = [variant] + [v for v in self.variants if v != variant]
        rx, ry = REGION[self.kind]
        for _ in range(200):  # redraw the whole layout when the props do not fit
            placed: dict[str, tuple[float, float, float]] = {}
            for name in order:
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
                break
        else:  # pragma: no cover - the region fits three props with room to spare
            raise SimError(f"task {self.name}: could not place {', '.join(order)} without overlap")
        return Layout(props=placed, receptacle=self.receptacle, target=variant, name="paper")

    def check_step(self, index: int, scene: AlohaScene) -> tuple[bool, str]:
        s = prop_state(scene, scene.layout.target)
        if self.steps[index].label == "grasp":
            return check_grasped(s)
        return check_placed(s, scene.receptacle)


register(PickAndPlace("mug-in-bin", "mug", "bin"))
register(PickAndPlace("plate-on-table", "plate", "toy_table"))
register(PickAndPlace("plate-in-bin", "plate", "bin"))
register(PickAndPlace("mug-on-table", "mug", "toy_table", robot_data=False))
