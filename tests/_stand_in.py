"""Shared by the state-setting eval test and ``benchmarks/bench_eval.py``: a tiny ACT trained for one step by the
real ``lerobot-train`` on random robot_obs + scene_obs frames of the project schema (no cameras). It fails every
CALVIN subtask, which makes it a cheap, deterministic stand-in policy for timing and plumbing."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from lerobot_spil.datasets.schema import NO_INSTRUCTION, make_frame
from lerobot_spil.datasets.writer import SpilDatasetWriter


def _exe(name: str) -> str:
    return shutil.which(name) or str(Path(sys.executable).parent / name)


def train_state_act_stand_in(folder: Path, repo_id: str, chunk_size: int, threads: int = 1) -> Path:
    """Write 2 random no-camera episodes under ``folder/data``, train the ACT into ``folder/train``; its checkpoint."""
    root, out = folder / "data", folder / "train"
    rng = np.random.default_rng(0)
    with SpilDatasetWriter(repo_id, root, cameras=False, handle_signals=False) as w:
        for _ in range(2):
            w.start_play_episode("random")
            for _ in range(12):
                w.add_frame(
                    make_frame(
                        None, None, rng.normal(size=15), rng.normal(size=24), rng.uniform(-1, 1, 7),
                        rng.normal(size=7), NO_INSTRUCTION,
                    )
                )  # fmt: skip
            w.end_episode()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": str(threads)}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    cmd = [
        _exe("lerobot-train"), "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
        f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", f"--output_dir={out}", "--steps=1",
        "--batch_size=2", "--num_workers=0", "--save_freq=1", "--wandb.enable=false",
        "--policy.pretrained_backbone_weights=null", "--policy.dim_model=16", "--policy.n_heads=1",
        "--policy.dim_feedforward=16", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
        f"--policy.chunk_size={chunk_size}", f"--policy.n_action_steps={chunk_size}", "--policy.use_vae=false",
    ]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    if proc.returncode:
        raise RuntimeError(f"lerobot-train failed:\n{proc.stderr[-4000:]}")
    return out / "checkpoints" / "last" / "pretrained_model"
