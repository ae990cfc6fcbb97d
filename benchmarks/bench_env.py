"""CalvinSim speed: env steps per second with both cameras, without cameras, and the physics-only rate.

    python benchmarks/bench_env.py [--scene D] [--steps 600] [--repeats 3]

All three are measured in the same run on the same machine, on one thread, with random relative actions from
CALVIN's evaluation start pose:
- physics only: 8 × mj_step per env step (no control, no observations) — the floor set by MuJoCo itself;
- env, no cameras: step() + robot_obs() + scene_obs() + get_info() (what the task oracle needs every step);
- env, both cameras: the same plus render() of the 200×200 static and 84×84 gripper cameras (fast render path).
Targets (one CPU core): >= 300 env steps/s with both cameras, >= 2000 without. The original PyBullet CALVIN runs
15–17 and 460–510 on the 2-core CI machine (shared/reference/calvin-renders/README.md).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "1")  # Mesa llvmpipe: render on the calling thread (one core)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_spil.envs.calvin.sim import SUBSTEPS, CalvinSim  # noqa: E402


def _rate(fn, steps: int, repeats: int) -> tuple[float, float]:
    """Best (CPU-time, wall-clock) steps/s over `repeats` runs of `steps` calls.

    CPU time of the process (all its threads, the software renderer's included) is the one-core figure; it does
    not depend on what else runs on a shared machine. Wall clock is printed beside it.
    """
    best_cpu = best_wall = 0.0
    for _ in range(repeats):
        cpu, wall = time.process_time(), time.perf_counter()
        for i in range(steps):
            fn(i)
        best_cpu = max(best_cpu, steps / (time.process_time() - cpu))
        best_wall = max(best_wall, steps / (time.perf_counter() - wall))
    return best_cpu, best_wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default="D")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(args.steps, 7))

    sim = CalvinSim(args.scene, render=True)

    def physics(_: int) -> None:
        for _ in range(SUBSTEPS):
            mujoco.mj_step(sim.model, sim.data)

    def env_blind(i: int) -> None:
        sim.step(actions[i])
        sim.robot_obs(), sim.scene_obs(), sim.get_info()

    def env_cameras(i: int) -> None:
        env_blind(i)
        sim.render()

    def timed(fn) -> tuple[float, float]:
        sim.reset()
        return _rate(lambda i: (i % 150 == 0 and sim.reset()) or fn(i), args.steps, args.repeats)

    rows = [("physics only (8 mj_step)", timed(physics), ""),
            ("env, no cameras", timed(env_blind), ">= 2000"),
            ("env, both cameras", timed(env_cameras), ">= 300")]
    sim.close()

    physics_cpu = rows[0][1][0]
    print(f"CalvinSim scene {args.scene}: {args.steps} steps x best of {args.repeats}, reset every 150 steps, "
          f"random relative actions; step + robot_obs + scene_obs + get_info (+ render)")
    print(f"{'':28s}{'steps/s (1 core)':>18s}{'vs physics':>12s}{'wall steps/s':>14s}{'target':>10s}")
    for label, (cpu, wall), target in rows:
        print(f"{label:28s}{cpu:18.0f}{cpu / physics_cpu:12.2f}{wall:14.0f}{target:>10s}")


if __name__ == "__main__":
    main()
