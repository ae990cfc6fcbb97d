"""CALVIN env speed: steps per second through LeRobot's vector env (as lerobot-eval steps it), the raw simulator
with and without cameras, and the physics-only rate.

    python benchmarks/bench_env.py [--scene D] [--steps 600] [--repeats 3]

All are measured in the same run on the same machine, in one process, with random relative actions from
CALVIN's evaluation start pose:
- physics only: 8 × mj_step per env step (no control, no observations) — the floor set by MuJoCo itself;
- sim, no cameras: CalvinSim step() + robot_obs() + scene_obs() + get_info() (what the task oracle needs);
- sim, both cameras: the same plus render() of the 200×200 static and 84×84 gripper cameras (fast render path);
- sim, no cameras, pybullet controller: as "sim, no cameras" with ``--env.controller=pybullet`` (PyBullet's IK, up
  to 20 damped iterations a step instead of ~3);
- vector env: ``calvin_d``'s ``create_envs(n_envs=1)`` (LeRobot's SyncVectorEnv of CalvinEnv behind its
  freeze-after-episode-end wrapper) stepped as ``lerobot-eval`` does: ``step`` then ``call("task_description")``,
  with ``--env.obs_type=state`` (no cameras) and the default ``pixels_agent_pos`` (both cameras); this includes
  the task oracle, the observation dict and the vector env's batching.
Targets, wall clock through the vector env in one process: >= 300 steps/s with both cameras, >= 2000 without.
The original PyBullet CALVIN runs 15–17 and 460–510 on the 2-core CI machine
(shared/reference/calvin-renders/README.md). On a shared machine compare rows of the same run; the load average
is printed.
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

from lerobot_spil.envs.calvin.controller import ControlConfig  # noqa: E402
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


def _vector_env_rate(scene: str, obs_type: str, actions: np.ndarray, repeats: int) -> tuple[float, float]:
    """Steps/s of ``create_envs(n_envs=1)`` stepped like lerobot-eval's rollout (a new chain every 150 steps)."""
    from lerobot.envs.factory import make_env_config
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION

    import lerobot_spil  # noqa: F401  (registers the calvin env types)

    cfg = make_env_config("calvin", scene=scene, obs_type=obs_type, subtask_steps=10**6)
    vec = cfg.create_envs(n_envs=1)[cfg.task][0]
    batch = actions[:, None, :].astype(np.float32)

    def step(i: int) -> None:
        if i % 150 == 0:
            vec.reset(seed=[i], options={NEW_ROLLOUT_OPTION: True})
        vec.step(batch[i])
        vec.call("task_description")

    try:
        step(0)
        return _rate(step, len(actions), repeats)
    finally:
        vec.close()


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

    rows = [
        ("physics only (8 mj_step)", timed(physics), ""),
        ("sim, no cameras", timed(env_blind), ""),
        ("sim, both cameras", timed(env_cameras), ""),
    ]
    sim.close()
    sim = CalvinSim(args.scene, render=False, control=ControlConfig.preset("pybullet"))
    rows.append(("sim, no cameras, pybullet IK", timed(env_blind), ""))
    sim.close()
    for obs_type, label, target in (
        ("state", "vector env, no cameras", ">= 2000"),
        ("pixels_agent_pos", "vector env, both cameras", ">= 300"),
    ):
        rows.append((label, _vector_env_rate(args.scene, obs_type, actions, args.repeats), target))

    physics_cpu = rows[0][1][0]
    print(
        f"CALVIN scene {args.scene}: {args.steps} steps x best of {args.repeats}, reset every 150 steps, "
        f"random relative actions; load average {os.getloadavg()[0]:.1f}, LP_NUM_THREADS="
        f"{os.environ.get('LP_NUM_THREADS')}"
    )
    print(f"{'':28s}{'steps/s (1 core)':>18s}{'vs physics':>12s}{'wall steps/s':>14s}{'target':>10s}")
    for label, (cpu, wall), target in rows:
        print(f"{label:28s}{cpu:18.0f}{cpu / physics_cpu:12.2f}{wall:14.0f}{target:>10s}")


if __name__ == "__main__":
    main()
