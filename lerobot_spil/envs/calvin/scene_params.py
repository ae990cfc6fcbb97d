"""The four CALVIN scenes A–D as a small parameter table, and the MJCF each one builds.

All numbers are calvin_env's, in WORLD metres (the table URDFs and blocks are loaded there with globalScaling
0.8; the values below are already scaled). The scenes share the desk body, the robot and the cameras; they differ
only in where the button, switch, sliding door, drawer, LED, light bulb and shelf plank sit, in the blocks' sizes,
colours and order, and in the desk colour. Source of the facts: shared/reference/calvin-scene-and-mujoco.md §1.

World frame: the table origin; +x to the robot's right, +y away from the robot, +z up. The desk top is at z = 0.44.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

ASSETS_DIR = Path(__file__).parent / "assets"
ROBOT_XML = "panda_longer_finger.xml"
COMMON_XML = "calvin_common.xml"

SCENES = ("A", "B", "C", "D")

# Desk body (common to all scenes), world metres.
TABLE_TOP_Z = 0.44  # working surface
TABLE_HALF_X = 0.44
TABLE_HALF_Y = 0.18
SLOPE_ANGLE = math.pi / 3  # the cabinet front slopes at 60 deg, from (y 0.02, z 0.44) to (y 0.14, z 0.648)
CABINET_FRONT_Y = 0.02
CABINET_TOP_Z = 0.648
CABINET_OPENING_HALF_X = 0.26  # shelf opening = plank width 0.52, centred on the plank
DRAWER_CAVITY_HALF_X = 0.20  # cavity under the top, centred on the drawer joint
BLOCK_Z = 0.46  # block centre resting on the desk top or the plank

BLOCK_HALF_SIZES = {  # calvin_env blocks/*.urdf × 0.8, half extents (x, y, z)
    "small": (0.02, 0.02, 0.02),
    "middle": (0.028, 0.02, 0.02),
    "big": (0.04, 0.02, 0.02),
}
BLOCK_RGBA = {"red": (1.0, 0.0, 0.0, 1.0), "blue": (0.0, 0.0, 1.0, 1.0), "pink": (1.0, 0.0, 1.0, 1.0)}
# calvin_env block URDF: mass 1 kg, inertia diag (1, 1, 1) — not physical (rotations are very sluggish), kept as is.
BLOCK_MASS = 1.0
BLOCK_INERTIA = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class BlockSpec:
    """One block: colour name, size class and default pose (x, y, z, euler x, y, z)."""

    color: str
    size: str
    default_pose: tuple[float, float, float, float, float, float]

    @property
    def name(self) -> str:
        return f"block_{self.color}"

    @property
    def half_size(self) -> tuple[float, float, float]:
        return BLOCK_HALF_SIZES[self.size]


@dataclass(frozen=True)
class SceneParams:
    """What differs between CALVIN scenes A–D (world metres, radians).

    Positions are the joint origins at state 0 of calvin_env's table URDFs (×0.8): the button presses down (-z),
    the switch slides up the 60° slope, the sliding door slides to -x (the robot's left), the drawer opens toward
    the robot (-y). `blocks` lists the blocks in the scene YAML's `movable_objects` order, which is their order in
    scene_obs.
    """

    name: str
    desk_rgb: tuple[float, float, float]  # mean colour of the scene's desk texture (drawn as a flat colour)
    button_xy: tuple[float, float]
    switch_x: float
    slider_x: float  # door's left edge (joint origin) at state 0
    slider_range: float  # base__slide upper limit
    drawer_x: float
    led_x: float
    bulb_xy: tuple[float, float]
    plank_x: float  # centre of the shelf plank = centre of the cabinet opening
    blocks: tuple[BlockSpec, ...]
    # Random block placement areas [[xmin, ymin], [xmax, ymax]] at z = 0.46 (calvin_env scene yaml `surfaces`).
    surfaces: dict[str, tuple[tuple[float, float], tuple[float, float]]] = field(default_factory=dict)
    # Joint ranges common to all scenes (×0.8): button 0.02, switch 0.088, drawer 0.22.
    button_range: float = 0.02
    switch_range: float = 0.088
    drawer_range: float = 0.22
    switch_origin_yz: tuple[float, float] = (0.0609, 0.4949)
    slider_origin_yz: tuple[float, float] = (0.075, 0.5353)

    @property
    def block_names(self) -> list[str]:
        return [b.name for b in self.blocks]

    @property
    def opening_x(self) -> tuple[float, float]:
        return (self.plank_x - CABINET_OPENING_HALF_X, self.plank_x + CABINET_OPENING_HALF_X)

    @property
    def drawer_cavity_x(self) -> tuple[float, float]:
        return (self.drawer_x - DRAWER_CAVITY_HALF_X, self.drawer_x + DRAWER_CAVITY_HALF_X)

    @property
    def default_scene_obs(self) -> list[float]:
        """scene_obs (24) of the scene's default reset: all joints at 0, lights off, blocks at their default poses."""
        obs = [0.0] * 6
        for block in self.blocks:
            obs.extend(block.default_pose)
        return obs


_SLIDER_AD = ((-0.32, 0.05), (-0.16, 0.12)), ((-0.05, 0.05), (0.13, 0.12))
_SLIDER_BC = ((-0.12, 0.05), (0.06, 0.12))

# Default block poses: calvin_env's default reset of each scene (shared/reference/calvin-renders/README.md).
SCENE_PARAMS: dict[str, SceneParams] = {
    "A": SceneParams(
        name="A",
        desk_rgb=(0.45, 0.25, 0.17),  # dark_wood
        button_xy=(-0.28, -0.12),
        switch_x=0.30,
        slider_x=-0.10,
        slider_range=0.28,
        drawer_x=0.10,
        led_x=-0.28,
        bulb_xy=(0.30, 0.16),
        plank_x=-0.10,
        blocks=(
            BlockSpec("pink", "small", (-0.184, -0.135, 0.46, 0.0, 0.0, -0.731)),
            BlockSpec("blue", "big", (-0.163, 0.098, 0.46, 0.0, 0.0, -2.293)),
            BlockSpec("red", "middle", (0.08, 0.087, 0.46, 0.0, 0.0, 2.727)),
        ),
        surfaces={
            "table": ((-0.2, -0.15), (0.35, -0.03)),
            "slider_left": _SLIDER_AD[0],
            "slider_right": _SLIDER_AD[1],
        },
    ),
    "B": SceneParams(
        name="B",
        desk_rgb=(0.86, 0.70, 0.50),  # light_wood (its mean 0.97, 0.90, 0.83 renders near-white under the headlight)
        button_xy=(0.28, -0.12),
        switch_x=-0.32,
        slider_x=0.088,
        slider_range=0.304,
        drawer_x=0.18,
        led_x=0.28,
        bulb_xy=(-0.32, 0.164),
        plank_x=0.08,
        blocks=(
            BlockSpec("red", "small", (-0.336, -0.135, 0.46, 0.0, 0.0, -0.731)),
            BlockSpec("blue", "big", (0.057, 0.098, 0.46, 0.0, 0.0, -2.293)),
            BlockSpec("pink", "middle", (0.28, 0.087, 0.46, 0.0, 0.0, 2.727)),
        ),
        surfaces={
            "table": ((-0.35, -0.15), (0.15, -0.03)),
            "slider_left": _SLIDER_BC,
            "slider_right": ((0.15, 0.05), (0.33, 0.12)),
        },
    ),
    "C": SceneParams(
        name="C",
        desk_rgb=(0.60, 0.40, 0.24),  # wood
        button_xy=(-0.12, -0.12),
        switch_x=-0.32,
        slider_x=0.06,
        slider_range=0.24,
        drawer_x=0.10,
        led_x=-0.12,
        bulb_xy=(-0.32, 0.16),
        plank_x=0.08,
        blocks=(
            BlockSpec("blue", "small", (0.01, -0.135, 0.46, 0.0, 0.0, -0.731)),
            BlockSpec("red", "big", (0.057, 0.098, 0.46, 0.0, 0.0, -2.293)),
            BlockSpec("pink", "middle", (0.258, 0.087, 0.46, 0.0, 0.0, 2.727)),
        ),
        surfaces={
            "table": ((0.0, -0.15), (0.35, -0.03)),
            "slider_left": _SLIDER_BC,
            "slider_right": ((0.15, 0.05), (0.30, 0.12)),
        },
    ),
    "D": SceneParams(
        name="D",
        # dark_wood like A per the URDF; the originals' renders of D look greyer and grainier than A, so a greyer
        # tint keeps the two tellable apart.
        desk_rgb=(0.47, 0.33, 0.22),
        button_xy=(-0.12, -0.12),
        switch_x=0.30,
        slider_x=-0.10,
        slider_range=0.28,
        drawer_x=0.18,
        led_x=-0.12,
        bulb_xy=(0.30, 0.16),
        plank_x=-0.10,
        blocks=(
            BlockSpec("red", "middle", (0.01, -0.135, 0.46, 0.0, 0.0, -0.731)),
            BlockSpec("blue", "small", (-0.163, 0.098, 0.46, 0.0, 0.0, -2.293)),
            BlockSpec("pink", "big", (0.08, 0.087, 0.46, 0.0, 0.0, 2.727)),
        ),
        surfaces={
            "table": ((0.0, -0.15), (0.35, -0.03)),
            "slider_left": _SLIDER_AD[0],
            "slider_right": _SLIDER_AD[1],
        },
    ),
}


def get_scene_params(scene: str) -> SceneParams:
    """The parameter row of `scene` ("A".."D"); an unknown name lists the valid ones."""
    if scene not in SCENE_PARAMS:
        raise ValueError(f"unknown CALVIN scene {scene!r}; expected one of {list(SCENES)}")
    return SCENE_PARAMS[scene]


# ---------------------------------------------------------------------------------------------------------------
# MJCF writing


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _box(
    name: str, lo: tuple[float, float, float], hi: tuple[float, float, float], cls: str = "desk", extra: str = ""
) -> str:
    """An axis-aligned box geom spanning lo..hi (in its body's frame)."""
    centre = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
    half = [(b - a) / 2 for a, b in zip(lo, hi, strict=True)]
    return f'<geom name="{name}" class="{cls}" pos="{_f(*centre)}" size="{_f(*half)}" {extra}/>'


def _slope_frame_quat() -> str:
    """Quaternion (wxyz) of a frame whose y runs up the 60° slope and whose z is the slope's outward normal."""
    half = SLOPE_ANGLE / 2
    return _f(math.cos(half), math.sin(half), 0.0, 0.0)


def _cabinet_prism_vertices(x0: float, x1: float) -> str:
    """Vertices of one solid cabinet section: a prism over the sloped (y, z) profile, from x0 to x1."""
    profile = [
        (CABINET_FRONT_Y, TABLE_TOP_Z),
        (TABLE_HALF_Y, TABLE_TOP_Z),
        (TABLE_HALF_Y, CABINET_TOP_Z),
        (CABINET_FRONT_Y + (CABINET_TOP_Z - TABLE_TOP_Z) / math.tan(SLOPE_ANGLE), CABINET_TOP_Z),
    ]
    return " ".join(_f(x, y, z) for x in (x0, x1) for y, z in profile)


def build_scene_xml(params: SceneParams) -> str:
    """The scene's MJCF: common options + robot (included) + the desk and its parts + the three blocks.

    Every part the task oracle tells apart is its own named body: `base_link` (desk top, cabinet, legs, LED and
    bulb housings), `drawer_link`, `plank_link` (shelf inside the cabinet), `slide_link` (sliding door),
    `button_link`, `switch_link`, and one body per block. Moving parts do not collide with `base_link` (their
    joint ranges hold them, as the V-HACD hulls of the original do not touch either).
    """
    p = params
    ox0, ox1 = p.opening_x
    cx0, cx1 = p.drawer_cavity_x
    top, hx, hy = TABLE_TOP_Z, TABLE_HALF_X, TABLE_HALF_Y
    slope_q = _slope_frame_quat()
    r, g, b = p.desk_rgb

    legs = []
    for i, (sx, sy) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]):
        lx = (0.40, 0.44) if sx > 0 else (-0.44, -0.40)
        ly = (0.148, 0.18) if sy > 0 else (-0.18, -0.148)
        legs.append(_box(f"leg{i}", (lx[0], ly[0], 0.0), (lx[1], ly[1], 0.40)))

    base = [
        *legs,
        # housing under the top (z 0.30..0.40) with the drawer cavity cut out
        _box("housing_floor", (-0.42, -0.16, 0.30), (0.42, 0.16, 0.31)),
        _box("housing_left", (-0.42, -0.16, 0.31), (cx0, 0.16, 0.40)),
        _box("housing_right", (cx1, -0.16, 0.31), (0.42, 0.16, 0.40)),
        _box("housing_back", (cx0, 0.06, 0.31), (cx1, 0.16, 0.40)),
        # table-top slab (z 0.40..0.44); the shelf plank fills the part inside the cabinet opening
        _box("top_front", (-hx, -hy, 0.40), (hx, CABINET_FRONT_Y, top)),
        _box("top_back_left", (-hx, CABINET_FRONT_Y, 0.40), (ox0, hy, top)),
        _box("top_back_right", (ox1, CABINET_FRONT_Y, 0.40), (hx, hy, top)),
        _box("top_back_mid", (ox0, 0.16, 0.40), (ox1, hy, top)),
        # cabinet: solid sloped sections either side of the opening, back wall and roof over it
        '<geom name="cabinet_left" class="desk" type="mesh" mesh="cabinet_left"/>',
        '<geom name="cabinet_right" class="desk" type="mesh" mesh="cabinet_right"/>',
        _box("cabinet_back", (ox0, 0.16, top), (ox1, hy, CABINET_TOP_Z)),
        _box("cabinet_roof", (ox0, 0.13, CABINET_TOP_Z - 0.02), (ox1, hy, CABINET_TOP_Z)),
        # button pedestal: cylinder r 0.04, z 0.44..0.46
        f'<geom name="button_pedestal" class="desk" type="cylinder" size="0.04 0.01" '
        f'pos="{_f(p.button_xy[0], p.button_xy[1], top + 0.01)}" material="handle"/>',
        # LED bar 0.16 × 0.04 × 0.016 and light bulb (r 0.028) on the cabinet roof; colours set by the sim
        _box(
            "led",
            (p.led_x - 0.08, 0.14, CABINET_TOP_Z),
            (p.led_x + 0.08, 0.18, CABINET_TOP_Z + 0.016),
            extra='material="light_off"',
        ),
        f'<geom name="lightbulb_base" class="desk" type="cylinder" size="0.018 0.006" '
        f'pos="{_f(p.bulb_xy[0], p.bulb_xy[1], CABINET_TOP_Z + 0.006)}" material="handle"/>',
        f'<geom name="lightbulb" class="desk" type="sphere" size="0.028" '
        f'pos="{_f(p.bulb_xy[0], p.bulb_xy[1], CABINET_TOP_Z + 0.041)}" material="light_off"/>',
    ]

    # drawer: body at its joint origin (drawer_x, 0, 0.32); front panel + handle toward the robot (-y)
    drawer = [
        _box("drawer_bottom", (-0.195, -0.16, -0.01), (0.195, 0.05, 0.005)),
        _box("drawer_side_l", (-0.195, -0.16, 0.005), (-0.185, 0.05, 0.07)),
        _box("drawer_side_r", (0.185, -0.16, 0.005), (0.195, 0.05, 0.07)),
        _box("drawer_back", (-0.185, 0.04, 0.005), (0.185, 0.05, 0.07)),
        _box("drawer_front", (-0.22, -0.18, -0.02), (0.22, -0.16, 0.08)),
        # handle: the original's protrudes to y = -0.26, leaving a hand-wide gap behind its bar
        '<geom name="drawer_handle_l" class="handle" fromto="-0.09 -0.18 0.03 -0.09 -0.25 0.03" size="0.01"/>',
        '<geom name="drawer_handle_r" class="handle" fromto="0.09 -0.18 0.03 0.09 -0.25 0.03" size="0.01"/>',
        '<geom name="drawer_handle" class="handle" fromto="-0.1 -0.25 0.03 0.1 -0.25 0.03" size="0.014"/>',
    ]
    # sliding door in the slope frame (x = world x, y up the slope, z = outward normal); panel local x 0..0.28
    door = [
        _box("slide_panel", (0.0, -0.105, 0.003), (0.28, 0.105, 0.016)),
        '<geom name="slide_handle_t" class="handle" fromto="0.06 0.065 0.016 0.06 0.065 0.06" size="0.01"/>',
        '<geom name="slide_handle_b" class="handle" fromto="0.06 -0.065 0.016 0.06 -0.065 0.06" size="0.01"/>',
        '<geom name="slide_handle" class="handle" fromto="0.06 -0.075 0.06 0.06 0.075 0.06" size="0.013"/>',
    ]
    blocks = []
    for block in p.blocks:
        x, y, z = block.default_pose[:3]
        blocks.append(
            f'<body name="{block.name}" pos="{_f(x, y, z)}">'
            f'<freejoint name="{block.name}_joint"/>'
            f'<inertial pos="0 0 0" mass="{BLOCK_MASS}" diaginertia="{_f(*BLOCK_INERTIA)}"/>'
            f'<geom name="{block.name}" class="block" size="{_f(*block.half_size)}" '
            f'rgba="{_f(*BLOCK_RGBA[block.color])}"/></body>'
        )

    sx_y, sx_z = p.switch_origin_yz
    sl_y, sl_z = p.slider_origin_yz
    body_excludes = (
        "".join(
            f'<exclude body1="base_link" body2="{part}"/>'
            for part in ("drawer_link", "slide_link", "button_link", "switch_link")
        )
        + '<exclude body1="plank_link" body2="slide_link"/>'
    )
    nl = "\n      "
    return f"""<mujoco model="calvin_scene_{p.name}">
  <include file="{COMMON_XML}"/>
  <include file="{ROBOT_XML}"/>
  <asset>
    <material name="desk" rgba="{_f(r, g, b)} 1" specular="0.15" shininess="0.2"/>
    <mesh name="cabinet_left" vertex="{_cabinet_prism_vertices(-hx, ox0)}"/>
    <mesh name="cabinet_right" vertex="{_cabinet_prism_vertices(ox1, hx)}"/>
  </asset>
  <worldbody>
    <body name="base_link">
      {nl.join(base)}
    </body>
    <body name="plank_link">
      {_box("plank", (ox0, CABINET_FRONT_Y, 0.40), (ox1, 0.16, top))}
    </body>
    <body name="drawer_link" pos="{_f(p.drawer_x, 0.0, 0.32)}">
      <joint name="base__drawer" class="door" axis="0 -1 0" range="0 {p.drawer_range}"/>
      <inertial pos="0 -0.06 0.03" mass="4.23" diaginertia="0.06 0.07 0.1"/>
      {nl.join(drawer)}
    </body>
    <body name="slide_link" pos="{_f(p.slider_x, sl_y, sl_z)}" quat="{slope_q}">
      <joint name="base__slide" class="door" axis="-1 0 0" range="0 {p.slider_range}"/>
      <inertial pos="0.14 0 0.01" mass="1.54" diaginertia="0.006 0.01 0.016"/>
      {nl.join(door)}
    </body>
    <body name="button_link" pos="{_f(p.button_xy[0], p.button_xy[1], top + 0.02)}">
      <joint name="base__button" class="button" axis="0 0 -1" range="0 {p.button_range}"/>
      <geom name="button" class="desk" type="cylinder" size="0.032 0.012" pos="0 0 0.012" mass="0.15"
            material="button"/>
    </body>
    <body name="switch_link" pos="{_f(p.switch_x, sx_y, sx_z)}" quat="{slope_q}">
      <joint name="base__switch" class="door" axis="0 1 0" range="0 {p.switch_range}"/>
      <!-- the original's switch: 0.12 wide, 0.032 along the slope, 0.065 out of its slot (world AABB x 0.24..0.36) -->
      {_box("switch", (-0.06, -0.016, -0.005), (0.06, 0.016, 0.065), extra='material="switch" mass="0.24"')}
    </body>
    {nl.join(blocks)}
  </worldbody>
  <contact>{body_excludes}</contact>
  <actuator>
    <position name="button_spring" class="button" joint="base__button"/>
  </actuator>
</mujoco>
"""


def load_model_assets() -> dict[str, bytes]:
    """The XML files the scene MJCF includes, keyed by the names it includes them under."""
    return {name: (ASSETS_DIR / name).read_bytes() for name in (COMMON_XML, ROBOT_XML)}
