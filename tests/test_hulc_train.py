"""HULC through LeRobot's own commands (slow): lerobot-train on a no-camera dataset (state setting), the
checkpoint loaded with its processors acting on a raw observation; lerobot-train + lerobot-eval on CALVIN with
cameras."""

import json
import re
import subprocess

import pytest
import torch
import yaml
from safetensors.torch import load_file

from _state_helpers import make_state_dataset, state_observation
from _synthetic import make_synthetic_play_dataset
from lerobot_spil.datasets.schema import ENV_STATE, STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.spil.encoders import STATE_OBS_NORMALISED
from test_spil_train import BIN, _env, _run

STATIC, GRIPPER = 64, 36  # the smallest camera sizes the encoders take; the env renders at the same sizes

TINY_HULC = {  # the test-sized network of test_hulc.tiny_hulc_config, as a preset file
    "type": "hulc", "device": "cpu", "push_to_hub": False, "max_window_size": 10, "min_window_size": 6,
    "visual_features": 8, "state_obs_hidden_dim": 32, "state_obs_features": 16, "goal_hidden_dim": 32,
    "latent_goal_dim": 8, "plan_transformer_heads": 2, "plan_transformer_layers": 1,
    "plan_transformer_feedforward": 32, "plan_sequence_features": 32, "plan_proposal_hidden_dim": 32,
    "plan_proposal_layers": 2, "plan_categoricals": 4, "plan_classes": 4, "clip_projection_dim": 8,
    "decoder_hidden_dim": 32, "n_mixtures": 3, "static_shift_pad": 2, "gripper_shift_pad": 1,
    "play_batch_size": 4, "language_batch_size": 4,
}  # fmt: skip


def _preset(folder, **policy) -> str:
    preset = {"policy": {**TINY_HULC, **policy}, "batch_size": 8, "num_workers": 0, "log_freq": 1,
              "env_eval_freq": 0, "seed": 3, "wandb": {"enable": False}}  # fmt: skip
    path = folder / "tiny_hulc.yaml"
    path.write_text(yaml.safe_dump(preset))
    return str(path)


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    """lerobot-train --policy.type=hulc on a dataset without cameras: (checkpoint, dataset root, logged losses)."""
    tmp = tmp_path_factory.mktemp("hulc_state")
    make_state_dataset(tmp / "data", num_episodes=4, episode_len=40)
    result = _run([
        str(BIN / "lerobot-train"), f"--config_path={_preset(tmp, optimizer_lr=1e-3)}",
        "--dataset.repo_id=local/state_synthetic", f"--dataset.root={tmp / 'data'}",
        f"--output_dir={tmp / 'out'}", "--steps=40", "--save_freq=40",
    ], tmp)  # fmt: skip
    losses = [float(x) for x in re.findall(r"\bloss:([0-9.]+)", result.stdout + result.stderr)]
    return tmp / "out" / "checkpoints" / "last" / "pretrained_model", tmp / "data", losses


@pytest.fixture(scope="module")
def image_checkpoint(tmp_path_factory):
    """lerobot-train --policy.type=hulc for 2 steps on a synthetic dataset with small cameras."""
    tmp = tmp_path_factory.mktemp("hulc_images")
    make_synthetic_play_dataset(tmp / "data", num_episodes=2, episode_len=20, static_size=STATIC,
                                gripper_size=GRIPPER, language_fraction=0.5)  # fmt: skip
    _run([
        str(BIN / "lerobot-train"), f"--config_path={_preset(tmp, play_batch_size=1, language_batch_size=1)}",
        "--batch_size=2",
        "--dataset.repo_id=local/spil_synthetic", f"--dataset.root={tmp / 'data'}",
        f"--output_dir={tmp / 'out'}", "--steps=2", "--save_freq=2",
    ], tmp)  # fmt: skip
    return tmp / "out" / "checkpoints" / "last" / "pretrained_model"


def _eval(checkpoint, out, *env_args: str) -> subprocess.CompletedProcess:
    """lerobot-eval of one LH-MTLC chain with 4 steps per subtask; returns the finished process."""
    cmd = [
        str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=calvin_d",
        "--env.subtask_steps=4", f"--env.static_size={STATIC}", f"--env.gripper_size={GRIPPER}",
        "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}", *env_args,
    ]  # fmt: skip
    return subprocess.run(cmd, cwd=out.parent, env=_env(), capture_output=True, text=True, timeout=600)


def _one_chain_evaluated(out) -> bool:
    info = json.loads((out / "eval_info.json").read_text())
    (task,) = info["per_task"]
    return task["task_group"] == "lh_mtlc" and len(task["metrics"]["sum_rewards"]) == 1


@pytest.mark.slow
def test_lerobot_train_hulc_on_a_no_camera_dataset_and_act_from_the_checkpoint(state_run):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_spil.policies.hulc.modeling_hulc import HULCPolicy

    model, data, losses = state_run
    assert len(losses) >= 30 and sum(losses[-10:]) < 0.8 * sum(losses[:10]), losses
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "hulc" and set(config["input_features"]) == {STATE, ENV_STATE}
    weights = load_file(model / "model.safetensors")
    stats = json.loads((data / "meta" / "stats.json").read_text())
    mean = torch.tensor(stats[STATE]["mean"] + stats[ENV_STATE]["mean"])
    torch.testing.assert_close(weights["model.state_obs_encoder.mean"], mean[STATE_OBS_NORMALISED])

    # As lerobot-eval loads it: the policy, then its saved processors on a raw observation.
    policy = HULCPolicy.from_pretrained(model)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model))
    raw = state_observation(batch=2)
    del raw[OBS_LANGUAGE_EMBEDDING]  # the preprocessor's language step writes it
    with torch.inference_mode():
        actions = torch.stack([post(policy.select_action(pre(dict(raw)))) for _ in range(3)])
    assert actions.shape == (3, 2, 7) and actions[..., :6].abs().max() <= 1.0
    assert set(actions[..., 6].unique().tolist()) <= {-1.0, 1.0}


@pytest.mark.slow
def test_lerobot_eval_hulc_in_each_setting_and_refusing_the_other(state_run, image_checkpoint, tmp_path):
    """lerobot-eval runs a state checkpoint on --env.obs_type=state and an image checkpoint on the cameras; each
    on the other setting stops at the rollout's first step with an error naming the input and the option."""
    state_checkpoint = state_run[0]
    assert _eval(state_checkpoint, tmp_path / "state", "--env.obs_type=state").returncode == 0
    assert _one_chain_evaluated(tmp_path / "state")
    assert _eval(image_checkpoint, tmp_path / "images").returncode == 0
    assert _one_chain_evaluated(tmp_path / "images")

    wrong = _eval(image_checkpoint, tmp_path / "image_on_state", "--env.obs_type=state")
    assert wrong.returncode != 0 and not (tmp_path / "image_on_state" / "eval_info.json").exists()
    assert (
        "the input has no 'observation.images.static'" in wrong.stderr
        and "--env.obs_type=pixels_agent_pos" in wrong.stderr
    )
    wrong = _eval(state_checkpoint, tmp_path / "state_on_images")
    assert wrong.returncode != 0 and not (tmp_path / "state_on_images" / "eval_info.json").exists()
    assert "carries camera images" in wrong.stderr and "--env.obs_type=state" in wrong.stderr
