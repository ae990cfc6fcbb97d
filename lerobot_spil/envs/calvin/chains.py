"""CALVIN long-horizon chains (LH-MTLC): initial symbolic states, 5-task chains, concrete start states.

Follows calvin_agent's ``evaluation/multistep_sequences.py``:

- the 192 initial symbolic states: every combination of LED, bulb, slider, drawer and a place for each
  block in {table, slider_right, slider_left}, nothing grasped, with 1–2 blocks on the table and at most one
  block on each side of the sliding cabinet;
- ``num_chains`` chains split over those states (``np.array_split``); per state, draws of 5 distinct tasks
  are kept when every task has exactly one applicable symbolic rule in sequence and the 5 come from 5
  different categories; then the list is shuffled. ``seed=0`` draws with exactly CALVIN's random streams
  (state ``i`` seeded with ``i``, shuffle with 0, legacy ``RandomState``), so it gives CALVIN's official
  list of 1000 chains; any other seed gives another reproducible list;
- a symbolic state becomes a concrete ``(robot_obs, scene_obs)`` like ``get_env_state_for_initial_condition``:
  the evaluation start pose, slider at 0.28 for "left", drawer at 0.22 for "open", switch at 0.088 for a lit
  bulb, blocks at fixed slots (the two table slots shuffled, and yaws drawn, from a seed hashed from the
  state) with yaw in π/2 ± π/8.

Beyond CALVIN's 192 (all with nothing grasped), :func:`single_task_initial_states` adds states with a block
in the drawer, stacked or held, so that every task can be evaluated on its own (single-task MTLC).
"""

from __future__ import annotations

import functools
import itertools
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm, trange

from lerobot_spil.envs.calvin.controller import EVAL_START_ROBOT_OBS  # every chain starts there
from lerobot_spil.envs.calvin.scene_geometry import block_support
from lerobot_spil.envs.calvin.scene_params import SCENES, get_scene_params
from lerobot_spil.envs.calvin.tasks import (
    COLORS,
    SYMBOLIC_KEYS,
    TASK_CATEGORIES,
    TASK_NAMES,
    SymbolicState,
    check_task_names,
    next_symbolic_states,
)

CHAIN_LENGTH = 5
NUM_CALVIN_CHAINS = 1000

SLIDER_LEFT = 0.28  # scene_obs[0] for slider "left" (CALVIN; joint range 0.28 in A/D, 0.304 in B, 0.24 in C)
DRAWER_OPEN = 0.22  # scene_obs[1] for drawer "open"
SWITCH_ON = 0.088  # scene_obs[3] for a lit bulb (the bulb is on above the switch's midpoint 0.044)
BLOCK_YAW_RANGE = (np.pi / 2 - np.pi / 8, np.pi / 2 + np.pi / 8)


@dataclass(frozen=True)
class BlockSlots:
    """Where an initial state puts blocks in one scene (world xyz, m)."""

    table: tuple[tuple[float, float, float], tuple[float, float, float]]  # the two table slots
    slider_left: tuple[float, float, float]  # left part of the sliding cabinet's shelf
    slider_right: tuple[float, float, float]  # right part


# CALVIN's evaluation slots, measured in scene D (the only scene it evaluates in).
_D_TABLE = ((0.0500000896, -0.120000177, 0.459990009), (0.229995412, -0.11999514, 0.45999001))
_D_LEFT, _D_RIGHT = (-0.240851662, 0.0924044687, 0.460990009), (0.070341633, 0.0924044687, 0.460990009)


def block_slots(scene: str) -> BlockSlots:
    """Scene D: CALVIN's slots. Other scenes: the same offsets from their own geometry — table slots relative
    to the centre of the scene's table block area, cabinet slots relative to its shelf plank's centre."""

    scene = check_scene(scene)
    if scene == "D":
        return BlockSlots(_D_TABLE, _D_LEFT, _D_RIGHT)
    d, p = get_scene_params("D"), get_scene_params(scene)
    table_dx = np.mean([xy[0] for xy in p.surfaces["table"]]) - np.mean([xy[0] for xy in d.surfaces["table"]])
    plank_dx = p.plank_x - d.plank_x

    def shift(q: tuple[float, float, float], dx: float) -> tuple[float, float, float]:
        return (float(q[0] + dx), q[1], q[2])

    return BlockSlots(
        (shift(_D_TABLE[0], table_dx), shift(_D_TABLE[1], table_dx)),
        shift(_D_LEFT, plank_dx),
        shift(_D_RIGHT, plank_dx),
    )


@dataclass(frozen=True)
class Chain:
    """One LH-MTLC evaluation chain: an initial symbolic state and the 5 tasks to do in a row."""

    initial_state: Mapping[str, object] = field(hash=False)
    tasks: tuple[str, ...]


def check_scene(scene: str) -> str:
    """Upper-case scene letter, or a ValueError listing the valid scenes."""
    s = str(scene).upper()
    if s not in SCENES:
        raise ValueError(f"unknown CALVIN scene {scene!r}; valid scenes are {', '.join(SCENES)}")
    return s


def initial_scene_states() -> list[SymbolicState]:
    """CALVIN's 192 initial symbolic states, in its enumeration order."""
    values = {
        "led": (0, 1),
        "lightbulb": (0, 1),
        "slider": ("right", "left"),
        "drawer": ("closed", "open"),
        "red_block": ("table", "slider_right", "slider_left"),
        "blue_block": ("table", "slider_right", "slider_left"),
        "pink_block": ("table", "slider_right", "slider_left"),
        "grasped": (0,),
    }
    assert tuple(values) == SYMBOLIC_KEYS
    states = []
    for combo in itertools.product(*values.values()):
        places = combo[4:7]
        if places.count("table") in (1, 2) and places.count("slider_right") < 2 and places.count("slider_left") < 2:
            states.append(dict(zip(SYMBOLIC_KEYS, combo, strict=True)))
    return states


def chain_is_valid(state: Mapping[str, object], tasks: Sequence[str]) -> bool:
    """Every task has exactly one applicable rule in sequence from ``state``, all categories differ."""
    check_task_names(tasks)
    current = dict(state)
    for task in tasks:
        nxt = next_symbolic_states(current, task)
        if len(nxt) != 1:
            return False
        current = nxt[0]
    return len({TASK_CATEGORIES[t] for t in tasks}) == len(tasks)


def _state_rng(seed: int, state_index: int) -> np.random.RandomState:
    # seed 0: CALVIN's np.random.seed(i) per state; others: an independent stream per (seed, state).
    return np.random.RandomState(state_index if seed == 0 else [seed, state_index])


class _ChainChecker:
    """``chain_is_valid`` for many draws from one state: categories first, then memoised symbolic steps.

    ``tasks`` is the pool the draws index into (CALVIN's 34 by default)."""

    def __init__(self, state: Mapping[str, object], tasks: Sequence[str] = TASK_NAMES):
        self.start = tuple(state[k] for k in SYMBOLIC_KEYS)
        self.tasks = tuple(tasks)
        self.categories = np.array([TASK_CATEGORIES[t] for t in self.tasks])
        self._step: dict[tuple[tuple, int], tuple | None] = {}

    def _next(self, state: tuple, task_index: int) -> tuple | None:
        key = (state, task_index)
        if key not in self._step:
            nxt = next_symbolic_states(dict(zip(SYMBOLIC_KEYS, state, strict=True)), self.tasks[task_index])
            self._step[key] = tuple(nxt[0][k] for k in SYMBOLIC_KEYS) if len(nxt) == 1 else None
        return self._step[key]

    def valid(self, task_indices: np.ndarray) -> bool:
        if len(set(self.categories[task_indices].tolist())) != len(task_indices):
            return False
        state: tuple | None = self.start
        for j in task_indices.tolist():
            state = self._next(state, j)
            if state is None:
                return False
        return True


# Draws per initial state before a task subset is declared unable to make a chain from it (CALVIN's own
# generator, over all 34 tasks, always finds one and has no such bound).
SUBSET_DRAWS_PER_STATE = 20_000


def chain_length(tasks: Sequence[str] | None = None) -> int:
    """Subtasks per chain: CALVIN's 5, or fewer for a task subset that spans fewer than 5 of the 11 categories
    (no two tasks of one category in a chain, as CALVIN's rule)."""
    if tasks is None:
        return CHAIN_LENGTH
    return min(CHAIN_LENGTH, len({TASK_CATEGORIES[t] for t in tasks}))


def chain_task_pool(tasks: Sequence[str] | None) -> tuple[str, ...] | None:
    """A chain-task subset checked and without repeats; None for no subset (also when it names all 34)."""
    if tasks is None:
        return None
    pool = tuple(dict.fromkeys(check_task_names(tasks, "chain task")))
    if not pool:
        raise ValueError("chain tasks must name at least one task (None: all 34)")
    return None if set(pool) == set(TASK_NAMES) else pool


def _chains_for_state(
    state: Mapping[str, object], n: int, rng: np.random.RandomState, tasks: Sequence[str] | None = None
) -> list[Chain]:
    pool = TASK_NAMES if tasks is None else tuple(tasks)
    length = chain_length(tasks)
    checker = _ChainChecker(state, pool)
    out: list[Chain] = []
    draws = 0
    while len(out) < n:
        # == rng.choice(34, 5, replace=False) of the legacy generator (CALVIN's draw), without its overhead
        draw = rng.permutation(len(pool))[:length]
        draws += 1
        if checker.valid(draw):
            out.append(Chain(state, tuple(pool[j] for j in draw.tolist())))
        elif tasks is not None and not out and draws >= SUBSET_DRAWS_PER_STATE:
            raise ValueError(
                f"no chain of {length} tasks from {list(pool)} (one per category, each applicable in turn) starts "
                f"from the initial state {dict(state)}; add tasks that apply there"
            )
    return out


def chains_per_state(num_chains: int) -> list[int]:
    """How many of ``num_chains`` chains start from each initial state (CALVIN's ``np.array_split``)."""
    return [len(a) for a in np.array_split(np.arange(num_chains), len(initial_scene_states()))]


def chains_for_state(state_index: int, num_chains: int = NUM_CALVIN_CHAINS, seed: int = 0) -> list[Chain]:
    """The chains of one initial state (index into :func:`initial_scene_states`), before the final shuffle."""
    state = initial_scene_states()[state_index]
    return _chains_for_state(state, chains_per_state(num_chains)[state_index], _state_rng(seed, state_index))


def sample_chains(
    num_chains: int = NUM_CALVIN_CHAINS,
    seed: int = 0,
    progress: bool = True,
    use_cache: bool = True,
    tasks: Sequence[str] | None = None,
) -> list[Chain]:
    """``num_chains`` reproducible LH-MTLC chains; ``seed=0`` with 1000 chains is CALVIN's official set.

    Generation draws thousands of candidates per accepted chain (about a minute for 1000 chains on a
    2-core CPU), so the official set is read from the package's cache (``data/calvin_chains_seed0_1000.json``,
    state-ordered, written by ``python -m lerobot_spil.envs.calvin.chains`` and checked against the
    generator in the tests), then shuffled as CALVIN does.

    ``tasks``: draw the chains from these tasks only (e.g. those a small dataset covers), by CALVIN's rules
    (distinct categories, each task applicable in turn) from CALVIN's 192 initial states; a subset spanning
    fewer than 5 categories gives shorter chains (:func:`chain_length`). None: all 34 tasks.
    """
    if num_chains < 1:
        raise ValueError(f"num_chains must be >= 1, got {num_chains}")
    tasks = chain_task_pool(tasks)
    if tasks is None and use_cache and seed == 0 and num_chains == NUM_CALVIN_CHAINS and _CACHE_PATH.exists():
        chains = load_chains(_CACHE_PATH)
    else:
        counts = chains_per_state(num_chains)
        chains = []
        for i, state in enumerate(
            tqdm(initial_scene_states(), desc="CALVIN chains", disable=not progress, leave=False)
        ):
            chains.extend(_chains_for_state(state, counts[i], _state_rng(seed, i), tasks))
    np.random.RandomState(seed).shuffle(chains)  # CALVIN: np.random.shuffle under temp_seed(0)
    return chains


_CACHE_PATH = Path(__file__).parent / "data" / "calvin_chains_seed0_1000.json"


def save_chains(chains: Sequence[Chain], path: str | Path) -> None:
    """Write chains as JSON (a list of {"initial_state": {...}, "tasks": [...]}), atomically."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps([{"initial_state": dict(c.initial_state), "tasks": list(c.tasks)} for c in chains]))
    os.replace(tmp, path)


def load_chains(path: str | Path) -> list[Chain]:
    """Read chains written by :func:`save_chains`, checking every chain is valid."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read chains ({e})") from e
    chains = []
    for i, item in enumerate(raw):
        try:
            state = {k: item["initial_state"][k] for k in SYMBOLIC_KEYS}
            chain = Chain(state, tuple(item["tasks"]))
        except (KeyError, TypeError) as e:
            raise ValueError(
                f"{path}: chain {i} is not {{'initial_state': {{{', '.join(SYMBOLIC_KEYS)}}}, 'tasks': [...]}}"
            ) from e
        if len(chain.tasks) != CHAIN_LENGTH or not chain_is_valid(state, chain.tasks):
            raise ValueError(f"{path}: chain {i} {list(chain.tasks)} is not a valid chain from {state}")
        chains.append(chain)
    return chains


# ----------------------------------------------------------------------------------------------------------
# Symbolic state -> concrete (robot_obs, scene_obs)


def _fnv1_32(data: bytes) -> int:
    """32-bit FNV-1 (multiply, then xor), seed 0 — the hash CALVIN seeds each initial state with."""
    h = 0
    for b in data:
        h = ((h * 0x01000193) & 0xFFFFFFFF) ^ b
    return h


def state_seed(state: Mapping[str, object]) -> int:
    """CALVIN's per-state seed: ``pyhash.fnv1_32()(str(state.values()))``, the string hashed as UTF-16-LE."""
    ordered = {k: state[k] for k in SYMBOLIC_KEYS}  # CALVIN's key order
    return _fnv1_32(str(ordered.values()).encode("utf-16-le"))


def initial_condition_to_obs(
    state: Mapping[str, object], scene: str = "D", block_names: Sequence[str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Concrete ``(robot_obs (15,), scene_obs (24,))`` of a symbolic state of :func:`initial_scene_states`.

    ``block_names`` is the block order of the scene's ``scene_obs`` (``CalvinSim.block_names``; default
    red, blue, pink). Block places "table", "slider_left", "slider_right" only.
    """
    slots = block_slots(scene)
    block_names = list(block_names or [f"block_{c}" for c in COLORS])
    rng = np.random.RandomState(state_seed(state))
    table = [slots.table[0], slots.table[1]]
    rng.shuffle(table)
    scene_obs = np.zeros(24)
    # CALVIN's "left" is 0.28 (A/D range); scene C's door only travels 0.24, so stay inside the scene's range.
    slider_left = min(SLIDER_LEFT, float(get_scene_params(check_scene(scene)).slider_range))
    scene_obs[0] = slider_left if state["slider"] == "left" else 0.0
    scene_obs[1] = DRAWER_OPEN if state["drawer"] == "open" else 0.0
    scene_obs[3] = SWITCH_ON if int(state["lightbulb"]) == 1 else 0.0
    scene_obs[4] = float(state["lightbulb"])
    scene_obs[5] = float(state["led"])
    # CALVIN: red takes table slot 0, pink slot 1, blue slot 1 if red is on the table else slot 0.
    table_slot = {"red": table[0], "pink": table[1], "blue": table[1] if state["red_block"] == "table" else table[0]}
    for color in COLORS:  # yaws drawn in this order, whatever the scene's block order
        place = state[f"{color}_block"]
        pos = {"slider_left": slots.slider_left, "slider_right": slots.slider_right, "table": table_slot[color]}.get(
            str(place)
        )
        if pos is None:
            raise ValueError(f"initial_condition_to_obs: {color}_block place {place!r} is not table/slider_left/right")
        yaw = rng.uniform(*BLOCK_YAW_RANGE)
        try:
            k = 6 + 6 * block_names.index(f"block_{color}")
        except ValueError as e:
            raise ValueError(f"block_names {block_names} has no 'block_{color}'") from e
        scene_obs[k : k + 3] = pos
        scene_obs[k + 5] = yaw
    return EVAL_START_ROBOT_OBS.copy(), scene_obs


# ----------------------------------------------------------------------------------------------------------
# Reading the symbolic state of a running scene, and single-task starts


def symbolic_state_from_info(info: Mapping, scene: str = "D") -> SymbolicState:
    """The symbolic state of a sim ``info`` (contract §A), from joints, lights and block contacts.

    Where a block rests is :func:`~lerobot_spil.envs.calvin.scene_geometry.block_support` (the expert's rule):
    "grasped" and "drawer" as they are, the shelf plank is "slider_left"/"slider_right" by the side of the plank's
    centre, resting on blocks is "stacked_top" (and the block under it "stacked_bottom"), and everything else (the
    desk, the floor, nothing) counts as "table", CALVIN's only other place.
    """
    params = get_scene_params(check_scene(scene))
    si = info["scene_info"]
    state: SymbolicState = {
        "led": int(si["lights"]["led"]["logical_state"]),
        "lightbulb": int(si["lights"]["lightbulb"]["logical_state"]),
        "slider": "left" if float(si["doors"]["base__slide"]["current_state"]) > params.slider_range / 2 else "right",
        "drawer": "open" if float(si["doors"]["base__drawer"]["current_state"]) > params.drawer_range / 2 else "closed",
    }
    blocks = si["movable_objects"]
    grasped = 0
    for color in COLORS:
        name = f"block_{color}"
        support = block_support(blocks[name]["contacts"], blocks)
        if support == "grasped":
            place, grasped = "grasped", 1
        elif support == "drawer":
            place = "drawer"
        elif support == "slider":
            place = "slider_left" if float(blocks[name]["current_pos"][0]) < params.plank_x else "slider_right"
        elif support == "stacked":
            place = "stacked_top"
        else:
            place = "table"
        state[f"{color}_block"] = place
    for color in COLORS:  # the block a stacked_top block rests on
        if state[f"{color}_block"] == "stacked_top":
            for b, _ in blocks[f"block_{color}"]["contacts"]:
                if b in blocks and b != f"block_{color}":
                    state[f"{str(b).removeprefix('block_')}_block"] = "stacked_bottom"
    state["grasped"] = grasped
    return {k: state[k] for k in SYMBOLIC_KEYS}


def symbolic_state_from_scene_obs(scene_obs: Sequence[float], scene: str = "D") -> SymbolicState:
    """The symbolic state read from a ``scene_obs`` (24,) alone, by geometry — for when no ``info`` is at hand.

    Joints and lights as in :func:`symbolic_state_from_info`; a block is "drawer" below the desk top over the
    drawer, on the shelf side of the plank's centre behind the cabinet front, "stacked_top" when it rests a
    block height above another block, "grasped" when it is otherwise off its support, else "table". Without
    contacts a block held low cannot be told from one on the desk: prefer :func:`symbolic_state_from_info`.
    """
    from lerobot_spil.envs.calvin.scene_params import (
        BLOCK_Z,
        CABINET_FRONT_Y,
        TABLE_TOP_Z,
        get_scene_params,
    )

    params = get_scene_params(check_scene(scene))
    obs = np.asarray(scene_obs, dtype=float)
    if obs.shape != (24,):
        raise ValueError(f"scene_obs has shape {obs.shape}, expected (24,)")
    state: SymbolicState = {
        "led": int(round(obs[5])),
        "lightbulb": int(round(obs[4])),
        "slider": "left" if obs[0] > params.slider_range / 2 else "right",
        "drawer": "open" if obs[1] > params.drawer_range / 2 else "closed",
    }
    pos = {name: obs[6 + 6 * i : 9 + 6 * i] for i, name in enumerate(params.block_names)}
    lo, hi = params.drawer_cavity_x
    for name, p in pos.items():
        below = [
            o
            for o, q in pos.items()
            if o != name and np.linalg.norm(p[:2] - q[:2]) < 0.04 and 0.03 < p[2] - q[2] < 0.05
        ]
        if p[2] < TABLE_TOP_Z - 0.03 and lo <= p[0] <= hi:
            place = "drawer"
        elif below:
            place = "stacked_top"
            state[f"{below[0].removeprefix('block_')}_block"] = "stacked_bottom"
        elif p[2] > BLOCK_Z + 0.015:
            place = "grasped"
        elif p[1] > CABINET_FRONT_Y:
            place = "slider_left" if p[0] < params.plank_x else "slider_right"
        else:
            place = "table"
        key = f"{name.removeprefix('block_')}_block"
        if state.get(key) != "stacked_bottom":
            state[key] = place
    state["grasped"] = int(any(state[f"{c}_block"] == "grasped" for c in COLORS))
    return {k: state[k] for k in SYMBOLIC_KEYS}


def task_preconditions_hold(task: str, state: Mapping | Sequence[float], scene: str = "D") -> bool:
    """Whether ``task`` can be done now (exactly one symbolic rule applies).

    ``state``: a symbolic state, a sim ``info`` dict (read with contacts), or a ``scene_obs`` (24,) (read by
    geometry, :func:`symbolic_state_from_scene_obs`).
    """
    if isinstance(state, Mapping) and "scene_info" in state:
        state = symbolic_state_from_info(state, scene)
    elif not isinstance(state, Mapping):
        state = symbolic_state_from_scene_obs(state, scene)
    return len(next_symbolic_states(state, task)) == 1


@dataclass(frozen=True)
class SingleTaskStart:
    """Start of a single-task episode: an initial state of the 192, then setup tasks done before the task."""

    initial_state: Mapping[str, object] = field(hash=False)
    setup: tuple[str, ...]  # tasks (done by the scripted expert) that bring about the task's precondition


@functools.lru_cache(maxsize=64)
def single_task_starts(task: str, max_setup: int = 2) -> tuple[SingleTaskStart, ...]:
    """Every way to reach a state where ``task``'s precondition holds with the fewest setup tasks.

    Most tasks hold in some of CALVIN's 192 initial states (no setup). Lifting from the drawer, placing,
    stacking and unstacking need a block in the drawer, held or stacked first; for those the shortest setup
    sequences of the symbolic table are returned (e.g. ``lift_red_block_table`` before ``place_in_drawer``).
    Order: CALVIN's state order, then setup sequences in task order — deterministic.
    """
    check_task_names([task])
    frontier = [(s, ()) for s in initial_scene_states()]
    for _ in range(max_setup + 1):
        found = [
            SingleTaskStart(s0, setup)
            for s0, setup in frontier
            if len(next_symbolic_states(_apply(s0, setup), task)) == 1
        ]
        if found:
            return tuple(found)
        frontier = [
            (s0, (*setup, t))
            for s0, setup in frontier
            for t in TASK_NAMES
            if t != task and len(next_symbolic_states(_apply(s0, setup), t)) == 1
        ]
    raise ValueError(f"no initial state reaches the precondition of {task!r} within {max_setup} setup tasks")


def _apply(state: Mapping[str, object], tasks: Sequence[str]) -> SymbolicState:
    current = dict(state)
    for t in tasks:
        (current,) = next_symbolic_states(current, t)
    return current


if __name__ == "__main__":  # regenerate the cached official chain set
    _CACHE_PATH.parent.mkdir(parents=True, exist_ok=True)
    save_chains([c for i in trange(192, desc="CALVIN chains") for c in chains_for_state(i)], _CACHE_PATH)
