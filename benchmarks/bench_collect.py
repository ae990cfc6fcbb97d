"""Collector throughput beside the raw env step rate, measured in the same run.

Prints, for scene D:
- raw env steps/s (physics only: ``CalvinSim.step`` with a constant action, no rendering) — the baseline;
- env steps/s with both cameras rendered (``step`` + ``render``);
- scripted play steps/s (the expert choosing actions + ``step`` + ``get_info``, no rendering, no writing);
- collector frames/s of ``lerobot-spil-collect`` end to end (play + rendering + writing the dataset with its
  language episodes), with MP4 videos, with PNG images, and with ``--no-cameras`` (CALVIN's state setting; also
  with ``--in-process``, i.e. without the background simulation process),
each with its ratio to the raw step rate. Rates are wall clock (what a user waits), collector runs with the
load average beside them (the machine may be shared), and every row with the CPU time a frame costs over all
processes (less sensitive to a shared machine). Run:
``python benchmarks/bench_collect.py [--frames 1500] [--blind-frames 6000] [--skip-cameras]``.
"""

from __future__ import annotations

import argparse
import os
import resource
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


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the background play process, video encoders)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def rate(fn, n: int) -> tuple[float, float]:
    """(calls per second of wall clock, CPU ms per call)."""
    t, cpu = time.perf_counter(), cpu_seconds()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - t), 1e3 * (cpu_seconds() - cpu) / n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=1500, help="play frames per collector run")
    p.add_argument("--steps", type=int, default=1000, help="steps of the env-rate measurements")
    p.add_argument("--static-size", type=int, default=200)
    p.add_argument("--gripper-size", type=int, default=84)
    p.add_argument("--blind-frames", type=int, default=6000, help="play frames of the --no-cameras run")
    p.add_argument("--skip-cameras", action="store_true", help="only the --no-cameras collector run")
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

    rows = [
        ("raw env step (physics only)", raw),
        ("env step + render (both cameras)", rendered),
        ("scripted play step + info (no render)", play),
    ]
    runs = [
        ("no cameras, background simulation", False, True, args.blind_frames, False),
        ("no cameras, --in-process", False, True, args.blind_frames, True),
    ]
    if not args.skip_cameras:
        runs = [("MP4 videos", True, True, args.frames, False), ("PNG images", True, False, args.frames, False), *runs]
    for name, cameras, videos, frames, in_process in runs:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = CollectConfig(
                scenes=("D",),
                frames=frames,
                repo_id="local/bench_collect",
                root=Path(tmp) / "ds",
                use_videos=videos,
                cameras=cameras,
                static_size=args.static_size,
                gripper_size=args.gripper_size,
                episode_frames=min(1800, frames),
                in_process=in_process,
            )
            collector = Collector(cfg)
            t, cpu = time.perf_counter(), cpu_seconds()
            assert collector.run() == 0
            wall, cpu = time.perf_counter() - t, cpu_seconds() - cpu
            rows.append(
                (
                    f"collector frames/s ({name}, {frames} frames, {collector.annotator.labelled} language "
                    f"episodes, load {os.getloadavg()[0]:.1f})",
                    (frames / wall, 1e3 * cpu / frames),
                )
            )

    print(
        f"\nscene D, cameras {args.static_size}x{args.static_size} + {args.gripper_size}x{args.gripper_size}, "
        f"{os.cpu_count()} CPUs, MUJOCO_GL={os.environ.get('MUJOCO_GL')}"
    )
    print("| measurement | per second (wall) | ratio to raw step rate | CPU ms per frame (all processes) |")
    print("|---|---:|---:|---:|")
    for name, (value, cpu_ms) in rows:
        print(f"| {name} | {value:.1f} | {value / raw[0]:.3f} | {cpu_ms:.2f} |")


if __name__ == "__main__":
    main()
