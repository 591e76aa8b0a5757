"""Success checks of task steps, computed from the simulator state.

Each check is a pure function of a :class:`PropState` snapshot (so it can be tested on made-up
states, positive and negative) and returns ``(success, failure_reason)``; :func:`prop_state`
takes the snapshot from a running scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.objects import Receptacle

LIFT_MIN_M = 0.03          # grasped: raised at least this much above where it rested
RESTING_SPEED_MPS = 0.05   # placed: slower than this
UPRIGHT_MIN_COS = np.cos(np.deg2rad(25.0))  # placed: tilted less than 25 degrees
PLACE_HEIGHT_TOL_M = 0.015


@dataclass
class PropState:
    """What the checks need to know about one prop. Positions world m; the body origin is the
    centre of the prop's footprint (its bottom)."""

    pos: np.ndarray            # (3,)
    initial_pos: np.ndarray    # (3,) where it rested at the start
    up_z: float                # z component of the prop's up axis (1 = upright)
    speed_mps: float
    held_left: bool            # touching the left finger pad / thumb
    held_right: bool           # touching the right finger pad / index finger
    footprint_m: float         # radius of the footprint
    fingers: tuple[str, str] = ("left", "right")  # what the two are called (a hand: thumb, index)


def prop_state(scene, name: str) -> PropState:  # noqa: ANN001 - AlohaScene, imported lazily by callers
    from sim.objects import PROPS

    if scene.embodiment == "robot":
        left, right = scene.finger_contacts(name)
    else:  # the hand holds through a weld: held means attached and pinched between thumb and index
        left = right = scene.attached == name
    return PropState(
        pos=scene.prop_pos(name), initial_pos=scene.initial_prop_pos[name], up_z=float(scene.prop_rot(name)[2, 2]),
        speed_mps=scene.prop_speed(name), held_left=left, held_right=right, footprint_m=PROPS[name].radius_m,
        fingers=("left", "right") if scene.embodiment == "robot" else ("thumb", "index"),
    )


def check_grasped(s: PropState, lift_min_m: float = LIFT_MIN_M) -> tuple[bool, str]:
    """Grasped: lifted off its resting place and held between the two fingers."""
    lift = float(s.pos[2] - s.initial_pos[2])
    if not (s.held_left and s.held_right):
        which = [n for n, h in zip(s.fingers, (s.held_left, s.held_right), strict=True) if not h]
        return False, f"not held between the fingers ({' and '.join(which)} not touching)"
    if lift < lift_min_m:
        return False, f"not lifted: {lift * 100:.1f} cm above its start, need {lift_min_m * 100:.0f} cm"
    return True, ""


def check_placed(s: PropState, rec: Receptacle) -> tuple[bool, str]:
    """Placed: resting in the bin / on the toy table, upright, and released by the hand."""
    if s.held_left or s.held_right:
        return False, "still held (not released)"
    off = np.abs(np.asarray(s.pos[:2]) - np.asarray(rec.pos))
    half = np.asarray(rec.inner_half_m)
    if rec.name == "toy_table":
        # The footprint centre must be on the top, with the prop's own footprint mostly on it too.
        limit = half - 0.3 * s.footprint_m
    else:
        limit = half - 0.8 * s.footprint_m + 0.01  # inside the walls (walls stop it anyway)
    if np.any(off > limit):
        return False, f"not over the {rec.name}: {off.round(3).tolist()} m off centre, limit {limit.round(3).tolist()}"
    if abs(float(s.pos[2]) - rec.surface_z_m) > PLACE_HEIGHT_TOL_M:
        return False, f"not resting on the {rec.name}'s surface: bottom at {s.pos[2]:.3f} m, surface at {rec.surface_z_m:.3f} m"
    if s.up_z < UPRIGHT_MIN_COS:
        return False, f"tipped over: up axis z = {s.up_z:.2f}"
    if s.speed_mps > RESTING_SPEED_MPS:
        return False, f"still moving at {s.speed_mps:.2f} m/s"
    return True, ""
