"""``lerobot-eval --env.type=calvin_d`` with a tiny deterministic SPIL checkpoint (slow: real console commands):
batched evaluation gives each chain what it gets alone, and a policy that outputs NaN is named as the cause."""

import json
from pathlib import Path

import av
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from _deploy_helpers import build_tiny_spil_checkpoint, run_console
from lerobot_spil.envs.calvin.instructions import InstructionTable
from lerobot_spil.envs.calvin.tasks import TASK_NAMES

EPISODES = 4
SUBTASK_STEPS = 12  # 3 skills (N_h = 5) and a replan (every 10 steps); the random policy completes nothing


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    table = InstructionTable.default_eval()
    # The evaluation sentences are cached in the preprocessor, so lerobot-eval never loads the sentence model.
    sentences = tuple(table.first(t) for t in TASK_NAMES)
    return build_tiny_spil_checkpoint(tmp_path_factory.mktemp("spil_eval"), cache_sentences=sentences, replan_every=10)


def lerobot_eval(checkpoint: Path, out: Path, batch_size: int, episodes: int = EPISODES):
    return run_console([
        "lerobot-eval", f"--policy.path={checkpoint}", "--policy.device=cpu", "--policy.plan_sampling=mode",
        "--env.type=calvin_d", f"--env.subtask_steps={SUBTASK_STEPS}", f"--eval.n_episodes={episodes}",
        f"--eval.batch_size={batch_size}", f"--output_dir={out}", "--seed=1000",
        "--eval.use_async_envs=false",  # the policy sees the same batches; worker processes only cost start-up
    ], timeout=600)  # fmt: skip


def video_frames(path: Path) -> np.ndarray:
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])])


def moved_share(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per frame, the share of pixels whose colour differs by more than 16 in some channel."""
    return (np.abs(a.astype(int) - b.astype(int)).max(-1) > 16).mean(axis=(1, 2))


@pytest.mark.slow
def test_batch_of_2_gives_every_chain_what_a_batch_of_1_gives(checkpoint, tmp_path):
    """Per chain: the same rewards and the same rendered rollout (the videos show the robot's motion, so a
    different action anywhere in a chain shows in its frames)."""
    runs = {}
    for batch_size in (1, 2):
        out = tmp_path / f"batch{batch_size}"
        proc = lerobot_eval(checkpoint, out, batch_size)
        assert proc.returncode == 0, proc.stderr[-4000:]
        (task,) = json.loads((out / "eval_info.json").read_text())["per_task"]
        runs[batch_size] = (task["metrics"], out)
    (one, out1), (two, out2) = runs[1], runs[2]
    for key in ("sum_rewards", "max_rewards", "successes"):
        assert len(one[key]) == EPISODES and one[key] == two[key], key
    videos = sorted((out1 / "videos").rglob("eval_episode_*.mp4"))
    assert [v.name for v in videos] == [f"eval_episode_{i}.mp4" for i in range(EPISODES)]
    chains = []
    for video in videos:
        a, b = video_frames(video), video_frames(out2 / video.relative_to(out1))
        assert a.shape == b.shape and len(a) >= SUBTASK_STEPS
        # The same rollout, up to a few edge pixels: in one of three full runs (session 22) one chain's clips
        # differed by up to 50 on at most 0.08% of a frame's pixels, rewards equal (session 21: max 4); the cause
        # is not known, and a rerun gave identical clips. A different rollout moves the arm (below).
        assert moved_share(a, b).max() < 0.005, video.name
        chains.append(a)
    # The comparison can fail: the chains' rollouts differ from one another (other scenes, other motion: 11% of
    # the pixels in session 22).
    assert moved_share(chains[0][-1:], chains[1][-1:]).max() > 0.05


@pytest.mark.slow
def test_nan_policy_in_lerobot_eval_names_the_step_and_sub_env(checkpoint, tmp_path):
    """A checkpoint with NaN weights fails with the policy named as the cause, not inside torch.distributions."""
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in checkpoint.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    weights = load_file(broken / "model.safetensors")
    last_bias = sorted(k for k in weights if k.startswith("model.plan_proposal.") and k.endswith(".bias"))[-1]
    weights[last_bias] = torch.full_like(weights[last_bias], float("nan"))
    save_file(weights, broken / "model.safetensors")
    proc = lerobot_eval(broken, tmp_path / "eval", batch_size=2, episodes=2)
    assert proc.returncode != 0
    expected = "spil produced non-finite values (NaN/inf) in its plan proposal logits at rollout step 0 for sub-env 0"
    assert f"NonFiniteOutputError: {expected}" in proc.stderr
    assert "sub-env 0 (step 0 of instruction" in proc.stderr and "sub-env 1 (step 0 of instruction" in proc.stderr
    assert "Categorical" not in proc.stderr
