"""End to end through LeRobot's own commands: `lerobot-train` a tiny ACT on a schema dataset, then
`lerobot-eval --env.type=calvin_d` runs one LH-MTLC chain with it (short subtasks), writes eval_info.json and a
video, and `lerobot-spil-report` turns that into the Table I row."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from _stand_in import train_state_act_stand_in
from _synthetic import make_synthetic_play_dataset

STATIC, GRIPPER = 64, 32  # small cameras keep ACT and the renderer cheap; the env renders at the same sizes
SUBTASK_STEPS = 8


def _exe(name: str) -> str:
    return shutil.which(name) or str(Path(sys.executable).parent / name)


def _run(cmd: list[str], timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "2", "MUJOCO_GL": "egl"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def act_checkpoint(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("calvin_eval")
    root, out = tmp / "dataset", tmp / "train"
    make_synthetic_play_dataset(root, "local/calvin_eval_tiny", num_episodes=2, episode_len=20,
                                static_size=STATIC, gripper_size=GRIPPER)  # fmt: skip
    proc = _run([
        _exe("lerobot-train"), "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--dataset.repo_id=local/calvin_eval_tiny", f"--dataset.root={root}", f"--output_dir={out}",
        "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2", "--log_freq=1", "--wandb.enable=false",
        "--policy.pretrained_backbone_weights=null", "--policy.dim_model=32", "--policy.n_heads=2",
        "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
        "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.use_vae=false",
    ])  # fmt: skip
    assert proc.returncode == 0, f"lerobot-train failed:\n{proc.stderr[-4000:]}"
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file()
    return checkpoint


@pytest.mark.slow
def test_lerobot_eval_calvin_d_and_report(act_checkpoint, tmp_path):
    out = tmp_path / "eval"
    start = time.perf_counter()
    proc = _run([
        _exe("lerobot-eval"), f"--policy.path={act_checkpoint}", "--policy.device=cpu", "--env.type=calvin_d",
        f"--env.subtask_steps={SUBTASK_STEPS}", f"--env.static_size={STATIC}", f"--env.gripper_size={GRIPPER}",
        "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}",
    ])  # fmt: skip
    wall = time.perf_counter() - start
    assert proc.returncode == 0, f"lerobot-eval failed:\n{proc.stderr[-4000:]}"
    print(f"lerobot-eval wall time for 1 chain ({SUBTASK_STEPS} steps per subtask): {wall:.1f} s")

    info = json.loads((out / "eval_info.json").read_text())
    (task,) = info["per_task"]
    assert task["task_group"] == "lh_mtlc" and task["task_id"] == 0
    rewards = task["metrics"]["sum_rewards"]
    assert len(rewards) == 1 and rewards[0] in range(6)  # the chain length of that one chain
    assert info["overall"]["n_episodes"] == 1 and info["overall"]["avg_sum_reward"] == rewards[0]
    videos = list((out / "videos").rglob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000

    # The video holds at least the first subtask's steps, at the env's render size (static ×2 + text strip).
    import av

    with av.open(str(videos[0])) as container:
        stream = container.streams.video[0]
        frames = [f for f in container.decode(stream)]
    assert len(frames) >= SUBTASK_STEPS and frames[0].width == 2 * STATIC and frames[0].height > 2 * STATIC
    assert stream.average_rate == 30

    report = _run([_exe("lerobot-spil-report"), str(out), "--method", "tiny ACT"], timeout=120)
    assert report.returncode == 0, report.stderr
    pct = f"{100.0 * (rewards[0] >= 1):.1f}%"
    assert f"| tiny ACT | D → D | {pct} |" in report.stdout
    assert json.loads((out / "calvin_report.json").read_text())["avg_len_mean"] == rewards[0]


@pytest.fixture(scope="module")
def state_act_checkpoint(tmp_path_factory) -> Path:
    """A tiny ACT on robot_obs + scene_obs only (a dataset written without cameras), by the real lerobot-train."""
    checkpoint = train_state_act_stand_in(tmp_path_factory.mktemp("calvin_eval_state"), "local/calvin_eval_state", 4, 2)
    config = json.loads((checkpoint / "config.json").read_text())
    assert not any(k.startswith("observation.images") for k in config["input_features"])
    return checkpoint


@pytest.mark.slow
def test_lerobot_eval_state_observations_with_video(state_act_checkpoint, tmp_path):
    """``--env.obs_type=state``: lerobot-eval runs a state policy on robot_obs + scene_obs (batch 2, async envs)
    and still writes the videos it records, rendered on demand."""
    out = tmp_path / "eval"
    proc = _run([
        _exe("lerobot-eval"), f"--policy.path={state_act_checkpoint}", "--policy.device=cpu", "--env.type=calvin_d",
        "--env.obs_type=state", f"--env.subtask_steps={SUBTASK_STEPS}", f"--env.static_size={STATIC}",
        "--eval.n_episodes=2", "--eval.batch_size=2", "--eval.use_async_envs=true", f"--output_dir={out}",
    ])  # fmt: skip
    assert proc.returncode == 0, f"lerobot-eval failed:\n{proc.stderr[-4000:]}"
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    videos = sorted((out / "videos").rglob("*.mp4"))
    assert len(videos) == 2

    import av

    with av.open(str(videos[0])) as container:
        frames = list(container.decode(container.streams.video[0]))
    assert len(frames) >= SUBTASK_STEPS and frames[0].width == 2 * STATIC
    image = frames[len(frames) // 2].to_ndarray(format="rgb24")
    assert image[: 2 * STATIC].std() > 10  # a rendered scene, not a blank frame
