"""The pick-and-place props, built from MuJoCo primitives.

Three mugs of distinct colour *and* shape, three plates of distinct colour (a disc with a raised
rim, so a parallel gripper can pinch the rim), a bin and a toy table. Each movable prop is a
free body; sizes are metres. ``grasp_*`` fields tell the experts where a pinch grasp works.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Half thickness of a plate's rim: a chunky toy-plate rim, so the pinch has something to squeeze.
PLATE_RIM_HALF_T_M = 0.007


@dataclass(frozen=True)
class Prop:
    """A movable object. Its body frame sits on the table at the centre of its footprint."""

    name: str            # body name, e.g. "red_mug"
    kind: str            # "mug" | "plate"
    colour: str          # word used in the instruction
    rgba: tuple[float, float, float, float]
    shape: str           # "cylinder" | "square" | "tall" for mugs; "plate"
    radius_m: float      # footprint half-width (radius for round props)
    height_m: float      # total height
    mass_kg: float
    # Grasp: pinch point height above the table and the jaw width to close onto.
    grasp_height_m: float
    grasp_width_m: float
    # Horizontal offset of the pinch point from the body origin, in the body frame (plates: rim).
    grasp_offset_m: tuple[float, float] = (0.0, 0.0)

    def body_xml(self, pos: np.ndarray, yaw_rad: float) -> str:
        x, y = float(pos[0]), float(pos[1])
        q = (np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2))
        rgba = " ".join(f"{c:.3f}" for c in self.rgba)
        fr = 'friction="1.2 0.03 0.0001" condim="4" solref="0.01 1" solimp="0.95 0.99 0.001"'
        geoms: list[str] = []
        h2 = self.height_m / 2
        if self.kind == "mug":
            if self.shape == "square":
                geoms.append(f'<geom name="{self.name}/body" type="box" size="{self.radius_m} {self.radius_m} {h2}" pos="0 0 {h2}" rgba="{rgba}" {fr}/>')
            else:
                geoms.append(f'<geom name="{self.name}/body" type="cylinder" size="{self.radius_m} {h2}" pos="0 0 {h2}" rgba="{rgba}" {fr}/>')
            # Handle on the body's +y side: the jaw closes along body x, clear of the handle.
            hy = self.radius_m + 0.008
            geoms.append(f'<geom name="{self.name}/handle_top" type="box" size="0.004 0.010 0.004" pos="0 {hy:.4f} {self.height_m * 0.75:.4f}" rgba="{rgba}" {fr}/>')
            geoms.append(f'<geom name="{self.name}/handle_bottom" type="box" size="0.004 0.010 0.004" pos="0 {hy:.4f} {self.height_m * 0.3:.4f}" rgba="{rgba}" {fr}/>')
            geoms.append(f'<geom name="{self.name}/handle_side" type="box" size="0.004 0.004 {self.height_m * 0.25:.4f}" pos="0 {hy + 0.008:.4f} {self.height_m * 0.525:.4f}" rgba="{rgba}" {fr}/>')
        else:  # plate: thin disc plus a rim of boxes
            base_h = 0.003
            geoms.append(f'<geom name="{self.name}/base" type="cylinder" size="{self.radius_m} {base_h}" pos="0 0 {base_h}" rgba="{rgba}" {fr}/>')
            n, half_t = 16, PLATE_RIM_HALF_T_M
            r_rim = self.radius_m - half_t
            half_len = r_rim * np.tan(np.pi / n) + 0.001
            rim_h2 = (self.height_m - 2 * base_h) / 2
            for i in range(n):
                a = 2 * np.pi * i / n
                geoms.append(
                    f'<geom name="{self.name}/rim{i}" type="box" size="{half_t} {half_len:.4f} {rim_h2:.4f}" '
                    f'pos="{r_rim * np.cos(a):.4f} {r_rim * np.sin(a):.4f} {2 * base_h + rim_h2:.4f}" '
                    f'euler="0 0 {a:.4f}" rgba="{rgba}" {fr}/>'
                )
        inner = "\n      ".join(geoms)
        return (
            f'<body name="{self.name}" pos="{x:.5f} {y:.5f} 0.0005" quat="{q[0]:.6f} 0 0 {q[3]:.6f}">\n'
            f'      <freejoint name="{self.name}/free"/>\n'
            f'      <inertial pos="0 0 {h2 * (0.4 if self.kind == "plate" else 1.0):.4f}" mass="{self.mass_kg}" '
            f'diaginertia="{self._inertia():.6f} {self._inertia():.6f} {self._inertia():.6f}"/>\n'
            f"      {inner}\n    </body>"
        )

    def _inertia(self) -> float:
        return self.mass_kg * (self.radius_m**2 + self.height_m**2) / 6.0


MUGS: dict[str, Prop] = {
    p.name: p
    for p in (
        Prop("red_mug", "mug", "red", (0.85, 0.12, 0.10, 1), "cylinder", 0.026, 0.075, 0.08, 0.045, 0.052),
        Prop("green_mug", "mug", "green", (0.15, 0.70, 0.20, 1), "square", 0.023, 0.080, 0.08, 0.050, 0.046),
        Prop("blue_mug", "mug", "blue", (0.15, 0.30, 0.85, 1), "tall", 0.021, 0.100, 0.08, 0.060, 0.042),
    )
}
PLATES: dict[str, Prop] = {
    p.name: p
    for p in (
        Prop("yellow_plate", "plate", "yellow", (0.95, 0.80, 0.15, 1), "plate", 0.060, 0.030, 0.04, 0.030, 2 * PLATE_RIM_HALF_T_M, (0.060 - PLATE_RIM_HALF_T_M, 0.0)),
        Prop("pink_plate", "plate", "pink", (0.95, 0.45, 0.70, 1), "plate", 0.060, 0.030, 0.04, 0.030, 2 * PLATE_RIM_HALF_T_M, (0.060 - PLATE_RIM_HALF_T_M, 0.0)),
        Prop("white_plate", "plate", "white", (0.92, 0.92, 0.90, 1), "plate", 0.060, 0.030, 0.04, 0.030, 2 * PLATE_RIM_HALF_T_M, (0.060 - PLATE_RIM_HALF_T_M, 0.0)),
    )
}
PROPS: dict[str, Prop] = {**MUGS, **PLATES}


@dataclass(frozen=True)
class Receptacle:
    """A fixed target at the centre-back of the table. ``inner_half_m`` is the usable area."""

    name: str                    # "bin" | "toy_table"
    pos: tuple[float, float]     # centre on the table, world (m)
    inner_half_m: tuple[float, float]
    surface_z_m: float           # floor of the bin / top of the toy table
    wall_top_z_m: float          # top of the bin walls; for the table = surface

    def body_xml(self) -> str:
        x, y = self.pos
        hx, hy = self.inner_half_m
        if self.name == "bin":
            t, h = 0.006, self.wall_top_z_m
            rgba = 'rgba="0.45 0.32 0.22 1"'
            floor = f'<geom name="bin/floor" type="box" size="{hx + t} {hy + t} {self.surface_z_m / 2}" pos="0 0 {self.surface_z_m / 2}" {rgba}/>'
            walls = [
                f'<geom name="bin/wall_px" type="box" size="{t / 2} {hy + t} {h / 2}" pos="{hx + t / 2} 0 {h / 2}" {rgba}/>',
                f'<geom name="bin/wall_nx" type="box" size="{t / 2} {hy + t} {h / 2}" pos="{-hx - t / 2} 0 {h / 2}" {rgba}/>',
                f'<geom name="bin/wall_py" type="box" size="{hx + t} {t / 2} {h / 2}" pos="0 {hy + t / 2} {h / 2}" {rgba}/>',
                f'<geom name="bin/wall_ny" type="box" size="{hx + t} {t / 2} {h / 2}" pos="0 {-hy - t / 2} {h / 2}" {rgba}/>',
            ]
            inner = "\n      ".join([floor, *walls])
        else:
            top_t = 0.012
            z = self.surface_z_m
            rgba = 'rgba="0.55 0.38 0.75 1"'
            leg = z - top_t
            parts = [f'<geom name="toy_table/top" type="box" size="{hx} {hy} {top_t / 2}" pos="0 0 {z - top_t / 2}" {rgba}/>']
            for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
                parts.append(
                    f'<geom name="toy_table/leg{i}" type="box" size="0.008 0.008 {leg / 2}" '
                    f'pos="{sx * (hx - 0.015)} {sy * (hy - 0.015)} {leg / 2}" {rgba}/>'
                )
            inner = "\n      ".join(parts)
        return f'<body name="{self.name}" pos="{x} {y} 0">\n      {inner}\n    </body>'


# Both receptacles sit at the centre-back of the table (paper, appendix "Task Descriptions"),
# within reach of the right arm; only the task's receptacle is placed in the scene.
RECEPTACLES: dict[str, Receptacle] = {
    "bin": Receptacle("bin", (0.03, 0.72), (0.10, 0.09), 0.006, 0.065),
    "toy_table": Receptacle("toy_table", (0.03, 0.72), (0.10, 0.09), 0.07, 0.07),
}
