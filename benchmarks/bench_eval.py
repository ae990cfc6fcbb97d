"""CALVIN evaluation throughput through ``lerobot-eval``: chains per hour for batch 1 / 2, sync / async envs.

    python benchmarks/bench_eval.py [--obs-type state] [--chains 20] [--configs 1,2s,2a] [--policy-ms 1.0]

A cheap deterministic stand-in policy is trained for one step by the real ``lerobot-train`` (a tiny ACT on a
few random frames of robot_obs + scene_obs: it fails every subtask, so every chain lasts one subtask, 360 steps)
and evaluated by the real ``lerobot-eval`` (``--env.type=calvin_d``; with ``--obs-type pixels_agent_pos`` the env
renders both cameras every step and the stand-in ignores them), once per configuration: ``1`` (batch 1),
``2s`` (batch 2, SyncVectorEnv), ``2a`` (batch 2, AsyncVectorEnv), and likewise ``4s`` / ``4a``. The stand-in's
own cost per step is timed alone and printed; ``--policy-ms`` adds a busy-wait to every ``select_action`` call
(per batch, in the main process) so the figures hold for a policy costing that much. Chains per hour come from
``eval_info.json``'s ``eval_s`` (the rollouts, with the async workers' start-up, without the policy's); the first
10 chains also render their video, as ``lerobot-eval`` always does, so run enough chains (default 20) that the
figure is not mostly video. Wall clock, with the load average of the machine beside each figure.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

STEPS_PER_CHAIN = 360  # a stand-in that fails the first subtask ends each chain after its 360 steps
CONFIGS = {"1": (1, False), "2s": (2, False), "2a": (2, True), "4s": (4, False), "4a": (4, True)}
# Adds a fixed cost to every select_action of the stand-in, in the lerobot-eval process (see --policy-ms).
SLOW_POLICY_HOOK = """
import os, time
from lerobot.policies.act.modeling_act import ACTPolicy
_cost = float(os.environ["BENCH_POLICY_MS"]) / 1e3
_select = ACTPolicy.select_action
def _select_action(self, batch, **kw):
    end = time.perf_counter() + _cost
    out = _select(self, batch, **kw)
    while time.perf_counter() < end:
        pass
    return out
ACTPolicy.select_action = _select_action
"""


def _exe(name: str) -> str:
    return shutil.which(name) or str(Path(sys.executable).parent / name)


def _env() -> dict:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def make_stand_in(folder: Path) -> Path:
    """A tiny ACT (``lerobot-train``, 1 step) on 2 episodes of random state frames of the schema; its checkpoint."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _stand_in import train_state_act_stand_in

    return train_state_act_stand_in(folder, "local/bench_eval", chunk_size=10)


def stand_in_cost_ms(checkpoint: Path, obs_type: str, steps: int = 200) -> float:
    """The stand-in's mean time per step alone (preprocessor + select_action + postprocessor, batch 1)."""
    import torch
    from lerobot.envs.factory import make_env_config
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import lerobot_spil  # noqa: F401  (registers the calvin envs)
    from lerobot_spil.envs.calvin.env import CalvinEnv

    torch.set_num_threads(1)
    cfg = make_env_config("calvin_d", obs_type=obs_type)
    from lerobot.configs.policies import PreTrainedConfig

    policy_cfg = PreTrainedConfig.from_pretrained(checkpoint)
    policy_cfg.pretrained_path = checkpoint
    policy = make_policy(policy_cfg, env_cfg=cfg)
    pre, post = make_pre_post_processors(policy_cfg, pretrained_path=str(checkpoint))
    env = CalvinEnv(obs_type=obs_type)
    obs, _ = env.reset(seed=0)
    batch_obs = {k: ({c: im[None] for c, im in v.items()} if isinstance(v, dict) else v[None]) for k, v in obs.items()}
    observation = preprocess_observation(batch_obs)
    observation["task"] = [env.task_description]
    policy.reset()
    with torch.inference_mode():
        for _ in range(20):
            post(policy.select_action(pre(dict(observation))))
        t = time.perf_counter()
        for _ in range(steps):
            post(policy.select_action(pre(dict(observation))))
    env.close()
    return 1e3 * (time.perf_counter() - t) / steps


def run_eval(
    checkpoint: Path, out: Path, obs_type: str, chains: int, batch: int, use_async: bool, policy_ms: float
) -> dict:
    """One ``lerobot-eval`` run; its eval_info.json plus the wall time of the whole command."""
    cmd = [
        _exe("lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=calvin_d",
        f"--env.obs_type={obs_type}", f"--eval.n_episodes={chains}", f"--eval.batch_size={batch}",
        f"--eval.use_async_envs={str(use_async).lower()}", f"--output_dir={out}",
    ]  # fmt: skip
    env = _env()
    if policy_ms > 0:
        hook = out.parent / f"{out.name}_hook"
        hook.mkdir(parents=True, exist_ok=True)
        (hook / "sitecustomize.py").write_text(SLOW_POLICY_HOOK)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(hook), env.get("PYTHONPATH", "")) if p)
        env["BENCH_POLICY_MS"] = str(policy_ms)
    start = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode:
        raise RuntimeError(f"lerobot-eval failed:\n{proc.stderr[-3000:]}")
    info = json.loads((out / "eval_info.json").read_text())
    return {"eval_s": info["overall"]["eval_s"], "wall_s": wall, "avg_len": info["overall"]["avg_sum_reward"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obs-type", default="state", choices=["state", "pixels_agent_pos"])
    p.add_argument("--chains", type=int, default=20, help="chains per configuration (the first 10 make videos)")
    p.add_argument("--configs", default="1,2s,2a", help=f"comma-separated, of {list(CONFIGS)}")
    p.add_argument(
        "--policy-ms",
        type=float,
        default=0.0,
        help="extra cost per select_action call (ms), so the figures hold for a policy that slow",
    )
    p.add_argument("--keep", type=Path, default=None, help="keep the checkpoint and eval outputs here")
    args = p.parse_args()
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    for c in configs:
        if c not in CONFIGS:
            p.error(f"unknown config {c!r}; expected some of {list(CONFIGS)}")

    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench_eval_"))
    folder.mkdir(parents=True, exist_ok=True)
    checkpoint = make_stand_in(folder)
    cost = stand_in_cost_ms(checkpoint, args.obs_type)
    rows = []
    for c in configs:
        batch, use_async = CONFIGS[c]
        r = run_eval(checkpoint, folder / f"eval_{c}", args.obs_type, args.chains, batch, use_async, args.policy_ms)
        rows.append((c, batch, use_async, r, os.getloadavg()[0]))
    if args.keep is None:
        shutil.rmtree(folder, ignore_errors=True)

    print(
        f"\nlerobot-eval --env.type=calvin_d --env.obs_type={args.obs_type}, {args.chains} chains per row "
        f"(first 10 with video), {os.cpu_count()} CPUs; stand-in tiny ACT {cost:.2f} ms a step alone"
        + (f", + {args.policy_ms:.1f} ms per select_action" if args.policy_ms else "")
    )
    print("| batch | envs | chains/hour | env steps/s | 1000 chains (min) | avg len | load |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for _, batch, use_async, r, load in rows:
        per_hour = 3600 * args.chains / r["eval_s"]
        steps = args.chains * STEPS_PER_CHAIN * (1 + r["avg_len"])  # a chain runs until its first failed subtask
        print(
            f"| {batch} | {'async' if use_async else 'sync'} | {per_hour:.0f} | {steps / r['eval_s']:.0f} | "
            f"{60000 / per_hour:.1f} | {r['avg_len']:.2f} | {load:.1f} |"
        )


if __name__ == "__main__":
    main()
