"""How much does a trained policy's action decoder lose when it acts on the plan it gets at inference?

In training, HULC's decoder (and SPIL's skill selector) is conditioned on the plan of *plan recognition*, which
has seen the whole window, the task's completion included; at inference it gets the plan of *plan proposal*, from
the first frame and the goal only. The plan KL pulls the two together; where it has not, the decoder meets plans
it was not trained on. This script measures that gap on a dataset's language windows (each language episode's
first window, as a rollout begins), with the policy in evaluation mode:

- ``recognition``: the loss the policy was trained to lower (the plan recognition's mode);
- ``proposal``: the same windows with the plan inference acts on (plan proposal; sampled or its mode as
  ``--plan-sampling`` says);
- ``zero``: an all-zero plan (what the decoder does with no plan at all).

    python examples/plan_gap_diagnostic.py --policy-path outputs/hulc/checkpoints/last/pretrained_model \
        --dataset-root data/calvin_d [--repo-id local/calvin_d] [--episodes 256] [--plan-sampling mode]

Prints one row per plan source: the action loss (hulc: the logistic mixture's pose NLL + gripper CE; spil: the
Huber + gripper loss of its skills) averaged over the windows, and the plan KL.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import lerobot_spil  # noqa: F401  (registers the policies and env types)
from lerobot_spil.datasets import schema
from lerobot_spil.policies.hulc_encoder import PLAN_SOURCES


def load_policy(path: str, plan_sampling: str | None):
    """The policy (evaluation mode, CPU) and its preprocessor, as lerobot-eval loads them."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu"
    if plan_sampling is not None:
        cfg.plan_sampling = plan_sampling
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    pre, _ = make_pre_post_processors(cfg, pretrained_path=path)
    return policy.eval(), pre


def language_windows(root: Path, repo_id: str, policy, episodes: int, seed: int):
    """The dataset with the policy's window (delta timestamps, as lerobot-train reads it) and the first frame of
    ``episodes`` language episodes drawn at random."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    records = schema.load_language_records(root)
    if not records:
        raise SystemExit(f"{root}: no language episodes ({schema.LANGUAGE_RECORDS_FILE}); nothing to measure")
    chosen = np.random.default_rng(seed).permutation(len(records))[:episodes]
    starts = [int(dataset.meta.episodes["dataset_from_index"][records[i].episode_index]) for i in chosen]
    return dataset, starts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy-path", required=True)
    p.add_argument("--dataset-root", required=True, type=Path)
    p.add_argument("--repo-id", default="local/dataset", help="the dataset's repo id (read from the local root)")
    p.add_argument("--episodes", type=int, default=256, help="language episodes (one window each)")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--plan-sampling", choices=("sample", "mode"), default=None, help="default: the checkpoint's")
    p.add_argument("--seed", type=int, default=0, help="which episodes, and the plan samples")
    args = p.parse_args()
    torch.set_num_threads(1)

    policy, pre = load_policy(args.policy_path, args.plan_sampling)
    dataset, starts = language_windows(args.dataset_root, args.repo_id, policy, args.episodes, args.seed)
    sums = {source: {} for source in PLAN_SOURCES}
    torch.manual_seed(args.seed)
    for i in tqdm(range(0, len(starts), args.batch), desc="batches", unit="batch"):
        items = [dataset[s] for s in starts[i : i + args.batch]]
        batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)}
        batch["task"] = [it["task"] for it in items]
        batch = pre(batch)
        for source in PLAN_SOURCES:
            with torch.no_grad():
                _, logs = policy.model.compute_loss(batch, plan_source=source)
            for key in ("action_loss", "plan_kl"):
                sums[source][key] = sums[source].get(key, 0.0) + logs[key] * len(items)
    n = len(starts)
    sampling = policy.config.plan_sampling
    print(f"{policy.config.type}, {n} language windows, plan proposal: {sampling}")
    print("| plan the decoder gets | action loss | plan KL |\n|---|---|---|")
    rows = {source: {k: v / n for k, v in sums[source].items()} for source in PLAN_SOURCES}
    for source, row in rows.items():
        print(f"| {source} | {row['action_loss']:.3f} | {row['plan_kl']:.3f} |")
    print(json.dumps({"windows": n, "plan_sampling": sampling, **{s: r["action_loss"] for s, r in rows.items()}}))


if __name__ == "__main__":
    main()
