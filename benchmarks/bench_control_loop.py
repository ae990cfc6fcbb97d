"""Per-tick latency of the deployment control loop on ``calvin_sim``, against a 30 Hz loop's 33.3 ms budget.

The loop is LeRobot's own: ``build_rollout_context`` (as ``lerobot-rollout`` builds it) and, every tick,
``robot.get_observation()`` + the robot observation processor + ``send_next_action`` (policy preprocessor,
``select_action``, postprocessor, robot action processor, ``robot.send_action``), i.e. what
``--strategy.type=base`` runs, without its sleep. The engine's ``get_action`` and the robot's
``send_action`` are timed through thin wrappers, so the tick is split into

    observe  = get_observation (render the two cameras, read robot_obs) + observation processor
    policy   = SPIL pre/post-processors + select_action (a new N_h-action skill every N_h ticks)
    send     = robot-side action processing + send_action (one 1/30 s simulation step)

Baseline in the same run: the same robot and loop with a constant action instead of the policy
(observe + send only). Printed ratios: tick / budget and tick / baseline.

    python benchmarks/bench_control_loop.py                      # paper-size SPIL (random weights), 300 ticks
    python benchmarks/bench_control_loop.py --size tiny --control ee_pipeline
    python benchmarks/bench_control_loop.py --policy-path outputs/spil/checkpoints/last/pretrained_model

Set MUJOCO_GL=egl; say which allocator you ran with (jemalloc via LD_PRELOAD or glibc): it is printed.
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from threading import Event

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

BUDGET_MS = 1000.0 / 30.0


def stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return (
        f"mean {a.mean():6.2f}  p50 {np.percentile(a, 50):6.2f}  p95 {np.percentile(a, 95):6.2f}  max {a.max():7.2f} ms"
    )


def build_context(policy_path: str, robot_cfg, task: str, device: str):
    from lerobot.configs import PreTrainedConfig
    from lerobot.rollout import RolloutConfig, build_rollout_context
    from lerobot.rollout.configs import BaseStrategyConfig

    policy_cfg = PreTrainedConfig.from_pretrained(policy_path)
    policy_cfg.pretrained_path = policy_path
    policy_cfg.device = device
    cfg = RolloutConfig(robot=robot_cfg, policy=policy_cfg, strategy=BaseStrategyConfig(), task=task, device=device)
    return build_rollout_context(cfg, Event())


def run_loop(ctx, ticks: int, warmup: int, use_policy: bool, desc: str) -> dict[str, list[float]]:
    """LeRobot's base-strategy tick, timed by part. Without the policy, a constant action is sent."""
    from lerobot.rollout.strategies.core import send_next_action
    from lerobot.utils.action_interpolator import ActionInterpolator

    times: dict[str, list[float]] = {"observe": [], "policy": [], "send": [], "tick": []}
    engine, robot = ctx.policy.inference, ctx.hardware.robot_wrapper
    current = {"policy": 0.0, "send": 0.0}
    get_action, send_action = engine.get_action, robot.send_action

    def timed_get_action(obs_frame):
        t = time.perf_counter()
        out = get_action(obs_frame)
        current["policy"] = (time.perf_counter() - t) * 1e3
        return out

    def timed_send_action(action):
        t = time.perf_counter()
        out = send_action(action)
        current["send"] = (time.perf_counter() - t) * 1e3
        return out

    engine.get_action, robot.send_action = timed_get_action, timed_send_action
    engine.reset()
    interpolator = ActionInterpolator(multiplier=1)
    constant = {k: 0.0 for k in ctx.data.ordered_action_keys}
    constant[ctx.data.ordered_action_keys[-1]] = 1.0
    try:
        for i in tqdm(range(warmup + ticks), desc=desc, leave=False, mininterval=2.0):
            t0 = time.perf_counter()
            obs = robot.get_observation()
            obs_processed = ctx.processors.robot_observation_processor(obs)
            t1 = time.perf_counter()
            if use_policy:
                send_next_action(obs_processed, obs, ctx, interpolator)
            else:
                current["policy"] = 0.0
                robot.send_action(ctx.processors.robot_action_processor((dict(constant), obs)))
            t2 = time.perf_counter()
            if i >= warmup:
                times["observe"].append((t1 - t0) * 1e3)
                times["policy"].append(current["policy"])
                times["send"].append(current["send"])
                times["tick"].append((t2 - t0) * 1e3)
    finally:
        engine.get_action, robot.send_action = get_action, send_action
    return times


def time_ee_pipeline(n: int = 1000) -> list[float]:
    """The real arm's robot-side pipeline alone (spil_franka_ee on the fake client, n relative actions)."""
    from lerobot_spil.robots import FrankaEEConfig
    from lerobot_spil.robots.franka_ee import FrankaEE

    with tempfile.TemporaryDirectory() as tmp:
        robot = FrankaEE(
            FrankaEEConfig(
                client_factory="lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient",
                calibration_dir=Path(tmp),
            )
        )
        robot.connect()
        rng, times = np.random.default_rng(0), []
        for _ in range(n):
            a = dict(zip(robot.action_features, np.clip(rng.normal(0, 0.3, 7), -1, 1).tolist(), strict=True))
            t = time.perf_counter()
            robot.send_action(a)
            times.append((time.perf_counter() - t) * 1e3)
        robot.disconnect()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy-path", help="a SPIL checkpoint; default: build one with random weights")
    parser.add_argument("--size", choices=("paper", "tiny"), default="paper", help="size of the built checkpoint")
    parser.add_argument("--control", choices=("rel", "ee_pipeline"), default="rel", help="calvin_sim --robot.control")
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument(
        "--warmup", type=int, default=10, help="untimed first ticks (sentence model load, first skills)"
    )
    parser.add_argument("--task", default="open the drawer")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu", help="policy device (cpu, cuda)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    import lerobot_spil  # noqa: F401  (registers calvin_sim and spil, as lerobot-rollout's plugin import does)
    from lerobot_spil.robots import CalvinSimRobotConfig

    tmp = tempfile.TemporaryDirectory()
    policy_path = args.policy_path
    if policy_path is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from _deploy_helpers import build_tiny_spil_checkpoint

        policy_path = str(build_tiny_spil_checkpoint(Path(tmp.name), paper_size=args.size == "paper"))
    robot_cfg = CalvinSimRobotConfig(
        initial_state="eval", control=args.control, calibration_dir=Path(tmp.name) / "calib"
    )

    ctx = build_context(policy_path, robot_cfg, args.task, args.device)
    n_params = sum(p.numel() for p in ctx.policy.policy.parameters())
    try:
        base = run_loop(ctx, args.ticks, args.warmup, use_policy=False, desc="baseline (no policy)")
        full = run_loop(ctx, args.ticks, args.warmup, use_policy=True, desc="policy loop")
    finally:
        ctx.hardware.robot_wrapper.inner.disconnect()
        tmp.cleanup()

    which = policy_path if args.policy_path else f"{args.size}-size SPIL, random weights"
    allocator = os.environ.get("LD_PRELOAD") or "glibc (no LD_PRELOAD)"
    print(f"\ncalvin_sim control loop, {args.ticks} ticks after {args.warmup} warm-up, control={args.control}")
    print(f"policy: {which} ({n_params / 1e6:.2f} M params)")
    print(f"device {args.device}, torch threads {args.threads}, load average {os.getloadavg()[0]:.1f}")
    print(f"allocator: {allocator}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    print("baseline (observe + send, constant action, no policy)")
    for part in ("observe", "send", "tick"):
        print(f"  {part:8s}{stats(base[part])}")
    print("with the policy")
    for part in ("observe", "policy", "send", "tick"):
        print(f"  {part:8s}{stats(full[part])}")
    horizon = getattr(ctx.policy.policy.config, "skill_horizon", None)
    if horizon:  # SPIL decodes one skill of N_h actions on the first of every N_h ticks (warm-up is a multiple)
        idx = np.arange(len(full["policy"])) + args.warmup
        policy_ms = np.asarray(full["policy"])
        print(f"  policy, new-skill ticks (1 in {horizon}): {stats(policy_ms[idx % horizon == 0].tolist())}")
        print(f"  policy, queued ticks:              {stats(policy_ms[idx % horizon != 0].tolist())}")
    print(f"robot-side EE pipeline alone (spil_franka_ee on the fake client): {stats(time_ee_pipeline())}")
    tick, base_tick = np.mean(full["tick"]), np.mean(base["tick"])
    over = float(np.mean(np.asarray(full["tick"]) > BUDGET_MS))
    p95 = np.percentile(full["tick"], 95)
    print(
        f"\nbudget {BUDGET_MS:.1f} ms (30 Hz): mean tick / budget = {tick / BUDGET_MS:.2f}, "
        f"p95 tick / budget = {p95 / BUDGET_MS:.2f}, ticks over budget: {over:.0%}"
    )
    share = np.mean(full["policy"]) / tick
    print(f"mean tick / baseline tick = {tick / base_tick:.2f} (policy share of the tick: {share:.0%})")


if __name__ == "__main__":
    main()
