"""``calvin_sim``: the MuJoCo CALVIN scene as a LeRobot ``Robot``, with CALVIN's task oracle watching.

``lerobot-rollout --robot.type=calvin_sim --policy.path=<spil checkpoint> --task="open the drawer"`` runs a
policy on the digital twin exactly as it would run on the real arm: LeRobot reads ``get_observation()``
(cameras ``static``/``gripper`` -> ``observation.images.*``, 15-D ``robot_obs`` -> ``observation.state``),
runs the policy, and calls ``send_action()`` with the 7-D relative action.

After every policy action the task oracle compares the scene with the scene at the start of the episode
(``TaskOracle.completed(start_info, current_info)``, CALVIN's per-step success check), and the robot
records the first step each task was seen done. An episode starts at connect and, with ``reset_on_return``,
again whenever LeRobot returns the robot to its start position. On disconnect the robot logs the verdict
and, with ``summary_path``, writes the summary as JSON.
"""

import json
import logging
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.robots import Robot
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from lerobot_spil.envs.calvin.chains import initial_condition_to_obs, initial_scene_states
from lerobot_spil.envs.calvin.controller import GRIPPER_CLOSE, GRIPPER_OPEN
from lerobot_spil.envs.calvin.sim import CalvinSim
from lerobot_spil.envs.calvin.tasks import TASK_NAMES, TaskOracle
from lerobot_spil.robots.config_calvin_sim_robot import CalvinSimRobotConfig
from lerobot_spil.robots.ee_action_processor import EETargetCommander, make_ee_action_pipeline
from lerobot_spil.robots.robot_features import (
    GRIPPER_CAMERA,
    REL_ACTION_KEYS,
    STATE_KEYS,
    STATIC_CAMERA,
    is_state_target,
    rel_action_from_features,
    rel_action_to_features,
    robot_obs_to_features,
    state_target_to_rel_action,
)

logger = logging.getLogger(__name__)


def resolve_task(task: str | None) -> str | None:
    """A CALVIN task id, or the id whose instructions contain the sentence ``task`` (case-insensitive)."""
    if task is None or task in TASK_NAMES:
        return task
    wanted = " ".join(task.lower().strip().rstrip(".").split())
    try:
        from lerobot_spil.envs.calvin.instructions import InstructionTable
    except ImportError:
        tables = []
    else:
        tables = [InstructionTable.default_eval(), InstructionTable.default_train()]
    for table in tables:
        for name in TASK_NAMES:
            if wanted in (" ".join(s.lower().strip().rstrip(".").split()) for s in table.sentences(name)):
                return name
    raise ValueError(
        f"task={task!r} is neither a CALVIN task id nor one of its instructions; task ids: {', '.join(TASK_NAMES)}"
    )


def initial_obs(
    cfg: CalvinSimRobotConfig, block_names: list[str], episode: int = 0
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(robot_obs, scene_obs) for ``CalvinSim.reset`` from ``initial_state`` (None = the sim's defaults).

    Episode ``k`` (``reset_on_return``) starts from CALVIN initial state ``eval_state_index + k`` ("eval") or
    draws with ``seed + k`` ("random").
    """
    if cfg.initial_state == "default":
        return None, None
    states = initial_scene_states()
    if cfg.initial_state == "eval":
        return initial_condition_to_obs(states[(cfg.eval_state_index + episode) % len(states)], cfg.scene, block_names)
    rng = np.random.default_rng(cfg.seed + episode)
    robot_obs, scene_obs = initial_condition_to_obs(states[int(rng.integers(len(states)))], cfg.scene, block_names)
    robot_obs = robot_obs.copy()
    robot_obs[7:14] += rng.normal(0.0, cfg.joint_noise_rad, size=7)  # the sim recomputes the TCP pose by FK
    return robot_obs, scene_obs


@dataclass
class JudgedEpisode:
    """What the oracle saw during one episode (from connect, or from a reset on return, to the next)."""

    index: int
    start_info: dict = field(repr=False)
    initial_robot_obs: np.ndarray
    steps: int = 0  # policy (relative) actions applied
    first_done: dict[str, int] = field(default_factory=dict)  # task -> 1-based step the oracle first saw it done
    actions: list[list[float]] = field(default_factory=list)
    final_robot_obs: np.ndarray | None = None
    final_scene_obs: np.ndarray | None = None


class CalvinSimRobot(Robot):
    """Digital twin of the CALVIN setup (Franka Panda, desk, static + gripper camera) for ``lerobot-rollout``."""

    config_class = CalvinSimRobotConfig
    name = "calvin_sim"

    def __init__(self, config: CalvinSimRobotConfig):
        super().__init__(config)
        self.config = config
        self.target_task = resolve_task(config.task)
        self.sim: CalvinSim | None = None
        self.oracle = TaskOracle()
        self.commander = (
            EETargetCommander(make_ee_action_pipeline(config.safety)) if config.control == "ee_pipeline" else None
        )
        self.episodes: list[JudgedEpisode] = []
        self.return_steps = 0  # state-keyed actions (LeRobot's return to the initial position)

    @property
    def episode(self) -> JudgedEpisode:
        """The episode being judged now."""
        return self.episodes[-1]

    @property
    def steps(self) -> int:
        return self.episode.steps if self.episodes else 0

    @property
    def first_done(self) -> dict[str, int]:
        return self.episode.first_done if self.episodes else {}

    @property
    def actions(self) -> list[list[float]]:
        return self.episode.actions if self.episodes else []

    def _start_episode(self) -> None:
        """Put the scene in the episode's initial state and start judging from there."""
        index = len(self.episodes)
        robot_obs, scene_obs = initial_obs(self.config, self.sim.block_names, index)
        self.sim.reset(robot_obs=robot_obs, scene_obs=scene_obs)
        if self.commander is not None:
            self.commander.reset()
        self.episodes.append(JudgedEpisode(index, self.sim.get_info(), self.sim.robot_obs()))

    def _end_episode(self) -> None:
        ep = self.episode
        ep.final_robot_obs, ep.final_scene_obs = self.sim.robot_obs(), self.sim.scene_obs()
        self._log_episode(ep)

    # ------------------------------------------------------------------ features
    @cached_property
    def observation_features(self) -> dict[str, type | tuple]:
        s, g = self.config.static_size, self.config.gripper_size
        return {**dict.fromkeys(STATE_KEYS, float), STATIC_CAMERA: (s, s, 3), GRIPPER_CAMERA: (g, g, 3)}

    @cached_property
    def action_features(self) -> dict[str, type]:
        return dict.fromkeys(REL_ACTION_KEYS, float)

    # ---------------------------------------------------------------- lifecycle
    @property
    def is_connected(self) -> bool:
        return self.sim is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """A simulation needs no calibration."""

    def configure(self) -> None:
        """Nothing to configure beyond the config fields applied on connect."""

    def connect(self, calibrate: bool = True) -> None:
        """Build the scene and put it in the configured initial state."""
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self.name} is already connected")
        c = self.config
        self.sim = CalvinSim(
            scene=c.scene, static_size=c.static_size, gripper_size=c.gripper_size, fast_render=c.fast_render
        )
        self.episodes, self.return_steps = [], 0
        self._start_episode()
        logger.info(
            "calvin_sim connected: scene %s, initial state %s, control %s",
            c.scene,
            c.initial_state,
            c.control,
        )

    def disconnect(self) -> None:
        """Log (and with ``summary_path`` write) the oracle's summary, then free the simulation."""
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected")
        try:
            if len(self.episodes) > 1 and self.episode.steps == 0:
                self.episodes.pop()  # the reset at LeRobot's final return started an episode nobody ran
            else:
                self._end_episode()
            summary = self.summary()
            if self.config.summary_path:
                write_json_atomic(self.config.summary_path, summary)
                logger.info("calvin_sim summary written to %s", self.config.summary_path)
        finally:
            self.sim.close()
            self.sim = None

    # -------------------------------------------------------------- obs / action
    def get_observation(self) -> dict[str, Any]:
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected")
        obs: dict[str, Any] = robot_obs_to_features(self.sim.robot_obs())
        frames = self.sim.render()
        obs[STATIC_CAMERA] = frames["static"]
        obs[GRIPPER_CAMERA] = frames["gripper"]
        return obs

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """Apply one relative action (one 1/30 s CALVIN step); returns the action as applied.

        NaN/inf is refused (ValueError, nothing applied). A state-keyed dict (LeRobot's return to the initial
        position) moves the TCP toward that position without counting as a policy step.
        """
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self.name} is not connected")
        returning = is_state_target(action)
        if returning and self.config.reset_on_return and self.episode.steps > 0:
            self._end_episode()
            self._start_episode()
        robot_obs = self.sim.robot_obs()
        if returning:
            pos_step = self.commander.scale.pos_step_m if self.commander else self.sim.control.max_rel_pos
            rel = state_target_to_rel_action(action, robot_obs[:3], pos_step)
        else:
            if set(action) != set(REL_ACTION_KEYS):
                raise ValueError(f"calvin_sim.send_action got keys {sorted(action)}, expected {REL_ACTION_KEYS}")
            rel = rel_action_from_features(action)
            if not np.all(np.isfinite(rel)):
                raise ValueError(f"calvin_sim: action {rel.tolist()} contains NaN or inf; nothing was applied")

        if self.commander is None:
            applied = np.concatenate([np.clip(rel[:6], -1.0, 1.0), [GRIPPER_OPEN if rel[6] > 0 else GRIPPER_CLOSE]])
            self.sim.step(rel, mode="rel")
        else:
            target = self.commander.command(rel_action_to_features(rel), robot_obs[:6])
            self.sim.step(
                np.concatenate(
                    [target.position, target.euler, [GRIPPER_CLOSE if target.gripper_close else GRIPPER_OPEN]]
                ),
                mode="abs",
            )
            applied = target.executed_action

        if returning:
            self.return_steps += 1
        else:
            ep = self.episode
            ep.steps += 1
            if len(ep.actions) < self.config.max_logged_actions:
                ep.actions.append([float(v) for v in rel])
            for task in self.oracle.completed(ep.start_info, self.sim.get_info()):
                ep.first_done.setdefault(task, ep.steps)
        return rel_action_to_features(applied)

    # ------------------------------------------------------------------ summary
    def _episode_summary(self, ep: JudgedEpisode) -> dict[str, Any]:
        target = self.target_task
        final_robot = ep.final_robot_obs if ep.final_robot_obs is not None else self.sim.robot_obs()
        final_scene = ep.final_scene_obs if ep.final_scene_obs is not None else self.sim.scene_obs()
        return {
            "episode": ep.index,
            "target_task_done": None if target is None else target in ep.first_done,
            "target_task_first_step": ep.first_done.get(target) if target else None,
            "completed_tasks": dict(sorted(ep.first_done.items(), key=lambda kv: kv[1])),
            "steps": ep.steps,
            "sim_time_s": ep.steps / 30.0,
            "actions": ep.actions,
            "initial_robot_obs": ep.initial_robot_obs.tolist(),
            "final_robot_obs": np.asarray(final_robot).tolist(),
            "final_scene_obs": np.asarray(final_scene).tolist(),
        }

    def summary(self) -> dict[str, Any]:
        """What the oracle saw: the session's settings, the last episode's fields at top level, and ``episodes``
        (one entry per judged episode; one unless ``reset_on_return``)."""
        c = self.config
        episodes = [self._episode_summary(ep) for ep in self.episodes]
        done = [e["target_task_done"] for e in episodes]
        return {
            "robot": self.name,
            "scene": c.scene,
            "initial_state": c.initial_state,
            "eval_state_index": c.eval_state_index if c.initial_state == "eval" else None,
            "seed": c.seed if c.initial_state == "random" else None,
            "control": c.control,
            "task": c.task,
            "target_task": self.target_task,
            **(episodes[-1] if episodes else {}),
            "return_steps": self.return_steps,
            "num_episodes": len(episodes),
            "target_task_success_rate": None if self.target_task is None or not done else sum(done) / len(done),
            "episodes": episodes,
        }

    def _log_episode(self, ep: JudgedEpisode) -> None:
        seen = ", ".join(f"{t} (step {s})" for t, s in sorted(ep.first_done.items(), key=lambda kv: kv[1])) or "none"
        prefix = f"calvin_sim oracle, episode {ep.index}," if self.config.reset_on_return else "calvin_sim oracle"
        if self.target_task is None:
            logger.info("%s after %d steps: tasks done: %s", prefix, ep.steps, seen)
        else:
            done = self.target_task in ep.first_done
            verdict = f"DONE at step {ep.first_done[self.target_task]}" if done else "NOT done"
            logger.info(
                "%s after %d steps: task %r %s (tasks done: %s)",
                prefix,
                ep.steps,
                self.target_task,
                verdict,
                seen,
            )


def write_json_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write JSON through a temporary file and ``os.replace``, so a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2), encoding="utf-8")
    os.replace(tmp, path)
