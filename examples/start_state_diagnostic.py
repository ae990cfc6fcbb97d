"""Does a policy fail CALVIN's chains because of where they start? Success per task from two start states.

For the language episodes of a dataset (``--per-task`` of each task), the policy is run on the episode's own
instruction, in a fresh single-task ``calvin_d`` env, from
- ``data``: the episode's first frame (robot and scene as recorded: a state the policy was trained from), and
- ``eval``: the same scene with the robot at CALVIN's evaluation start pose, where every LH-MTLC chain begins.
The two columns differ only in the robot's start, so a gap between them is what the start pose costs. Episodes
that begin with a block in the closed gripper are left out (moving the robot would drop it).

    python examples/start_state_diagnostic.py --policy-path outputs/spil/checkpoints/last/pretrained_model \
        --dataset-root data/calvin_d --per-task 3 [--steps 360] [--tasks open_drawer,close_drawer]

State-setting checkpoints (``--env.obs_type=state``) only; each episode runs in the scene its record names.
Prints a table and the totals.
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from tqdm import tqdm

import lerobot_spil  # noqa: F401  (registers the policies and env types)
from lerobot_spil.datasets import schema
from lerobot_spil.envs.calvin.controller import EVAL_START_ROBOT_OBS
from lerobot_spil.envs.calvin.env import CalvinEnv

START_KINDS = ("data", "eval")
HOLDING_WIDTH = 0.01  # m: a closed gripper this wide holds something (closed on nothing it reads ~0)


def load_policy(path: str):
    """The policy and its pre/post processors, as lerobot-eval loads them."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu"
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=path)
    return policy, pre, post


def first_frames(root: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """robot_obs and scene_obs of frame 0 of every episode of a camera-free dataset."""
    import pandas as pd

    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}/data: no parquet files; expected a LeRobotDataset written by this project")
    out = {}
    for f in files:
        df = pd.read_parquet(f, columns=[schema.STATE, schema.ENV_STATE, "episode_index", "frame_index"])
        for row in df[df["frame_index"] == 0].itertuples(index=False):
            out[int(row[2])] = (np.asarray(row[0], np.float64), np.asarray(row[1], np.float64))
    return out


def rollout(policy, pre, post, env: CalvinEnv, start, instruction: str, steps: int) -> bool:
    """Whether the policy completes the env's task from ``start`` within ``steps`` steps."""
    from lerobot.envs.utils import preprocess_observation

    obs, _ = env.reset(options={"start_state": start})
    policy.reset()
    for _ in range(steps):
        batch = preprocess_observation({k: v[None] for k, v in obs.items()})
        batch["task"] = [instruction]
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch)))[0].numpy()
        obs, reward, terminated, truncated, _ = env.step(action)
        if reward > 0:
            return True
        if terminated or truncated:
            return False
    return False


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy-path", required=True)
    p.add_argument("--dataset-root", required=True, type=Path)
    p.add_argument("--per-task", type=int, default=3, help="language episodes per task")
    p.add_argument("--steps", type=int, default=360, help="steps per attempt (CALVIN's subtask budget: 360)")
    p.add_argument("--tasks", default=None, help="comma-separated task names (default: all in the dataset)")
    p.add_argument("--seed", type=int, default=0, help="which language episodes are drawn")
    args = p.parse_args()
    torch.set_num_threads(1)

    records = schema.load_language_records(args.dataset_root)
    if not records:
        raise SystemExit(f"{args.dataset_root}: no language episodes ({schema.LANGUAGE_RECORDS_FILE})")
    frames = first_frames(args.dataset_root)
    by_task = defaultdict(list)
    for r in records:
        robot_obs = frames[r.episode_index][0]
        if not (robot_obs[14] < 0 and robot_obs[6] > HOLDING_WIDTH):  # not holding something at the start
            by_task[r.task_id].append(r)
    tasks = sorted(by_task) if args.tasks is None else args.tasks.split(",")
    rng = np.random.default_rng(args.seed)
    policy, pre, post = load_policy(args.policy_path)

    wins = {kind: defaultdict(int) for kind in START_KINDS}
    tried = defaultdict(int)
    jobs = [(t, r) for t in tasks for r in rng.permutation(by_task[t])[: args.per_task]]
    for task, rec in tqdm(jobs, desc="episodes", unit="ep"):
        robot_obs, scene_obs = frames[rec.episode_index]
        tried[task] += 1
        for kind in START_KINDS:
            env = CalvinEnv(scene=rec.scene, task=task, obs_type="state", subtask_steps=args.steps)
            start = (robot_obs if kind == "data" else EVAL_START_ROBOT_OBS, scene_obs)
            wins[kind][task] += rollout(policy, pre, post, env, start, rec.instruction, args.steps)
            env.close()
    print("| task | from its data start | from CALVIN's eval start pose |\n|---|---|---|")
    for t in tasks:
        print(f"| {t} | {wins['data'][t]}/{tried[t]} | {wins['eval'][t]}/{tried[t]} |")
    n = sum(tried.values())
    totals = {kind: sum(wins[kind].values()) for kind in START_KINDS}
    print(f"| **all** | **{totals['data']}/{n}** ({totals['data'] / n:.0%}) | **{totals['eval']}/{n}** "
          f"({totals['eval'] / n:.0%}) |")  # fmt: skip
    print(json.dumps({"episodes": n, **{f"success_from_{k}": totals[k] / n for k in START_KINDS}}))


if __name__ == "__main__":
    main()
