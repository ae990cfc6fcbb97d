"""End to end: the real `lerobot-train --policy.type=spil_skill_prior` on a synthetic LeRobotDataset.

Checks what stage 1 must show: on held-out episodes, (a) the reloaded prior reconstructs action
windows far better than the zero-action baseline, and (b) the latent space has the three base-skill clusters
of the paper's Figure 3 — windows of each base skill encode closer to their own locator mean than to the others.
"""

import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from _synthetic import load_synthetic_segments, make_synthetic_play_dataset
from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy
from lerobot_spil.policies.skill_prior.windows import dataset_windows
from lerobot_spil.skills import BASE_SKILLS

REPO_ID = "local/spil_synthetic_prior"
NUM_EPISODES, HELD_OUT, EPISODE_LEN, SEGMENT_LEN = 10, 2, 60, 15
STEPS = 400
TRAIN_FLAGS = [
    "--policy.device=cpu", "--wandb.enable=false", f"--steps={STEPS}", "--batch_size=16", "--num_workers=0",
    f"--save_freq={STEPS}", "--log_freq=100", "--seed=0",
    # GRUs (faster to train than the code's ReLU RNNs), a larger LR and small locator MLPs so that a few hundred
    # CPU steps suffice. β2 is raised from the paper's 1e-5 (tuned for ~100 epochs of CALVIN) so that the
    # base-skill regulariser of eq. 2 shapes the latent space within those few hundred steps.
    "--policy.rnn_type=gru", "--policy.encoder_hidden_dim=128", "--policy.decoder_hidden_dim=128",
    "--policy.locator_hidden_dim=32", "--policy.optimizer_lr=3e-3", "--policy.beta_2=3e-3",
]  # fmt: skip


def lerobot_train_command(root: Path, output_dir: Path) -> list[str]:
    train_episodes = list(range(NUM_EPISODES - HELD_OUT))
    exe = shutil.which("lerobot-train") or str(Path(sys.executable).parent / "lerobot-train")
    return [
        exe, "--policy.type=spil_skill_prior", f"--dataset.repo_id={REPO_ID}", f"--dataset.root={root}",
        f"--dataset.episodes={train_episodes}".replace(" ", ""), f"--output_dir={output_dir}", *TRAIN_FLAGS,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def trained_prior(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("skill_prior_train")
    root, output_dir = tmp / "dataset", tmp / "train"
    # Motions along +axes: each base skill has its own mean action (with ± axes all three would share one).
    make_synthetic_play_dataset(
        root, REPO_ID, num_episodes=NUM_EPISODES, episode_len=EPISODE_LEN, segment_len=SEGMENT_LEN,
        directions="positive_axes", seed=3,
    )  # fmt: skip
    # One thread: the networks are tiny and the run is data-loading bound; a second thread only spins.
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    start, cpu_start = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(lerobot_train_command(root, output_dir), env=env, capture_output=True, text=True, timeout=900)
    wall, cpu_end = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu_end.ru_utime - cpu_start.ru_utime) + (cpu_end.ru_stime - cpu_start.ru_stime)
    assert proc.returncode == 0, f"lerobot-train failed ({proc.returncode}):\n{proc.stderr[-4000:]}"
    checkpoint = output_dir / "checkpoints" / "last" / "pretrained_model"
    policy = SkillPriorPolicy.from_pretrained(checkpoint)
    print(f"lerobot-train wall time: {wall:.1f} s, CPU time: {cpu:.1f} s")
    return policy, root, checkpoint, proc.stdout + proc.stderr


@pytest.mark.slow
def test_checkpoint_is_a_normal_lerobot_checkpoint(trained_prior):
    policy, _, checkpoint, logs = trained_prior
    for name in ("config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json"):
        assert (checkpoint / name).is_file(), name
    assert policy.config.action_frame == "tcp" and policy.config.skill_horizon == 5
    assert list(policy.config.input_features) == ["observation.state"]  # images never loaded by the prior
    for key in ("reconstruction_loss", "kl_loss", "skill_kl_loss", "label_share_grasp"):
        assert f"{key}:" in logs, f"training log lacks {key}"


@pytest.mark.slow
def test_reconstruction_beats_zero_action_baseline_on_held_out_windows(trained_prior):
    policy, root, _, _ = trained_prior
    dataset = LeRobotDataset(REPO_ID, root=root)
    held_out = list(range(NUM_EPISODES - HELD_OUT, NUM_EPISODES))
    batch = dataset_windows(dataset, policy.config.skill_horizon, episodes=held_out)
    reconstruction = policy.predict_action_chunk(batch)
    mse = torch.mean((reconstruction - batch["action"]) ** 2).item()
    baseline = torch.mean(batch["action"] ** 2).item()  # the zero-action prediction
    print(f"held-out reconstruction MSE {mse:.4f} vs zero-action baseline {baseline:.4f} ({mse / baseline:.3f}x)")
    assert mse < baseline / 3


@pytest.mark.slow
def test_base_skill_windows_encode_next_to_their_locator_mean(trained_prior):
    policy, root, _, _ = trained_prior
    dataset = LeRobotDataset(REPO_ID, root=root)
    horizon = policy.config.skill_horizon
    plans = {p["episode_index"]: p for p in load_synthetic_segments(root)}
    held_out = list(range(NUM_EPISODES - HELD_OUT, NUM_EPISODES))
    # Windows inside one segment are pure skills; their ground truth comes from the generator's plan.
    batch = dataset_windows(dataset, horizon, episodes=held_out)
    offset = batch["index"] - batch["episode_index"] * EPISODE_LEN
    inside = (offset % SEGMENT_LEN) <= SEGMENT_LEN - horizon
    skill = [
        BASE_SKILLS.index(plans[int(e)]["skills"][int(f) // SEGMENT_LEN])
        for e, f in zip(batch["episode_index"], offset, strict=True)
    ]
    truth = torch.as_tensor(skill)
    # A window inside a grasp segment between the close and the reopen shows no skill at all: leave it out.
    a = batch["action"]
    idle = (a[..., :6].abs().sum((-1, -2)) == 0) & ((a[:, 1:, 6] - a[:, :-1, 6]).abs().sum(-1) == 0)
    keep = inside & ~idle
    batch = {k: v[keep] for k, v in batch.items()}
    truth = truth[keep]
    with torch.no_grad():
        mu, _, labels = policy.encode(batch)
        locator_mu, _ = policy.model.locator()
    assert torch.equal(labels.argmax(-1), truth)  # eq. 1 agrees with the generator's plan
    dist = torch.cdist(mu, locator_mu)  # (N, 3)
    report = []
    for k, skill in enumerate(BASE_SKILLS):
        own = dist[truth == k]
        assert len(own) > 0, f"no held-out {skill} window"
        mean_dist = own.mean(0)
        report.append(f"{skill}: " + ", ".join(f"{BASE_SKILLS[j]} {mean_dist[j]:.2f}" for j in range(3)))
        others = [j for j in range(3) if j != k]
        assert mean_dist[k] < mean_dist[others].min(), f"{skill} windows are not closest to their own locator mean"
    accuracy = (dist.argmin(-1) == truth).float().mean().item()
    print("mean distance to locator means:", "; ".join(report), f"; nearest-locator accuracy {accuracy:.2f}")
    assert accuracy > 0.8
