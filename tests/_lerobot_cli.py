"""Running LeRobot's real console commands from tests."""

import os
import shutil
import subprocess
import sys
from pathlib import Path


def lerobot_command(name: str) -> str:
    """Path of a LeRobot console script (``lerobot-train``…) in this environment."""
    return shutil.which(name) or str(Path(sys.executable).parent / name)


def train_tiny_skill_prior(repo_id: str, root: Path, out: Path, steps: int) -> subprocess.CompletedProcess:
    """The real ``lerobot-train --policy.type=spil_skill_prior`` for ``steps`` steps on a small model; asserts that
    it exits 0 and leaves a checkpoint, and returns the finished process (its logs are in stdout/stderr)."""
    cmd = [
        lerobot_command("lerobot-train"),
        "--policy.type=spil_skill_prior",
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}",
        f"--output_dir={out}",
        "--policy.device=cpu",
        "--wandb.enable=false",
        f"--steps={steps}",
        "--batch_size=4",
        "--num_workers=0",
        f"--save_freq={steps}",
        "--log_freq=1",
        "--policy.encoder_hidden_dim=32",
        "--policy.decoder_hidden_dim=32",
        "--policy.locator_hidden_dim=16",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "2"}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    return proc
