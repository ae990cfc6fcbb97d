"""HULC through LeRobot's own commands (slow): lerobot-train on a no-camera dataset (state setting), the
checkpoint loaded with its processors acting on a raw observation; lerobot-train + lerobot-eval on CALVIN with
cameras."""

import json
import re

import pytest
import torch
import yaml
from safetensors.torch import load_file

from lerobot_spil.datasets.schema import ENV_STATE, STATE
from lerobot_spil.datasets.synthetic import make_synthetic_play_dataset
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.spil.encoders import STATE_OBS_NORMALISED

from _state_helpers import make_state_dataset, state_observation
from test_spil_train import BIN, _run

TINY_HULC = {  # the test-sized network of test_hulc.tiny_hulc_config, as a preset file
    "type": "hulc", "device": "cpu", "push_to_hub": False, "max_window_size": 10, "min_window_size": 6,
    "visual_features": 8, "state_obs_hidden_dim": 32, "state_obs_features": 16, "goal_hidden_dim": 32,
    "latent_goal_dim": 8, "plan_transformer_heads": 2, "plan_transformer_layers": 1,
    "plan_transformer_feedforward": 32, "plan_sequence_features": 32, "plan_proposal_hidden_dim": 32,
    "plan_proposal_layers": 2, "plan_categoricals": 4, "plan_classes": 4, "clip_projection_dim": 8,
    "decoder_hidden_dim": 32, "n_mixtures": 3, "static_shift_pad": 2, "gripper_shift_pad": 1,
}  # fmt: skip


def _preset(folder, **policy) -> str:
    preset = {"policy": {**TINY_HULC, **policy}, "batch_size": 8, "num_workers": 0, "log_freq": 1,
              "env_eval_freq": 0, "seed": 3, "wandb": {"enable": False}}  # fmt: skip
    path = folder / "tiny_hulc.yaml"
    path.write_text(yaml.safe_dump(preset))
    return str(path)


@pytest.mark.slow
def test_lerobot_train_hulc_on_a_no_camera_dataset_and_act_from_the_checkpoint(tmp_path):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_spil.policies.hulc.modeling_hulc import HULCPolicy

    make_state_dataset(tmp_path / "data", num_episodes=4, episode_len=40)
    result = _run([
        str(BIN / "lerobot-train"), f"--config_path={_preset(tmp_path, optimizer_lr=1e-3)}",
        "--dataset.repo_id=local/state_synthetic", f"--dataset.root={tmp_path / 'data'}",
        f"--output_dir={tmp_path / 'out'}", "--steps=40", "--save_freq=40",
    ], tmp_path)  # fmt: skip
    losses = [float(x) for x in re.findall(r"\bloss:([0-9.]+)", result.stdout + result.stderr)]
    assert len(losses) >= 30 and sum(losses[-10:]) < 0.8 * sum(losses[:10]), losses
    model = tmp_path / "out" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "hulc" and set(config["input_features"]) == {STATE, ENV_STATE}
    weights = load_file(model / "model.safetensors")
    stats = json.loads((tmp_path / "data" / "meta" / "stats.json").read_text())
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
def test_lerobot_train_and_lerobot_eval_hulc_with_cameras(tmp_path):
    static, gripper = 64, 36  # the smallest sizes the encoders take; the env renders at the same sizes
    make_synthetic_play_dataset(tmp_path / "data", num_episodes=2, episode_len=20, static_size=static,
                                gripper_size=gripper, language_fraction=0.5)  # fmt: skip
    _run([
        str(BIN / "lerobot-train"), f"--config_path={_preset(tmp_path)}", "--batch_size=2",
        "--dataset.repo_id=local/spil_synthetic", f"--dataset.root={tmp_path / 'data'}",
        f"--output_dir={tmp_path / 'out'}", "--steps=2", "--save_freq=2",
    ], tmp_path)  # fmt: skip
    model = tmp_path / "out" / "checkpoints" / "last" / "pretrained_model"
    _run([
        str(BIN / "lerobot-eval"), f"--policy.path={model}", "--policy.device=cpu", "--env.type=calvin_d",
        "--env.subtask_steps=4", f"--env.static_size={static}", f"--env.gripper_size={gripper}",
        "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}",
    ], tmp_path)  # fmt: skip
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    (task,) = info["per_task"]
    assert task["task_group"] == "lh_mtlc" and len(task["metrics"]["sum_rewards"]) == 1
