"""Collector throughput beside the raw env step rate, measured in the same run.

Prints, for scene D:
- raw env steps/s (physics only: ``CalvinSim.step`` with a constant action, no rendering) — the baseline;
- env steps/s with both cameras rendered (``step`` + ``render``);
- scripted play steps/s (the expert choosing actions + ``step`` + ``get_info``, no rendering, no writing);
- collector frames/s of ``lerobot-spil-collect`` end to end (play + rendering + writing the dataset with its
  language episodes), with MP4 videos and with PNG images,
each with its ratio to the raw step rate. Run: ``python benchmarks/bench_collect.py [--frames 1500]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from lerobot_spil.datasets.collect import CollectConfig, Collector, PlayConfig, play_actions, random_start  # noqa: E402
from lerobot_spil.envs.calvin.expert import ScriptedExpert  # noqa: E402
from lerobot_spil.envs.calvin.sim import CalvinSim  # noqa: E402

HOLD = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def rate(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=1500, help="play frames per collector run")
    p.add_argument("--steps", type=int, default=1000, help="steps of the env-rate measurements")
    p.add_argument("--static-size", type=int, default=200)
    p.add_argument("--gripper-size", type=int, default=84)
    args = p.parse_args()

    sim = CalvinSim("D", static_size=args.static_size, gripper_size=args.gripper_size, render=True)

    def physics():
        sim.step(HOLD)
        if sim.robot_obs()[0] > 0.3:
            sim.reset()

    raw = rate(physics, args.steps)
    sim.reset()
    rendered = rate(lambda: (physics(), sim.render()), args.steps // 2)

    rng = np.random.default_rng(0)
    config = PlayConfig()
    random_start(sim, rng, config.block_jitter)
    actions = play_actions(ScriptedExpert(sim, config.expert, seed=0), rng, config, Counter())
    play = rate(lambda: (sim.step(next(actions)), sim.get_info()), args.steps)
    sim.close()

    rows = [("raw env step (physics only)", raw), ("env step + render (both cameras)", rendered),
            ("scripted play step + info (no render)", play)]
    for videos in (True, False):
        with tempfile.TemporaryDirectory() as tmp:
            cfg = CollectConfig(scenes=("D",), frames=args.frames, repo_id="local/bench_collect",
                                root=Path(tmp) / "ds", use_videos=videos, static_size=args.static_size,
                                gripper_size=args.gripper_size, episode_frames=min(1800, args.frames))
            collector = Collector(cfg)
            t = time.perf_counter()
            assert collector.run() == 0
            rows.append((f"collector frames/s ({'MP4 videos' if videos else 'PNG images'}, "
                         f"{collector.annotator.labelled} language episodes)", args.frames / (time.perf_counter() - t)))

    print(f"\nscene D, cameras {args.static_size}x{args.static_size} + {args.gripper_size}x{args.gripper_size}, "
          f"{os.cpu_count()} CPUs, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    print(f"| measurement | per second | ratio to raw step rate |\n|---|---:|---:|")
    for name, value in rows:
        print(f"| {name} | {value:.1f} | {value / raw:.3f} |")


if __name__ == "__main__":
    main()
