"""SPIL (stage 2) speed and memory on CPU, side by side with LeRobot's ACT (and Diffusion when installed).

Measures, each in its own subprocess (so peak memory is per configuration):
- training windows/s at 8+8 and 32+32 windows (play + language) of 32 frames, 200×200 static + 84×84 gripper
  images (forward + backward + optimizer step of the policy's own preset, random weights);
- select_action latency per action over blocks of whole replanning cycles (SPIL: a plan every 30 steps and one
  network pass per 5-action skill; 60 actions a block): the median block, and the mean of all;
- peak resident memory of the training process;
- each in float32 and in bf16 autocast (what ``--policy.use_amp=true`` makes lerobot-train and lerobot-eval do on
  CPU; on CPUs with AMX or AVX512-BF16 oneDNN runs the convolutions and matmuls in bf16).

Baselines measured in the same run on the same inputs: ACT (``pretrained_backbone_weights=None``, both
cameras, one observation frame + a 32-action chunk per window, ``n_action_steps=5`` at inference) and
Diffusion (static camera only, as it rejects cameras of different shapes; random ResNet-18 weights with group
norm; needs the ``bench`` extra, ``pip install -e '.[bench]'``).
The original SPIL model's figures on a 2-core CPU (ARCHITECTURE.md "Timing": 1.55 s/step at 8+8, 5.8 s at
32+32 with jemalloc, 2.9 ms/action, 5.3 GB at 32+32) are printed as the reference ratios; they were not
measured on this machine, so compare them with care (machine load is printed).

    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libjemalloc.so.2 python benchmarks/bench_spil.py --threads 2
    python benchmarks/bench_spil.py --precisions fp32 --policies spil --batches 8   # one quick configuration
    python benchmarks/bench_spil.py --policies spil --batches "" --threads 1   # select_action latency only
"""

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ORIGINAL = {"train_s_8": 1.55, "train_s_32": 5.8, "ms_per_action": 2.9, "peak_gb_32": 5.3}
WINDOW = 32


def _features(policy: str):
    from lerobot.configs import FeatureType, PolicyFeature

    feats = {
        "observation.images.static": PolicyFeature(FeatureType.VISUAL, (3, 200, 200)),
        "observation.images.gripper": PolicyFeature(FeatureType.VISUAL, (3, 84, 84)),
        "observation.state": PolicyFeature(FeatureType.STATE, (15,)),
    }
    if policy == "diffusion":
        del feats["observation.images.gripper"]
    return feats, {"action": PolicyFeature(FeatureType.ACTION, (7,))}


def _build(policy: str, workdir: Path):
    import torch

    inputs, outputs = _features(policy)
    if policy == "spil":
        from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
        from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy
        from lerobot_spil.policies.spil.configuration_spil import SPILConfig
        from lerobot_spil.policies.spil.modeling_spil import SPILPolicy

        prior_dir = workdir / "prior"
        if not prior_dir.exists():
            SkillPriorPolicy(
                SkillPriorConfig(
                    input_features={"observation.state": inputs["observation.state"]},
                    output_features=outputs,
                    device="cpu",
                )
            ).save_pretrained(prior_dir)
        cfg = SPILConfig(input_features=inputs, output_features=outputs, device="cpu", skill_prior_path=str(prior_dir))
        return SPILPolicy(cfg), cfg
    if policy == "act":
        from lerobot.policies.act.configuration_act import ACTConfig
        from lerobot.policies.act.modeling_act import ACTPolicy

        cfg = ACTConfig(input_features=inputs, output_features=outputs, device="cpu", pretrained_backbone_weights=None,
                        chunk_size=WINDOW, n_action_steps=5)  # fmt: skip
        return ACTPolicy(cfg), cfg
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    cfg = DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        horizon=WINDOW,
        n_action_steps=5,
        crop_shape=(184, 184),
        pretrained_backbone_weights=None,
        use_group_norm=True,
    )  # fmt: skip  (random weights, no download; group norm as without them)
    torch.manual_seed(0)
    return DiffusionPolicy(cfg), cfg


def _train_batch(policy: str, n: int) -> dict:
    """n play + n language windows in the layout lerobot-train hands each policy."""
    import torch

    from lerobot_spil.datasets.schema import NO_INSTRUCTION
    from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING

    b = 2 * n
    batch = {"action": torch.rand(b, WINDOW, 7) * 2 - 1, "action_is_pad": torch.zeros(b, WINDOW, dtype=torch.bool)}
    state = torch.zeros(b, 15)
    state[:, 3:6] = torch.tensor([3.09, -0.03, 1.55])
    if policy == "spil":
        batch["observation.images.static"] = torch.rand(b, WINDOW, 3, 200, 200)
        batch["observation.images.gripper"] = torch.rand(b, WINDOW, 3, 84, 84)
        batch["observation.state"] = state[:, None].repeat(1, WINDOW, 1)
        batch["task"] = [NO_INSTRUCTION] * n + ["open the drawer"] * n
        batch[OBS_LANGUAGE_EMBEDDING] = torch.cat([torch.zeros(n, 384), torch.randn(n, 384)])
    elif policy == "act":
        batch["observation.images.static"] = torch.rand(b, 3, 200, 200)
        batch["observation.images.gripper"] = torch.rand(b, 3, 84, 84)
        batch["observation.state"] = state
    else:  # diffusion: n_obs_steps=2 frames of the static camera
        batch["observation.images.static"] = torch.rand(b, 2, 3, 200, 200)
        batch["observation.state"] = state[:, None].repeat(1, 2, 1)
    return batch


def _observation(policy: str) -> dict:
    import torch

    from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING

    obs = {"observation.images.static": torch.rand(1, 3, 200, 200), "observation.state": torch.zeros(1, 15)}
    obs["observation.state"][:, 3:6] = torch.tensor([3.09, -0.03, 1.55])
    if policy != "diffusion":
        obs["observation.images.gripper"] = torch.rand(1, 3, 84, 84)
    if policy == "spil":
        obs["task"] = ["open the drawer"]
        obs[OBS_LANGUAGE_EMBEDDING] = torch.randn(1, 384)
    return obs


def worker(policy: str, mode: str, n: int, steps: int, threads: int, workdir: Path, precision: str) -> dict:
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model, cfg = _build(policy, workdir)

    def autocast():  # lerobot-train (Accelerator mixed_precision="bf16") and lerobot-eval with use_amp on CPU
        return torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()

    if mode == "train":
        model.train()
        optimizer = cfg.get_optimizer_preset().build(model.get_optim_params())
        batch = _train_batch(policy, n)
        times = []
        for i in range(steps + 1):  # the first step warms up allocator and kernels
            t0 = time.perf_counter()
            with autocast():
                loss, _ = model.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if i:
                times.append(time.perf_counter() - t0)
        step_s = sorted(times)[len(times) // 2]
        peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        return {"step_s": step_s, "windows_per_s": 2 * n / step_s, "peak_gb": peak_gb}
    model.eval()
    obs = _observation(policy)
    if policy == "diffusion":  # 100 denoising steps per 5-action chunk (LeRobot's default): seconds per chunk
        steps = min(steps, 10)
    # Blocks of whole replanning cycles (SPIL: 2 plans of 30 steps, 12 skills; ACT/Diffusion: 12 chunks of 5), the
    # median block reported: robust to the bursts of a shared machine, and each block still averages plans in.
    block = 60
    with torch.inference_mode(), autocast():
        for _ in range(30 if policy != "diffusion" else 5):  # warm-up: one replanning cycle (one chunk)
            model.select_action(obs)
        model.reset()
        blocks = []
        for _ in range(max(1, steps // block)):
            t0 = time.perf_counter()
            for _ in range(min(block, steps)):
                model.select_action(obs)
            blocks.append((time.perf_counter() - t0) / min(block, steps))
    per_action = sorted(blocks)[len(blocks) // 2]
    return {"ms_per_action": per_action * 1e3, "ms_per_action_mean": sum(blocks) / len(blocks) * 1e3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads per process")
    parser.add_argument("--train-steps", type=int, default=3, help="timed training steps (median reported)")
    parser.add_argument("--inference-steps", type=int, default=300, help="timed select_action calls (10 plans)")
    parser.add_argument(
        "--batches", default="8,32", help="windows per type (play = language) per step; '' times inference only"
    )
    parser.add_argument("--policies", default="spil,act,diffusion")
    parser.add_argument("--precisions", default="fp32,bf16", help="fp32 and/or bf16 (autocast, as use_amp)")
    parser.add_argument("--worker", nargs=4, metavar=("POLICY", "MODE", "N", "PRECISION"), help=argparse.SUPPRESS)
    parser.add_argument("--workdir", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        policy, mode, n, precision = args.worker
        steps = args.train_steps if mode == "train" else args.inference_steps
        print(json.dumps(worker(policy, mode, int(n), steps, args.threads, Path(args.workdir), precision)))
        return

    policies = args.policies.split(",")
    if "diffusion" in policies:
        try:
            import diffusers  # noqa: F401
        except ImportError:
            print("Diffusion: skipped, diffusers is not installed (pip install 'lerobot[diffusers-dep]')")
            policies.remove("diffusion")
    batches = [int(b) for b in args.batches.split(",") if b.strip()]
    allocator = "jemalloc" if "jemalloc" in os.environ.get("LD_PRELOAD", "") else "glibc malloc"
    print(f"threads={args.threads} allocator={allocator} load average={os.getloadavg()} cpus={os.cpu_count()}")
    precisions = [x for x in args.precisions.split(",") if x]
    if bad := set(precisions) - {"fp32", "bf16"}:
        parser.error(f"--precisions: unknown {sorted(bad)}, expected fp32 and/or bf16")
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [(p, "train", n) for p in policies for n in batches] + [(p, "infer", 1) for p in policies]
        for prec in precisions:
            for policy, mode, n in jobs:
                cmd = [sys.executable, __file__, "--worker", policy, mode, str(n), prec, "--workdir", tmp,
                       "--threads", str(args.threads), "--train-steps", str(args.train_steps),
                       "--inference-steps", str(args.inference_steps)]  # fmt: skip
                out = subprocess.run(cmd, capture_output=True, text=True)
                if out.returncode:
                    print(f"{policy} {mode} {n} {prec}: failed\n{out.stderr[-2000:]}")
                    continue
                r = results[(policy, mode, n, prec)] = json.loads(out.stdout.strip().splitlines()[-1])
                print(f"{policy:9s} {prec} {mode:5s} {n:>2}+{n:<2} {r}", flush=True)

    print("\n| policy | precision | windows | s/step | windows/s | peak GB |")
    print("|---|---|---|---|---|---|")
    for (policy, mode, n, prec), r in results.items():
        if mode == "train":
            print(
                f"| {policy} | {prec} | {n}+{n} | {r['step_s']:.2f} | {r['windows_per_s']:.1f} | {r['peak_gb']:.2f} |"
            )
    print("\n| policy | precision | select_action ms/action (median block) | mean |\n|---|---|---|---|")
    for (policy, mode, _, prec), r in results.items():
        if mode == "infer":
            print(f"| {policy} | {prec} | {r['ms_per_action']:.3f} | {r['ms_per_action_mean']:.3f} |")
    print("\nRatios (SPIL vs baseline; > 1 means SPIL is faster / leaner; the original ran in float32):")
    for prec in precisions:
        for n in batches:
            spil = results.get(("spil", "train", n, prec))
            if not spil:
                continue
            for base in policies[1:]:
                other = results.get((base, "train", n, prec))
                if other:
                    ratio = spil["windows_per_s"] / other["windows_per_s"]
                    print(f"  {prec} train {n}+{n}: SPIL windows/s ÷ {base} = {ratio:.2f}")
            ref = ORIGINAL.get(f"train_s_{n}")
            if ref:
                print(f"  {prec} train {n}+{n}: SPIL windows/s ÷ original SPIL (reference {ref} s/step) = "
                      f"{ref / spil['step_s']:.2f}  (target >= 1.5)")  # fmt: skip
        if spil := results.get(("spil", "train", 32, prec)):
            print(f"  {prec} peak memory 32+32: {spil['peak_gb']:.2f} GB vs original {ORIGINAL['peak_gb_32']} GB")
        if spil := results.get(("spil", "infer", 1, prec)):
            print(f"  {prec} inference: {spil['ms_per_action']:.3f} ms/action (target <= 1.0; original "
                  f"{ORIGINAL['ms_per_action']})")  # fmt: skip
            for base in policies[1:]:
                if other := results.get((base, "infer", 1, prec)):
                    ratio = other["ms_per_action"] / spil["ms_per_action"]
                    print(f"  {prec} inference: {base} ms/action ÷ SPIL = {ratio:.2f}")


if __name__ == "__main__":
    main()
