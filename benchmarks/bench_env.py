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

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_spil.envs.calvin.sim import SUBSTEPS, CalvinSim  # noqa: E402


def _rate(fn, steps: int, repeats: int) -> float:
    """Best steps/s over `repeats` runs of `steps` calls (best, because the machine is shared)."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(steps):
            fn(i)
        best = max(best, steps / (time.perf_counter() - start))
    return best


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

    def timed(fn) -> float:
        sim.reset()
        return _rate(lambda i: (i % 150 == 0 and sim.reset()) or fn(i), args.steps, args.repeats)

    physics_rate = timed(physics)
    blind_rate = timed(env_blind)
    camera_rate = timed(env_cameras)
    sim.close()

    print(f"CalvinSim scene {args.scene}: {args.steps} steps × best of {args.repeats}, reset every 150 steps")
    print(f"{'':28s}{'steps/s':>10s}{'vs physics':>12s}{'target':>10s}")
    print(f"{'physics only (8 mj_step)':28s}{physics_rate:10.0f}{1.0:12.2f}{'':>10s}")
    print(f"{'env, no cameras':28s}{blind_rate:10.0f}{blind_rate / physics_rate:12.2f}{'>= 2000':>10s}")
    print(f"{'env, both cameras':28s}{camera_rate:10.0f}{camera_rate / physics_rate:12.2f}{'>= 300':>10s}")


if __name__ == "__main__":
    main()
