"""End to end: LeRobot's own ``lerobot-rollout`` drives ``calvin_sim`` with a (tiny) SPIL checkpoint.

What must hold: the command runs, actions reach the simulator, and the ``--task`` instruction
reaches the policy. The robot's summary JSON records every action the simulator received; the test then
replays the first observation through LeRobot's own inference engine in-process, which reproduces those
actions with the same instruction and not with another one — so the instruction the policy acted on was
the one given on the command line. With ``--strategy.type=episodic`` the attempt is saved as a LeRobotDataset.
"""

import json
from threading import Event

import numpy as np
import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies import make_pre_post_processors
from lerobot.rollout import RolloutConfig, build_rollout_context, create_strategy
from lerobot.rollout.configs import BaseStrategyConfig
from lerobot.rollout.inference.sync import SyncInferenceEngine
from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features

from _deploy_helpers import build_tiny_spil_checkpoint, run_console
from lerobot_spil.policies.spil.modeling_spil import SPILPolicy
from lerobot_spil.robots import (
    CalvinSimRobot,
    CalvinSimRobotConfig,
    EESafetyConfig,
    FrankaEEConfig,
    UnsafeActionError,
)
from lerobot_spil.robots.robot_features import REL_ACTION_KEYS

INSTRUCTION = "open the drawer"
OTHER_INSTRUCTION = "push the sliding door to the left side"
ROBOT_FLAGS = [
    "--robot.type=calvin_sim",
    "--robot.initial_state=eval",
    "--robot.eval_state_index=3",
    f"--robot.task={INSTRUCTION}",
]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    # The test instructions are in the checkpoint's sentence cache (as a trained checkpoint's training
    # instructions are), so the first control tick does not wait for the sentence model to load.
    return build_tiny_spil_checkpoint(
        tmp_path_factory.mktemp("tiny_spil"), cache_sentences=(INSTRUCTION, OTHER_INSTRUCTION)
    )


def first_actions(checkpoint, task: str, n: int, tmp_path) -> np.ndarray:
    """The first ``n`` actions LeRobot's SyncInferenceEngine computes on the twin's first observation."""
    policy = SPILPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    robot = CalvinSimRobot(CalvinSimRobotConfig(initial_state="eval", eval_state_index=3, calibration_dir=tmp_path))
    robot.connect()
    try:
        features = {
            **hw_to_dataset_features(robot.observation_features, "observation"),
            **hw_to_dataset_features(robot.action_features, "action"),
        }
        engine = SyncInferenceEngine(policy, pre, post, features, REL_ACTION_KEYS, task, "cpu", robot.name)
        engine.reset()
        frame = build_dataset_frame(features, robot.get_observation(), prefix="observation")
        return torch.stack([engine.get_action(dict(frame)) for _ in range(n)]).numpy()
    finally:
        robot.disconnect()


@pytest.mark.slow
def test_lerobot_rollout_drives_calvin_sim_with_the_instruction(checkpoint, tmp_path):
    summary_path = tmp_path / "summary.json"
    proc = run_console([
        "lerobot-rollout", "--strategy.type=base", f"--policy.path={checkpoint}", *ROBOT_FLAGS,
        f"--robot.summary_path={summary_path}", f"--task={INSTRUCTION}", "--duration=6", "--play_sounds=false",
    ])  # fmt: skip
    logs = proc.stdout + proc.stderr
    assert proc.returncode == 0, logs[-4000:]
    summary = json.loads(summary_path.read_text())
    steps = summary["steps"]
    # the step count depends on the machine's load; two policy steps already exercise the whole path
    assert steps >= 2, f"only {steps} policy steps reached the simulator:\n{logs[-3000:]}"
    assert f"calvin_sim oracle after {steps} steps: task 'open_drawer'" in logs
    assert summary["target_task"] == "open_drawer" and isinstance(summary["target_task_done"], bool)
    assert summary["return_steps"] > 0  # LeRobot's return-to-initial-position went through send_action
    received = np.array(summary["actions"])
    assert received.shape == (steps, 7) and np.all(np.isfinite(received))
    assert set(np.unique(received[:, 6])) <= {-1.0, 1.0}

    # The first skill (N_h = 5 actions) is decoded from the first observation: replay it in-process.
    same = first_actions(checkpoint, INSTRUCTION, 5, tmp_path)
    other = first_actions(checkpoint, OTHER_INSTRUCTION, 5, tmp_path)
    n = min(steps, 5)
    np.testing.assert_allclose(received[:n], same[:n], atol=1e-5)
    assert np.abs(other - same).max() > 1e-4, "the instruction does not change the policy's actions"


@pytest.mark.slow
def test_lerobot_rollout_episodic_records_the_attempt_as_a_dataset(checkpoint, tmp_path):
    root, summary_path = tmp_path / "rollout_ds", tmp_path / "summary.json"
    proc = run_console([
        "lerobot-rollout", "--strategy.type=episodic", f"--policy.path={checkpoint}", *ROBOT_FLAGS,
        f"--robot.summary_path={summary_path}", f"--task={INSTRUCTION}", "--dataset.repo_id=local/rollout_calvin_sim",
        f"--dataset.root={root}", "--dataset.num_episodes=1", "--dataset.episode_time_s=6", "--dataset.video=false",
        "--dataset.push_to_hub=false", "--play_sounds=false", "--return_to_initial_position=false",
    ])  # fmt: skip
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    ds = LeRobotDataset("local/rollout_calvin_sim", root=root)
    summary = json.loads(summary_path.read_text())
    assert ds.meta.total_episodes == 1 and ds.num_frames == summary["steps"] >= 3
    assert ds.meta.features["observation.images.static"]["shape"] == (200, 200, 3)
    assert ds.meta.features["observation.images.gripper"]["shape"] == (84, 84, 3)
    assert ds.meta.features["observation.state"]["shape"] == (15,)
    frames = [ds[i] for i in range(ds.num_frames)]
    assert {f["task"] for f in frames} == {INSTRUCTION}
    recorded = torch.stack([f["action"] for f in frames]).numpy()
    np.testing.assert_allclose(recorded, np.array(summary["actions"]), atol=1e-6)  # what was saved was sent
    np.testing.assert_allclose(frames[0]["observation.state"].numpy(), summary["initial_robot_obs"], atol=1e-5)


@pytest.mark.slow
def test_lerobot_rollout_drives_the_ee_arm_through_rename_map_and_limits(checkpoint, tmp_path):
    """spil_franka_ee on the fake client: cameras named front/wrist reach the policy through --rename_map,
    and every target the client received lies inside the configured workspace and speed limits."""
    log = tmp_path / "commands.jsonl"
    lo, hi = [-0.2, -0.4, 0.45], [0.2, 0.0, 0.6]
    proc = run_console([
        "lerobot-rollout", "--strategy.type=base", f"--policy.path={checkpoint}", "--robot.type=spil_franka_ee",
        "--robot.client_factory=lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient",
        f"--robot.client_options={json.dumps({'log_path': str(log)})}",
        "--robot.cameras={front: {height: 200, width: 200}, wrist: {height: 84, width: 84}}",
        f"--robot.safety.workspace_min={lo}".replace(" ", ""), f"--robot.safety.workspace_max={hi}".replace(" ", ""),
        "--robot.safety.max_step_translation_m=0.01",
        '--rename_map={"observation.images.front": "observation.images.static", '
        '"observation.images.wrist": "observation.images.gripper"}',
        f"--task={INSTRUCTION}", "--duration=5", "--play_sounds=false", "--return_to_initial_position=false",
    ])  # fmt: skip
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    commands = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(commands) >= 2
    base = np.array([-0.34, -0.46, 0.24])
    world = np.array([c["position"] for c in commands]) + base
    assert np.all(world >= np.array(lo) - 1e-9) and np.all(world <= np.array(hi) + 1e-9)
    start = np.array([0.02586889, -0.2313129, 0.5712808])
    steps = np.linalg.norm(np.diff(np.vstack([start, world]), axis=0), axis=1)
    assert steps.max() <= 0.01 + 1e-9
    assert {c["gripper_width"] for c in commands} <= {0.0, 0.08}


def test_refused_action_stops_lerobots_rollout_loop_before_anything_is_sent(checkpoint, tmp_path, caplog):
    """In LeRobot's own base-strategy loop (in-process): a target outside the workspace with
    on_violation=refuse raises before the client is called, and the teardown's return move is refused too."""
    robot_cfg = FrankaEEConfig(
        client_factory="lerobot_spil.robots.fake_ee_arm_client:FakeEEArmClient",
        safety=EESafetyConfig(workspace_min=[0.1, -0.2, 0.3], workspace_max=[0.4, 0.1, 0.8], on_violation="refuse"),
        calibration_dir=tmp_path,
    )  # the fake starts at CALVIN's start pose, x = 0.026: outside this box
    policy_cfg = PreTrainedConfig.from_pretrained(checkpoint)
    policy_cfg.pretrained_path = str(checkpoint)
    cfg = RolloutConfig(
        robot=robot_cfg,
        policy=policy_cfg,
        strategy=BaseStrategyConfig(),
        task=INSTRUCTION,
        duration=5,
        device="cpu",
    )
    ctx = build_rollout_context(cfg, Event())
    client = ctx.hardware.robot_wrapper.inner.client
    strategy = create_strategy(cfg.strategy)
    strategy.setup(ctx)
    try:
        with pytest.raises(UnsafeActionError, match="outside workspace"):
            strategy.run(ctx)
    finally:
        with caplog.at_level("WARNING"):
            strategy.teardown(ctx)
    assert client.commands == [] and "send_target" not in client.calls
    assert "disconnect" in client.calls and "Could not return to initial position" in caplog.text
