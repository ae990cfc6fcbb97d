"""SPIL with LeRobot's own commands (slow): lerobot-train + exact --resume, accelerate DDP on play-only
batches; and (fast) overfitting a few windows through a trained stage-1 prior."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from safetensors.torch import load_file

from _spil_helpers import one_thread, overfit, save_prior, skill_windows, tiny_spil_config, window_batch  # noqa: F401
from _synthetic import make_synthetic_play_dataset

BIN = Path(sys.executable).parent
TINY_POLICY = {  # the test-sized network of _spil_helpers.tiny_spil_config, as a preset file
    "type": "spil", "device": "cpu", "push_to_hub": False, "max_window_size": 10, "min_window_size": 6,
    "visual_features": 8, "goal_hidden_dim": 32, "latent_goal_dim": 8, "plan_transformer_heads": 2,
    "plan_transformer_layers": 1, "plan_transformer_feedforward": 32, "plan_sequence_features": 32,
    "plan_proposal_hidden_dim": 32, "plan_proposal_layers": 2, "plan_categoricals": 4, "plan_classes": 4,
    "clip_projection_dim": 8, "skill_selector_hidden_dim": 32, "base_skill_selector_hidden_dim": 16,
    "language_encoder_hidden_dim": 32, "language_encoder_dim": 8, "play_batch_size": 1, "language_batch_size": 1,
}  # fmt: skip


def _env() -> dict:
    env = dict(
        os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", OMP_NUM_THREADS="1", TOKENIZERS_PARALLELISM="false"
    )
    env["PATH"] = f"{BIN}:{env.get('PATH', '')}"
    return env


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{' '.join(cmd)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    return result


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    root = tmp_path_factory.mktemp("spil_train")
    make_synthetic_play_dataset(
        root / "data", num_episodes=4, episode_len=40, static_size=36, gripper_size=36, language_fraction=0.5
    )
    save_prior(root / "prior")
    preset = {"policy": TINY_POLICY, "batch_size": 2, "num_workers": 0, "log_freq": 1, "env_eval_freq": 0,
              "seed": 7, "wandb": {"enable": False}}  # fmt: skip
    (root / "tiny.yaml").write_text(yaml.safe_dump(preset))
    return root


def _train_args(root: Path, out: str, steps: int, data: str = "data") -> list[str]:
    return [
        f"--config_path={root / 'tiny.yaml'}", f"--policy.skill_prior_path={root / 'prior'}",
        "--dataset.repo_id=local/spil_synthetic", f"--dataset.root={root / data}",
        f"--output_dir={root / out}", f"--steps={steps}", "--save_freq=2",
    ]  # fmt: skip


@pytest.mark.slow
def test_lerobot_train_and_exact_resume(workdir):
    """4 uninterrupted steps == 2 steps, then --resume=true for 2 more (same weights, bit for bit)."""
    _run([str(BIN / "lerobot-train"), *_train_args(workdir, "full", 4)], workdir)
    ckpt = workdir / "full" / "checkpoints"
    model = ckpt / "000004" / "pretrained_model"
    assert {"config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json"} <= {
        p.name for p in model.iterdir()
    }
    assert any("spil_language_embedding" in p.name for p in model.iterdir())

    # An interrupted run: the same output dir as it was after step 2.
    shutil.copytree(workdir / "full", workdir / "cut", symlinks=True)
    shutil.rmtree(workdir / "cut" / "checkpoints" / "000004")
    (workdir / "cut" / "checkpoints" / "last").unlink()
    (workdir / "cut" / "checkpoints" / "last").symlink_to("000002")
    shutil.rmtree(workdir / "prior")  # resuming must not need the stage-1 folder: the checkpoint holds f_θ, f_κ
    config = workdir / "cut" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    try:
        cmd = [f"--config_path={config}", "--resume=true", "--steps=4", f"--output_dir={workdir / 'cut'}"]
        _run([str(BIN / "lerobot-train"), *cmd], workdir)
    finally:
        save_prior(workdir / "prior")
    full = load_file(model / "model.safetensors")
    resumed = load_file(workdir / "cut" / "checkpoints" / "000004" / "pretrained_model" / "model.safetensors")
    assert full.keys() == resumed.keys()
    assert all(torch.equal(full[k], resumed[k]) for k in full)
    first = load_file(ckpt / "000002" / "pretrained_model" / "model.safetensors")
    assert any(not torch.equal(first[k], full[k]) for k in full)  # training did change the weights


@pytest.mark.slow
def test_accelerate_ddp_on_play_only_batches(workdir):
    """Two CPU processes under DDP (gloo) on a dataset without a single language window.

    ``accelerate launch --cpu --num_processes 2`` starts one process in accelerate 1.x unless mpirun is set up
    (``--mpirun_hostfile``); ``--multi_gpu`` on a machine without GPUs runs torchrun, and lerobot-train's
    Accelerator(cpu=True) (``--policy.device=cpu``) makes it DDP over gloo: the path that scales to GPUs."""
    make_synthetic_play_dataset(workdir / "play", num_episodes=3, episode_len=40, static_size=36, gripper_size=36)
    cmd = [
        str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
        "--mixed_precision", "no", "--dynamo_backend", "no", "-m", "lerobot.scripts.lerobot_train",
        *_train_args(workdir, "ddp", 2, data="play"), "--policy.play_batch_size=2", "--policy.language_batch_size=0",
    ]  # fmt: skip
    result = _run(cmd, workdir)
    log = result.stdout + result.stderr
    assert "Effective batch size: 2 x 2 = 4" in log
    # DDP's reducer checked the graph: every trainable parameter took part although no batch had language.
    assert "did not find any unused parameters" in log
    assert (workdir / "ddp" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


@pytest.mark.slow  # fits a prior and trains SPIL three times for 150 steps (~40 s)
def test_overfitting_a_few_windows_cuts_the_action_loss_by_90_percent(tmp_path):
    """Stage 1 then stage 2 on the same six play+language windows: SPIL's action loss (eval mode: no
    truncation, no shifts, the plan's mode) falls by at least 90% through the frozen generator.

    Median over three initialisations: the eval-mode loss takes the plan proposal's mode, and a rare run whose
    mode has not settled on the recognised plan yet keeps a few times the others' loss (seen: 0.28 of the start
    against 0.03–0.04; which run it is depends on float rounding, e.g. the thread count)."""
    from lerobot_spil.policies.spil.modeling_spil import SPILPolicy

    batch = window_batch(3, 3, seed=5, observable=True)
    prior = save_prior(tmp_path / "prior", train_steps=300, windows=skill_windows(batch))
    ratios = []
    for seed in range(3):
        torch.manual_seed(seed)
        policy = SPILPolicy(tiny_spil_config(prior, min_window_size=10, plan_transformer_dropout=0.0))
        start, end = overfit(policy, batch, steps=150)
        ratios.append(end / start)
    assert float(np.median(ratios)) <= 0.1, f"action loss after / before, per seed: {np.round(ratios, 3).tolist()}"


@pytest.mark.slow
def test_lerobot_train_with_bf16_autocast(workdir):
    """--policy.use_amp=true on CPU: lerobot-train's Accelerator runs the forward in bf16 autocast; the weights
    stay float32 and keep learning."""
    result = _run([str(BIN / "lerobot-train"), *_train_args(workdir, "amp", 4), "--policy.use_amp=true"], workdir)
    assert "use_amp': True" in result.stdout + result.stderr
    ckpt = workdir / "amp" / "checkpoints"
    early, late = (load_file(ckpt / s / "pretrained_model" / "model.safetensors") for s in ("000002", "000004"))
    assert {t.dtype for t in late.values() if t.is_floating_point()} == {torch.float32}
    assert any(not torch.equal(early[k], late[k]) for k in late)
