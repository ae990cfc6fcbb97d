"""``lerobot-spil-expert-table``: success of the scripted expert on every CALVIN task in every scene.

For each (task, scene) it runs N seeded episodes (physics only, no rendering). Each episode starts from a state
where the task's precondition holds — one of CALVIN's evaluation initial states that satisfies the task's
symbolic precondition (``chains.initial_scene_states`` / ``initial_condition_to_obs``), completed where the
task needs more than CALVIN's initial states offer (a block in the drawer, a stack, a block in hand: the latter
made by the expert itself lifting a block first). The expert then has CALVIN's 360 steps; success is the task
oracle seeing the task done at any step (as in CALVIN's evaluation). Prints and saves the 34 × 4 table in
markdown.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_spil.datasets.annotate import AnnotationConfig
from lerobot_spil.envs.calvin.chains import check_scene, initial_condition_to_obs, initial_scene_states
from lerobot_spil.envs.calvin.env import EP_LEN
from lerobot_spil.envs.calvin.expert import ExpertConfig, ScriptedExpert, TaskNotFeasible
from lerobot_spil.envs.calvin.scene_geometry import SceneGeometry
from lerobot_spil.envs.calvin.scene_params import SCENES
from lerobot_spil.envs.calvin.tasks import TASK_NAMES, TaskOracle, check_task_names, symbolic_preconditions_hold

EPISODE_STEPS = EP_LEN  # CALVIN's steps per subtask
SETTLE_STEPS = 5  # zero-action steps after a reset, so blocks rest on their supports (contacts exist)
HOLD = np.array([0, 0, 0, 0, 0, 0, 1.0])


def _symbolic_requirement(task: str) -> tuple[str, dict]:
    """(task whose symbolic precondition the initial state must meet, extra needs) for ``task``."""
    if task.startswith("lift_") and task.endswith("_drawer"):
        color = task.split("_")[1]
        return f"lift_{color}_block_table", {"drawer": "open", "into_drawer": f"block_{color}"}
    if task in ("place_in_slider", "place_in_drawer", "stack_block"):
        needs = {"hold": True}
        if task == "place_in_drawer":
            needs["drawer"] = "open"
        return "lift_red_block_table", needs  # any block on the table; the held one is chosen at run time
    if task == "unstack_block":
        return "lift_red_block_table", {"stack": True}  # two blocks on the table, one then put on the other
    return task, {}


def _settle(sim, steps: int = SETTLE_STEPS) -> None:
    for _ in range(steps):
        sim.step(HOLD.copy())


PREPARE_TRIES = 5  # preliminary lifts (for tasks that start with a block in hand) tried before giving up


def prepare_episode(sim, task: str, rng: np.random.Generator, expert_config: ExpertConfig | None = None) -> None:
    """Reset ``sim`` to a random state in which ``task``'s precondition holds (see module doc).

    Raises TaskNotFeasible when the preparation (e.g. the preliminary lift) did not reach such a state in
    ``PREPARE_TRIES`` tries; a preparation is not part of the task, so a failed one is simply redrawn.
    """
    for attempt in range(PREPARE_TRIES):
        try:
            return _prepare_once(sim, task, rng, expert_config)
        except TaskNotFeasible:
            if attempt == PREPARE_TRIES - 1:
                raise


def _prepare_once(sim, task: str, rng: np.random.Generator, expert_config: ExpertConfig | None) -> None:
    base_task, needs = _symbolic_requirement(task)
    states = [s for s in initial_scene_states() if symbolic_preconditions_hold(base_task, s)]
    if "drawer" in needs:
        states = [s for s in states if s["drawer"] == needs["drawer"]]
    if needs.get("hold") or needs.get("stack"):
        states = [s for s in states if [s[f"{c}_block"] for c in ("red", "blue", "pink")].count("table") == 2]
    if task == "place_in_slider":  # the shelf part the door leaves open (left when it is right) must be empty
        open_side = {"right": "slider_left", "left": "slider_right"}
        states = [
            s for s in states if not any(s[f"{c}_block"] == open_side[s["slider"]] for c in ("red", "blue", "pink"))
        ]
    if not states:
        raise TaskNotFeasible(f"no CALVIN initial state fits task {task!r}")
    state = states[int(rng.integers(len(states)))]
    robot_obs, scene_obs = initial_condition_to_obs(state, sim.scene, sim.block_names)
    if "into_drawer" in needs:
        _put_block_in_drawer(sim, scene_obs, needs["into_drawer"], rng)
    if needs.get("stack"):
        on_table = [b for b in sim.block_names if state[b.replace("block_", "") + "_block"] == "table"]
        top, bottom = rng.permutation(on_table)[:2]
        i, j = sim.block_names.index(top), sim.block_names.index(bottom)
        scene_obs[6 + 6 * i : 9 + 6 * i] = scene_obs[6 + 6 * j : 9 + 6 * j] + np.array([0.0, 0.0, 0.04 + 0.001])
    sim.reset(robot_obs, scene_obs)
    _settle(sim, 15 if needs.get("stack") else SETTLE_STEPS)
    if needs.get("hold"):
        expert = ScriptedExpert(sim, expert_config, seed=int(rng.integers(2**31)))
        on_table = [b for b in sim.block_names if expert.geometry.block_support(b) == "table"]
        block = on_table[int(rng.integers(len(on_table)))]
        for action in expert.plan(f"lift_{block.replace('block_', '')}_block_table"):
            sim.step(action)
        if expert.geometry.held_block() is None:
            raise TaskNotFeasible(f"preparing {task!r}: the preliminary lift of {block} failed")


def _put_block_in_drawer(sim, scene_obs: np.ndarray, block: str, rng: np.random.Generator) -> None:
    """Move ``block``'s pose in ``scene_obs`` to a free spot of the (open) drawer."""
    sim.reset(None, scene_obs)  # the drawer's geometry at its state
    spot = SceneGeometry(sim).free_spot("drawer", block, rng)
    if spot is None:
        raise TaskNotFeasible(f"no room for {block} in the drawer")
    i = sim.block_names.index(block)
    scene_obs[6 + 6 * i : 9 + 6 * i] = spot + np.array([0.0, 0.0, 0.001])


def run_episode(
    sim,
    task: str,
    seed: int,
    expert_config: ExpertConfig | None = None,
    oracle: TaskOracle | None = None,
    max_steps: int = EPISODE_STEPS,
) -> bool:
    """One seeded episode: prepare a start state for ``task``, let the expert try; True on oracle success."""
    return episode_frames(sim, task, seed, expert_config, oracle, max_steps) is not None


def episode_frames(
    sim,
    task: str,
    seed: int,
    expert_config: ExpertConfig | None = None,
    oracle: TaskOracle | None = None,
    max_steps: int = EPISODE_STEPS,
) -> int | None:
    """:func:`run_episode`, returning the steps the expert took until the oracle saw the task done (None: failed)."""
    rng = np.random.default_rng(seed)
    prepare_episode(sim, task, rng, expert_config)
    expert = ScriptedExpert(sim, expert_config, seed=int(rng.integers(2**31)))
    return expert.frames_to_success(task, max_steps=max_steps, oracle=oracle)


def episode_seed(seed: int, scene: str, task: str, episode: int) -> int:
    """The seed of one table episode: independent streams per (seed, scene, task, episode)."""
    return int(
        np.random.SeedSequence([seed, SCENES.index(scene), TASK_NAMES.index(task), episode]).generate_state(1)[0]
    )


def _scene_cells(
    scene: str, tasks: Sequence[str], episodes: int, seed: int, expert_config: ExpertConfig | None, queue=None
) -> dict[str, list[int | None]]:
    """Steps to success of every episode of every task in one scene (a worker's share of the table)."""
    from lerobot_spil.envs.calvin.sim import CalvinSim

    sim, oracle, frames = CalvinSim(scene, render=False), TaskOracle(), {}
    for task in tasks:
        frames[task] = []
        for e in range(episodes):
            n = None
            with contextlib.suppress(TaskNotFeasible):  # a failed preparation counts as a failure of the expert
                n = episode_frames(sim, task, episode_seed(seed, scene, task, e), expert_config, oracle)
            frames[task].append(n)
            if queue is not None:
                queue.put(1)
    sim.close()
    return frames


def success_rates(frames: dict[str, dict[str, list[int | None]]]) -> dict[str, dict[str, float]]:
    """``{task: {scene: success rate}}`` of a :func:`frames_table`."""
    return {t: {s: float(np.mean([n is not None for n in ns])) for s, ns in row.items()} for t, row in frames.items()}


def frames_table(
    tasks: Sequence[str],
    scenes: Sequence[str],
    episodes: int,
    seed: int = 0,
    expert_config: ExpertConfig | None = None,
    progress: bool = True,
    workers: int = 1,
) -> dict[str, dict[str, list[int | None]]]:
    """``{task: {scene: [steps to success, or None, per episode]}}`` over ``episodes`` seeded episodes per cell
    (:func:`success_rates` turns it into the success table).

    ``workers`` > 1 runs scenes in parallel processes; results do not depend on it (every episode is seeded
    on its own).
    """
    total = len(tasks) * len(scenes) * episodes
    bar = tqdm(total=total, desc="expert episodes", disable=not progress)
    if workers <= 1:
        per_scene = {}
        for scene in scenes:
            per_scene[scene] = _scene_cells(scene, tasks, episodes, seed, expert_config, _BarQueue(bar))
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ctx.Manager() as manager, ctx.Pool(min(workers, len(scenes))) as pool:
            queue = manager.Queue()
            jobs = {s: pool.apply_async(_scene_cells, (s, tasks, episodes, seed, expert_config, queue)) for s in scenes}
            done = 0
            while done < total:
                done += queue.get()
                bar.update(1)
            per_scene = {s: job.get() for s, job in jobs.items()}
    bar.close()
    return {t: {s: per_scene[s][t] for s in scenes} for t in tasks}


class _BarQueue:
    """The ``put`` of a queue, advancing a progress bar (single-process runs)."""

    def __init__(self, bar):
        self.bar = bar

    def put(self, n: int) -> None:
        self.bar.update(n)


def format_table(table: dict[str, dict[str, float]], scenes: Sequence[str], episodes: int) -> str:
    """Markdown table: one row per task, one column per scene, success in %, and a mean row."""
    lines = [f"| task ({episodes} episodes per cell) | " + " | ".join(scenes) + " |", "|---|" + "---:|" * len(scenes)]
    for task, row in table.items():
        lines.append(f"| {task} | " + " | ".join(f"{100 * row[s]:.0f}" for s in scenes) + " |")
    means = [np.mean([row[s] for row in table.values()]) for s in scenes]
    lines.append("| **mean** | " + " | ".join(f"**{100 * m:.1f}**" for m in means) + " |")
    return "\n".join(lines)


def format_frames_table(frames: dict[str, dict[str, list[int | None]]], scenes: Sequence[str], window: int) -> str:
    """Markdown table: median steps the expert took to success per cell, and the share of successes longer
    than ``window`` (CALVIN's annotation window: the first steps of such a demonstration are never labelled)."""
    lines = ["| task (median steps to success) | " + " | ".join(scenes) + f" | > {window} steps |",
             "|---|" + "---:|" * (len(scenes) + 1)]  # fmt: skip
    done_all = []
    for task, row in frames.items():
        done = [[n for n in row[s] if n is not None] for s in scenes]
        done_all += [n for d in done for n in d]
        cells = [f"{np.median(d):.0f}" if d else "–" for d in done]
        longer = [n > window for d in done for n in d]
        lines.append(f"| {task} | " + " | ".join(cells) + f" | {100 * np.mean(longer) if longer else 0:.0f}% |")
    longer = np.mean([n > window for n in done_all]) if done_all else 0.0
    lines.append("| **all** | " + " | ".join("" for _ in scenes) + f" | **{100 * longer:.0f}%** |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20, help="seeded episodes per (task, scene) cell")
    parser.add_argument("--scenes", default="A,B,C,D", help="comma-separated scenes")
    parser.add_argument("--tasks", default="all", help="comma-separated CALVIN task names, or 'all'")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", type=float, default=0.0, help="expert action noise (ExpertConfig.action_noise)")
    parser.add_argument("--path-variation", type=float, default=0.0, help="ExpertConfig.path_variation (m)")
    parser.add_argument("--speed-range", default=None,
                        help="LO,HI: each plan draws its speed from this range (the collector's play: 0.5,1.0); "
                        "default: full speed")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="processes (scenes run in parallel)")
    parser.add_argument("--output", type=Path, default=None, help="write the markdown table (and a .json) here")
    parser.add_argument("--frames", action="store_true",
                        help="also print the median steps to success per cell, and the share longer than CALVIN's "
                        "64-frame annotation window")  # fmt: skip
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        scenes = [check_scene(s) for s in args.scenes.split(",")]
        tasks = list(TASK_NAMES) if args.tasks == "all" else check_task_names(args.tasks.split(","))
        speed_range = None
        if args.speed_range is not None:
            try:
                speed_range = tuple(float(v) for v in args.speed_range.split(","))
            except ValueError:
                speed_range = ()
            if len(speed_range) != 2:
                raise ValueError(f"--speed-range must be LO,HI (two numbers), got {args.speed_range!r}")
        config = ExpertConfig(action_noise=args.noise, path_variation=args.path_variation, speed_range=speed_range)
        if args.output is not None:  # before the episodes run, not after: an unwritable --output loses nothing
            args.output.parent.mkdir(parents=True, exist_ok=True)
    except (ValueError, OSError) as e:
        parser.error(str(e))
    frames = frames_table(tasks, scenes, args.episodes, args.seed, config, workers=args.workers)
    table = success_rates(frames)
    text = format_table(table, scenes, args.episodes)
    if args.frames:
        text += "\n\n" + format_frames_table(frames, scenes, AnnotationConfig.window)
    print(text)
    if args.output is not None:
        args.output.write_text(text + "\n", encoding="utf-8")
        saved = {"success": table, "frames": frames} if args.frames else table
        args.output.with_suffix(".json").write_text(json.dumps(saved, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
