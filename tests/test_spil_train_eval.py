"""lerobot-train's own in-training evaluation on the CALVIN env (slow: the real console command): a tiny SPIL
trains 2 steps with ``--env.type=calvin_d --env_eval_freq=2``, evaluates LH-MTLC chains right after saving the
step-2 checkpoint, and CALVIN's average length (``avg_sum_reward``) reaches the train log and, as
``eval/avg_sum_reward``, the run's metrics (wandb, offline here)."""

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from _spil_helpers import save_prior
from _synthetic import make_synthetic_play_dataset
from test_spil_train import TINY_POLICY

BIN = Path(sys.executable).parent
STATIC, GRIPPER = 64, 36  # the dataset's camera sizes; the env renders at the same sizes
EPISODES = 2


def wandb_history(run_dir: Path) -> list[dict]:
    """The logged rows (key → value) of an offline wandb run, read from its run file."""
    from wandb.proto import wandb_internal_pb2
    from wandb.sdk.internal import datastore

    store = datastore.DataStore()
    store.open_for_scan(str(next(run_dir.glob("run-*.wandb"))))
    rows = []
    while (data := store.scan_data()) is not None:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        if record.WhichOneof("record_type") == "history":
            rows.append({i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in record.history.item})
    return rows


@pytest.mark.slow
def test_in_training_evaluation_logs_calvins_average_length(tmp_path):
    make_synthetic_play_dataset(tmp_path / "data", num_episodes=4, episode_len=40, static_size=STATIC,
                                gripper_size=GRIPPER, language_fraction=0.5)  # fmt: skip
    save_prior(tmp_path / "prior")
    preset = {"policy": TINY_POLICY, "batch_size": 2, "num_workers": 0, "log_freq": 1, "seed": 7}
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(preset))
    out = tmp_path / "out"
    cmd = [
        str(BIN / "lerobot-train"), f"--config_path={tmp_path / 'tiny.yaml'}",
        f"--policy.skill_prior_path={tmp_path / 'prior'}", "--dataset.repo_id=local/spil_synthetic",
        f"--dataset.root={tmp_path / 'data'}", f"--output_dir={out}", "--steps=2", "--save_freq=2",
        # In-training evaluation (LeRobot 0.6 calls the flag env_eval_freq): 2 LH-MTLC chains after step 2.
        "--env.type=calvin_d", "--env_eval_freq=2", f"--eval.n_episodes={EPISODES}", "--eval.batch_size=2",
        "--eval.use_async_envs=false", "--env.subtask_steps=6", f"--env.static_size={STATIC}",
        f"--env.gripper_size={GRIPPER}",
        "--wandb.enable=true", "--wandb.mode=offline", "--wandb.disable_artifact=true",
    ]  # fmt: skip
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="offline", WANDB_SILENT="true", OMP_NUM_THREADS="1",
               TOKENIZERS_PARALLELISM="false", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")  # fmt: skip
    env["PATH"] = f"{BIN}:{env.get('PATH', '')}"
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-6000:]

    # The evaluation ran once, on the policy of the checkpoint saved at the same step, and rendered both chains.
    assert log.count("Eval policy at step 2") == 1
    assert (out / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()
    videos = sorted((out / "eval" / "videos_step_000002" / "lh_mtlc_0").glob("eval_episode_*.mp4"))
    assert [v.name for v in videos] == [f"eval_episode_{i}.mp4" for i in range(EPISODES)]

    # The train log holds CALVIN's average length (avg_sum_reward: the mean number of subtasks done in a row).
    per_task = ast.literal_eval(re.search(r"Suite per_task aggregated: (\[.*\])$", log, re.M).group(1))
    overall = ast.literal_eval(re.search(r"Suite overall aggregated: (\{.*\})$", log, re.M).group(1))
    (task,) = per_task
    chain_lengths = task["metrics"]["sum_rewards"]
    assert task["task_group"] == "lh_mtlc" and len(chain_lengths) == EPISODES
    assert all(n in range(6) for n in chain_lengths)
    assert overall["n_episodes"] == EPISODES and overall["avg_sum_reward"] == sum(chain_lengths) / EPISODES

    # The run's metrics hold it as eval/avg_sum_reward at the step of the evaluation.
    (row,) = [r for r in wandb_history(out / "wandb" / "latest-run") if "eval/avg_sum_reward" in r]
    assert row["_step"] == 2 and row["eval/avg_sum_reward"] == overall["avg_sum_reward"]
    assert "eval/pc_success" in row
