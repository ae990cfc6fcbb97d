"""Overfit replay: SPIL overfit on a few collected language episodes, replayed
in the MuJoCo sim from each episode's recorded initial state with its recorded instruction, reproduces the
recorded TCP trajectory over the first skills, far better than the same policy before training.

The data is real: ``lerobot-spil-collect``'s scripted play in scene D, read back as training windows by
LeRobot's ``LeRobotDataset`` with the policy's own delta indices. The stage-1 prior is first fitted to the
windows' skills (as ``test_spil_train``'s overfitting test does), then SPIL's ``forward`` + Adam overfit the
windows. The replay resets ``CalvinSim`` to the first frame's ``robot_obs`` / ``scene_obs``, turns its
observations into policy inputs with LeRobot's ``preprocess_observation`` (what lerobot-eval does with
``CalvinEnv``'s observations) and steps the sim with ``select_action``.
"""

import time

import numpy as np
import pytest
import torch
from lerobot.envs.utils import preprocess_observation

from _spil_helpers import (  # noqa: F401
    IMAGE,
    STATIC,
    one_thread,
    overfit,
    save_prior,
    sentence_vector,
    skill_windows,
    tiny_spil_config,
)  # fmt: skip
from lerobot_spil.datasets import schema
from lerobot_spil.datasets.collect import main as collect_main
from lerobot_spil.envs.calvin.sim import CalvinSim
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING

# Slow by its runtime: it collects play in the sim, fits a prior, trains SPIL and replays in the sim.
pytestmark = pytest.mark.slow

REPO = "local/spil_replay"
N_H = 5
SKILLS = 3  # replayed skills per episode: the whole training window (3 × N_h = 15 steps)
WINDOW = SKILLS * N_H
EPISODES = 4  # language episodes overfit and replayed


@pytest.fixture(scope="module")
def language_windows(tmp_path_factory) -> tuple[dict, list[dict]]:
    """A few language episodes of real collected play: their first WINDOW frames as one training batch, and
    per episode the recorded robot_obs / scene_obs of frames 0..WINDOW (the replay's start and reference)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("replay") / "play"
    # Noise-free expert: the test-size stage-1 prior (N_z = 8, 32 hidden units) cannot encode the collector's
    # default OU action noise finely enough for a few-millimetre replay (measured: one episode 25 mm off).
    assert collect_main(["--scene", "D", "--frames", "1200", "--episode-frames", "300", "--repo-id", REPO,
                         "--root", str(root), "--lang-fraction", "0.01", "--no-videos", "--seed", "2",
                         "--action-noise", "0", "--static-size", str(STATIC),
                         "--gripper-size", str(IMAGE)]) == 0  # fmt: skip
    # one language episode per task: different motions, scene states and instructions
    records = list({r.task_id: r for r in reversed(schema.load_language_records(root))}.values())[::-1]
    assert len(records) >= EPISODES, f"only {len(records)} distinct language episodes: {records}"
    records = records[:EPISODES]

    keys = (schema.STATIC_IMAGE, schema.GRIPPER_IMAGE, schema.STATE, schema.ACTION)
    delta = {k: [i / schema.FPS for i in range(WINDOW)] for k in keys}
    windowed = LeRobotDataset(REPO, root=root, delta_timestamps=delta)
    first_frames = [int(windowed.meta.episodes["dataset_from_index"][r.episode_index]) for r in records]
    items = [windowed[i] for i in first_frames]
    batch = {k: torch.stack([item[k] for item in items]) for k in keys}
    batch["action_is_pad"] = torch.stack([item["action_is_pad"] for item in items])
    assert not batch["action_is_pad"].any()
    batch["task"] = [r.instruction for r in records]
    batch[OBS_LANGUAGE_EMBEDDING] = torch.stack([sentence_vector(r.instruction) for r in records])

    table = windowed.hf_dataset.with_format("numpy")
    episodes = []
    for r, start in zip(records, first_frames, strict=True):
        rows = table[start : start + WINDOW + 1]
        assert np.all(rows["episode_index"] == r.episode_index)
        episodes.append({"instruction": r.instruction, "task_id": r.task_id, "robot_obs": rows[schema.STATE],
                         "scene_obs": rows[schema.ENV_STATE], "actions": rows[schema.ACTION]})  # fmt: skip
    return batch, episodes


def _replay(sim: CalvinSim, episode: dict, act) -> tuple[np.ndarray, np.ndarray]:
    """TCP positions (WINDOW, 3) after each of WINDOW steps from the episode's recorded first state, and the
    actions taken; ``act(t, obs)`` gives the world-frame rel action of step t from the policy inputs of the
    current observation."""
    sim.reset(episode["robot_obs"][0].astype(np.float64), episode["scene_obs"][0].astype(np.float64))
    tcp, actions = [], []
    for t in range(WINDOW):
        raw = {
            "pixels": sim.render(),
            "agent_pos": sim.robot_obs().astype(np.float32),
            "environment_state": sim.scene_obs().astype(np.float32),
        }  # CalvinEnv's observation
        obs = preprocess_observation(raw)
        obs["task"] = [episode["instruction"]]
        obs[OBS_LANGUAGE_EMBEDDING] = sentence_vector(episode["instruction"])[None]
        actions.append(np.asarray(act(t, obs), dtype=np.float64))
        sim.step(actions[-1], mode="rel")
        tcp.append(sim.robot_obs()[:3])
    return np.array(tcp), np.array(actions)


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean Euclidean distance (m) between two (T, 3) TCP paths."""
    return float(np.linalg.norm(a - b, axis=1).mean())


def _policy_replays(policy, sim: CalvinSim, episodes: list[dict]) -> list[tuple[np.ndarray, np.ndarray]]:
    policy.eval()
    out = []
    for ep in episodes:
        policy.reset()
        out.append(_replay(sim, ep, lambda t, obs: policy.select_action(obs)[0].numpy()))
    return out


def test_overfit_policy_replayed_from_recorded_states_reproduces_the_first_skills(language_windows, tmp_path):
    """Two references per episode: the recorded TCP path, and the path the recorded actions themselves take
    when replayed open loop from the same reset (a reset from robot_obs/scene_obs zeroes the velocities and
    the controller's target lag, so even a perfect imitator cannot follow the recording exactly)."""
    from lerobot_spil.policies.spil.modeling_spil import SPILPolicy

    started = time.perf_counter()
    batch, episodes = language_windows
    prior = save_prior(tmp_path / "prior", train_steps=1000, windows=skill_windows(batch, N_H))
    torch.manual_seed(0)
    config = tiny_spil_config(
        prior, max_window_size=WINDOW, min_window_size=WINDOW, static_shift_pad=0, gripper_shift_pad=0,
        plan_transformer_dropout=0.0, plan_sampling="mode", plan_kl_beta=0.05, replan_every=WINDOW,
        skill_selector_hidden_dim=64,
    )  # fmt: skip
    policy = SPILPolicy(config)
    sim = CalvinSim("D", static_size=STATIC, gripper_size=IMAGE, render=True, fast_render=True)
    try:
        reference = [_replay(sim, ep, lambda t, obs, a=ep["actions"]: a[t])[0] for ep in episodes]
        untrained = _policy_replays(policy, sim, episodes)
        loss_start, loss_end = overfit(policy, batch, steps=400)
        trained = _policy_replays(policy, sim, episodes)
    finally:
        sim.close()

    recorded = [ep["robot_obs"][1 : WINDOW + 1, :3] for ep in episodes]
    path = float(np.mean([np.linalg.norm(np.diff(ep["robot_obs"][: WINDOW + 1, :3], axis=0), axis=1).sum()
                          for ep in episodes]))  # fmt: skip
    floor = np.mean([_distance(ref, rec) for ref, rec in zip(reference, recorded, strict=True)])
    to_ref = {name: [_distance(tcp, ref) for (tcp, _), ref in zip(runs, reference, strict=True)]
              for name, runs in (("trained", trained), ("untrained", untrained))}  # fmt: skip
    to_rec = {name: np.mean([_distance(tcp, rec) for (tcp, _), rec in zip(runs, recorded, strict=True)])
              for name, runs in (("trained", trained), ("untrained", untrained))}  # fmt: skip
    action_gap = np.mean([np.abs(a[:, :6] - ep["actions"][:WINDOW, :6]).mean()
                          for (_, a), ep in zip(trained, episodes, strict=True)])  # fmt: skip
    mm = lambda x: f"{1000 * x:.1f} mm"  # noqa: E731
    report = (
        f"{EPISODES} episodes ({[ep['task_id'] for ep in episodes]}), {SKILLS} skills = {WINDOW} steps, recorded path "
        f"{mm(path)}. TCP error vs the recorded actions replayed from the same reset: trained "
        f"{mm(np.mean(to_ref['trained']))} (per episode {[mm(e) for e in to_ref['trained']]}), untrained "
        f"{mm(np.mean(to_ref['untrained']))}. vs the recorded path: trained {mm(to_rec['trained'])}, untrained "
        f"{mm(to_rec['untrained'])}, recorded actions {mm(floor)}. Mean |action - recorded| (pose dims) "
        f"{action_gap:.3f}; action loss {loss_start:.4f} -> {loss_end:.4f}; {time.perf_counter() - started:.0f} s"
    )
    print(report)
    assert loss_end <= 0.1 * loss_start, report
    assert np.mean(to_ref["trained"]) <= 0.2 * np.mean(to_ref["untrained"]), report
    assert max(to_ref["trained"]) <= 0.1 * path, report  # every episode follows its recorded skills
    assert to_rec["trained"] <= 1.5 * floor, report  # as close to the recording as its own actions get
