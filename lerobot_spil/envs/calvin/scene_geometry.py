"""Where things are in a CALVIN scene now, read from the simulator: blocks, their supports, the articulated parts.

Used by the scripted expert to plan, by the collector and the expert table to set scenes up, and by the chains'
symbolic state (:func:`block_support` is the one rule for what a block rests on). Everything comes from
``sim.scene_obs()``, ``sim.get_info()`` contacts, ``sim.scene_params`` and the model's named bodies and geoms
at their current poses: no per-scene numbers.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

HAND_HALF_LENGTH = 0.1  # the hand box: half length along the finger axis, half width across it (m)
HAND_HALF_WIDTH = 0.032
HAND_WALL_OVERLAP = -0.003  # m the hand may reach into the cabinet sides on the shelf (negative: keeps clear)
WRIST_RADIUS = 0.045  # link 7, right above the hand
DRAWER_WALL_CLEARANCE = 0.085  # m from the drawer floor's edges to a block placed (or set up) in the drawer

BLOCK_SUPPORTS = ("drawer", "slider", "table", "stacked", "grasped", "floor", "air")


def block_support(contacts: Iterable[tuple[str, str]], block_names: Iterable[str]) -> str:
    """What a block rests on, from its contacts (calvin_env's ``(body, link)`` pairs): one of ``BLOCK_SUPPORTS``.

    In this order: the drawer (``table/drawer_link``), the shelf plank (``table/plank_link``), "grasped" when it
    touches the robot only, "stacked" when it touches other blocks (and maybe the robot) and nothing else, "table"
    when it touches any other part of the desk (its top, the door, button or switch), "floor", else "air".
    """
    contacts = {(str(b), str(link)) for b, link in contacts}
    bodies = {b for b, _ in contacts}
    if ("table", "drawer_link") in contacts:
        return "drawer"
    if ("table", "plank_link") in contacts:
        return "slider"
    if bodies == {"robot"}:
        return "grasped"
    if bodies - {"robot"} and bodies <= set(block_names) | {"robot"}:
        return "stacked"
    if "table" in bodies:
        return "table"
    if "floor" in bodies:
        return "floor"
    return "air"


class SceneGeometry:
    """Where things are now, read from the sim: block poses and supports, handles, button, switch, free spots.

    Everything comes from ``sim.scene_obs()``, ``sim.get_info()`` contacts, ``sim.scene_params`` and the
    model's named bodies/geoms at their current poses — no per-scene numbers.
    """

    def __init__(self, sim):
        self.sim = sim
        self.params = sim.scene_params
        self.model, self.data = sim.model, sim.data
        self.block_names = list(sim.block_names)
        m = self.model
        self._half = {b: np.array(m.geom_size[m.geom(b).id]) for b in self.block_names}
        self._jnt = {n: m.joint(n).id for n in ("base__drawer", "base__slide", "base__switch", "base__button")}
        self.table_height = float(self._geom_top("top_front"))
        self.table_front_y = float(self._geom_box("top_front")[0][1])
        self.neutral_yaw = float(np.pi / 2 - 0.07)  # CALVIN's start pose yaw (≈1.50 rad)

    # ── model lookups ────────────────────────────────────────────────────────────────────────

    def _geom_box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World AABB (lo, hi) of an axis-aligned box geom of a fixed body."""
        g = self.model.geom(name).id
        c, h = self.data.geom_xpos[g], np.abs(self.data.geom_xmat[g].reshape(3, 3)) @ self.model.geom_size[g]
        return c - h, c + h

    def _geom_top(self, name: str) -> float:
        return float(self._geom_box(name)[1][2])

    def _joint_range(self, name: str) -> tuple[float, float]:
        lo, hi = self.model.jnt_range[self._jnt[name]]
        return float(lo), float(hi)

    def _capsule_centre(self, name: str) -> np.ndarray:
        return self.data.geom_xpos[self.model.geom(name).id].copy()

    # ── articulated parts ────────────────────────────────────────────────────────────────────

    def drawer_state(self) -> float:
        return float(self.sim.scene_obs()[1])

    def drawer_range(self) -> tuple[float, float]:
        return self._joint_range("base__drawer")

    def drawer_handle(self) -> np.ndarray:
        """Centre of the drawer's handle bar (world)."""
        return self._capsule_centre("drawer_handle")

    def drawer_handle_radius(self) -> float:
        return float(self.model.geom_size[self.model.geom("drawer_handle").id][0])

    def drawer_front(self) -> np.ndarray:
        """Centre of the drawer front panel's outer face (world)."""
        lo, hi = self._geom_box("drawer_front")
        return np.array([0.5 * (lo[0] + hi[0]), lo[1], 0.5 * (lo[2] + hi[2])])

    def drawer_x_range(self) -> tuple[float, float]:
        lo, hi = self._geom_box("drawer_bottom")
        return float(lo[0]), float(hi[0])

    def drawer_floor(self) -> tuple[np.ndarray, np.ndarray]:
        """World AABB of the drawer's floor (its top face is where blocks rest)."""
        return self._geom_box("drawer_bottom")

    def slider_state(self) -> float:
        return float(self.sim.scene_obs()[0])

    def slider_range(self) -> tuple[float, float]:
        return self._joint_range("base__slide")

    def slider_handle(self) -> np.ndarray:
        return self._capsule_centre("slide_handle")

    def slider_panel_x(self) -> tuple[float, float]:
        lo, hi = self._geom_box("slide_panel")  # a rotation about x keeps its x extent
        return float(lo[0]), float(hi[0])

    def button_top(self) -> np.ndarray:
        """Centre of the button's top face, at its current press depth (world)."""
        g = self.model.geom("button").id
        c = self.data.geom_xpos[g].copy()
        c[2] += self.model.geom_size[g][1]
        return c

    def button_state(self) -> float:
        return float(self.sim.scene_obs()[2])

    def switch_state(self) -> float:
        return float(self.sim.scene_obs()[3])

    def switch_range(self) -> tuple[float, float]:
        return self._joint_range("base__switch")

    def switch_axis(self) -> np.ndarray:
        """World direction in which the switch joint grows (up the slope)."""
        j = self._jnt["base__switch"]
        return self.data.xaxis[j].copy()

    def switch_knob_frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Knob box: centre, half sizes (local), rotation (local → world)."""
        g = self.model.geom("switch").id
        return (
            self.data.geom_xpos[g].copy(),
            self.model.geom_size[g].copy(),
            self.data.geom_xmat[g].reshape(3, 3).copy(),
        )

    # ── blocks ───────────────────────────────────────────────────────────────────────────────

    def block_pose(self, block: str) -> tuple[np.ndarray, np.ndarray]:
        """Centre (3,) and rotation matrix (3, 3) of a block, world frame."""
        b = self.model.body(block).id
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def block_half(self, block: str) -> np.ndarray:
        return self._half[block].copy()

    def block_grasp(self, block: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre, closing direction (unit, horizontal) and (grasp width/2, length/2, height/2) of a top grasp.

        The fingers close along the block's shortest horizontal side; the height is the block's vertical extent.
        """
        pos, rot = self.block_pose(block)
        half = self._half[block]
        vertical = int(np.argmax(np.abs(rot[2, :])))  # local axis closest to world z
        horizontal = [i for i in range(3) if i != vertical]
        narrow = min(horizontal, key=lambda i: half[i])
        other = (
            max(horizontal, key=lambda i: half[i])
            if half[horizontal[0]] != half[horizontal[1]]
            else [i for i in horizontal if i != narrow][0]
        )
        d = rot[:, narrow].copy()
        d[2] = 0.0
        d /= max(np.linalg.norm(d), 1e-9)
        return pos, d, np.array([half[narrow], half[other], half[vertical]])

    def block_extent_along(self, block: str, direction: np.ndarray) -> float:
        """Half extent of a block's footprint along a world direction."""
        _, rot = self.block_pose(block)
        return float(np.sum(np.abs(rot.T @ direction) * self._half[block]))

    def _contacts(self, block: str) -> set[tuple[str, str]]:
        return self.sim.get_info()["scene_info"]["movable_objects"][block]["contacts"]

    def block_support(self, block: str) -> str:
        """What a block rests on now (see :func:`block_support`)."""
        return block_support(self._contacts(block), self.block_names)

    def held_block(self) -> str | None:
        """The block touching only the robot and lifted off every support, if any."""
        for b in self.block_names:
            if self.block_support(b) == "grasped":
                return b
        return None

    def stacked_block(self) -> str | None:
        """A block resting on other blocks (the top of a stack), if any."""
        for b in self.block_names:
            if self.block_support(b) == "stacked":
                return b
        return None

    # ── places ───────────────────────────────────────────────────────────────────────────────

    def clamp_yaw(self, yaw: float) -> float:
        """A yaw equivalent for a parallel gripper (mod π) inside the wrist's comfortable range."""
        lo, hi = self.neutral_yaw - 0.5 * np.pi - 0.35, self.neutral_yaw + 0.5 * np.pi + 0.35
        while yaw > hi:
            yaw -= np.pi
        while yaw < lo:
            yaw += np.pi
        return float(yaw)

    def free_space(self) -> tuple[np.ndarray, np.ndarray]:
        """Box (lo, hi) of TCP positions above the desk where free play motions go."""
        lo, hi = self.params.surfaces["table"]
        return np.array([lo[0] - 0.05, -0.25, 0.52]), np.array([hi[0] + 0.05, 0.0, 0.62])

    def shelf_free_x(self) -> tuple[float, float]:
        """x interval of the cabinet opening not covered by the sliding door (the reachable part of the shelf)."""
        olo, ohi = self.params.opening_x
        dlo, dhi = self.slider_panel_x()
        left, right = (olo, min(dlo, ohi)), (max(dhi, olo), ohi)
        return left if left[1] - left[0] >= right[1] - right[0] else right

    def hand_half_extents(self, yaw: float) -> tuple[float, float]:
        """Half extents (x, y) of the hand box's footprint at a top-down yaw."""
        a = yaw - np.pi / 2  # 0 when the finger axis (the hand's long side) runs along x
        c, s_ = abs(np.cos(a)), abs(np.sin(a))
        return HAND_HALF_LENGTH * c + HAND_HALF_WIDTH * s_, HAND_HALF_LENGTH * s_ + HAND_HALF_WIDTH * c

    def roof_bottom_z(self) -> float:
        return float(self._geom_box("cabinet_roof")[0][2])

    def under_roof_y(self, yaw: float, low: bool = False) -> float:
        """Largest TCP y at which the hand (and the wrist above it) stays in front of the cabinet roof.

        ``low``: with the TCP at grasp height on the shelf, where the hand box is already under the roof and
        only the wrist reaches its height.
        """
        reach = WRIST_RADIUS if low else max(self.hand_half_extents(yaw)[1], WRIST_RADIUS)
        return float(self._geom_box("cabinet_roof")[0][1]) - reach - (0.002 if low else 0.006)

    def shelf_tcp_x(self, x: float, yaw: float, close_dir: np.ndarray) -> float:
        """TCP x for a grasp on the shelf: shifted (along a closing direction close to x, at most 2 cm) so the
        0.2 m long hand stays inside the part of the cabinet opening the door leaves free."""
        lo, hi = self.shelf_free_x()
        # the hand must stay clear of the cabinet sides: its corner would sit on their sloped tops
        ext = self.hand_half_extents(yaw)[0] - HAND_WALL_OVERLAP
        max_shift = 0.022 * abs(close_dir[0])
        target = float(np.clip(x, lo + ext, hi - ext)) if hi - lo > 2 * ext else 0.5 * (lo + hi)
        return float(np.clip(target, x - max_shift, x + max_shift))

    def free_spot(self, where: str, block: str, rng: np.random.Generator, tries: int = 200) -> np.ndarray | None:
        """A resting centre for ``block`` on the table, the shelf ("slider") or in the drawer, clear of the
        other blocks (and, for the table, of the button), or None."""
        half = self._half[block]
        others = [self.block_pose(b)[0] for b in self.block_names if b != block]
        if where == "table":
            (x0, y0), (x1, y1) = self.params.surfaces["table"]
            z = self.table_height + half[2]
            keep_out = [np.array([*self.params.button_xy, 0.0])]
            margin = 0.09
        elif where == "slider":
            lo, hi = self.shelf_free_x()
            # the hand is 0.2 m long across the grasp: keep it inside the free part of the opening
            x0, x1 = lo + 0.11, hi - 0.11
            if x0 > x1:
                x0 = x1 = 0.5 * (lo + hi)
            plank_lo, plank_hi = self._geom_box("plank")
            # in front of the roof, so that the wrist above the block clears it
            y0 = y1 = min(0.5 * (plank_lo[1] + plank_hi[1]), self.under_roof_y(self.neutral_yaw))
            z = plank_hi[2] + half[2]
            keep_out = []
            margin = 0.07
        elif where == "drawer":
            lo, hi = self.drawer_floor()
            # the open fingers reach 6.7 cm from the TCP: keep them off the drawer's walls
            m = DRAWER_WALL_CLEARANCE
            x0, x1 = lo[0] + m, hi[0] - m
            y0, y1 = lo[1] + m, min(hi[1] - m, self.table_front_y - 0.07)
            z = hi[2] + half[2]
            keep_out = []
            margin = 0.08
        else:
            raise ValueError(f"free_spot: unknown place {where!r}, expected 'table', 'slider' or 'drawer'")
        for _ in range(tries):
            p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1) if y1 > y0 else y0, z])
            if all(np.linalg.norm(p[:2] - o[:2]) > margin for o in others) and all(
                np.linalg.norm(p[:2] - k[:2]) > 0.08 for k in keep_out
            ):
                return p
        return None
