"""``CalvinEnv``: the MuJoCo CALVIN scene as a gymnasium env for ``lerobot-eval``.

One gym episode is one CALVIN evaluation episode:

- protocol ``lh_mtlc`` (long-horizon multi-task language control): one chain of 5 subtasks from
  :func:`chains.sample_chains`, started from the chain's initial state, at most ``subtask_steps`` (360) steps
  per subtask, no reset between subtasks, the episode ends at the first subtask not done in time;
- a task name (single-task MTLC): that task alone, from a state where its precondition holds
  (:func:`chains.single_task_starts`; a held, stacked or in-drawer block is first brought about by the
  scripted expert, outside the episode's steps).

After every step the task oracle checks the current subtask against the ``info`` taken when it began, as
calvin_agent's ``evaluate_policy`` does. Reward is +1 per completed subtask, so ``lerobot-eval``'s
``avg_sum_reward`` is CALVIN's average length and a chain's ``sum_reward`` is how many instructions in a row
were done; ``info["is_success"]`` is true once every subtask is done. The current instruction is
``task_description`` (read by ``lerobot-eval`` every step) and changes right after a subtask is completed.

Observations (``obs_type``): ``pixels_agent_pos`` (default) gives both cameras (``pixels/static``,
``pixels/gripper``), ``agent_pos`` (robot_obs, 15) and ``environment_state`` (scene_obs, 24); ``state`` is
CALVIN's state-observation setting: ``agent_pos`` and ``environment_state`` only, with no renderer built and no
frame rendered while stepping. ``render()`` (eval videos) then renders the static camera on demand, building its
renderer on first use, so only the episodes ``lerobot-eval`` records pay for rendering.

The simulator is built on the first ``reset()`` (in the worker process of an async vector env), as LeRobot's
LIBERO env does.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_spil.envs.calvin.chains import (
    NUM_CALVIN_CHAINS,
    Chain,
    chain_is_valid,
    chain_length,
    chain_task_pool,
    check_scene,
    initial_condition_to_obs,
    sample_chains,
    single_task_starts,
    symbolic_state_from_info,
    task_preconditions_hold,
)
from lerobot_spil.envs.calvin.controller import ControlConfig
from lerobot_spil.envs.calvin.instructions import InstructionTable
from lerobot_spil.envs.calvin.sim import FPS
from lerobot_spil.envs.calvin.tasks import TASK_NAMES, TaskOracle

LH_MTLC = "lh_mtlc"
OBS_PIXELS = "pixels_agent_pos"  # both cameras + robot_obs + scene_obs
OBS_STATE_ONLY = "state"  # CALVIN's state observations: robot_obs + scene_obs, nothing rendered
OBS_TYPES = (OBS_PIXELS, OBS_STATE_ONLY)
PROTOCOLS = (LH_MTLC, *TASK_NAMES)
EP_LEN = 360  # CALVIN's steps per subtask (12 s at 30 Hz)
NOOP_OPEN = np.array([0, 0, 0, 0, 0, 0, 1], dtype=np.float64)  # hold the pose, gripper open
SETUP_ATTEMPTS = 5  # single-task starts tried when the expert fails to set a precondition up


def check_protocol(task: str) -> str:
    """``lh_mtlc`` or one of the 34 task names, else a ValueError listing the valid choices (closest last)."""
    if task not in PROTOCOLS:
        close = difflib.get_close_matches(str(task), PROTOCOLS, n=2)
        raise ValueError(
            f"unknown CALVIN task/protocol {task!r}; expected {LH_MTLC!r} (5-task chains) or one task of: "
            f"{', '.join(TASK_NAMES)}" + (f"; did you mean {' or '.join(map(repr, close))}?" if close else "")
        )
    return task


def check_obs_type(obs_type: str) -> str:
    """``pixels_agent_pos`` or ``state``, else a ValueError naming the choices."""
    if obs_type not in OBS_TYPES:
        raise ValueError(
            f"unknown CALVIN obs_type {obs_type!r}; expected {OBS_PIXELS!r} (cameras + robot_obs + scene_obs) or "
            f"{OBS_STATE_ONLY!r} (robot_obs + scene_obs, no rendering)"
        )
    return obs_type


class CalvinEnv(gym.Env):
    """CALVIN evaluation episodes (LH-MTLC chains or single tasks) in the MuJoCo scene.

    Args:
        scene: "A", "B", "C" or "D" (CALVIN evaluates in D).
        task: ``"lh_mtlc"`` (chains of 5) or one task name (single-task MTLC).
        episode_index: which episode this env plays first; later resets advance by ``n_envs`` (so the
            sub-envs of a vector env play disjoint chains, like LeRobot's LIBERO init states).
        n_envs: number of sub-envs in the vector env.
        num_chains, chain_seed: the chain list (:func:`chains.sample_chains`); the defaults 1000 and 0 are
            CALVIN's official evaluation set. Episode ``k`` plays chain ``k % num_chains``.
        subtask_steps: steps allowed per subtask (CALVIN: 360). Shorter only for quick smoke tests.
        instructions_path: a YAML/JSON instruction table of one's own; default CALVIN's evaluation sentences.
        sample_instructions: draw a sentence per subtask from the table with the episode's seed instead of
            using each task's first sentence (CALVIN uses the first).
        obs_type: ``"pixels_agent_pos"`` (cameras + robot_obs + scene_obs) or ``"state"`` (robot_obs +
            scene_obs; nothing is rendered unless ``render()`` is called).
        static_size, gripper_size: camera image sizes (CALVIN: 200 and 84); with ``obs_type="state"`` only the
            static size matters (the video frame).
        render_scale: ``render()`` upscales the static camera by this factor for the video, with the
            instruction written under it.
        strict_push_into: see :func:`tasks.push_object_into`.
        chains: a chain list of one's own (``lh_mtlc``), instead of ``sample_chains(num_chains, chain_seed)``;
            each is checked with :func:`chains.chain_is_valid`.
        chain_tasks: draw the ``lh_mtlc`` chains from these tasks only, by CALVIN's rules
            (:func:`chains.sample_chains`); a subset spanning fewer than 5 task categories gives shorter chains.
        controller: the robot controller preset (``controller.CONTROLLERS``): ``"converged"`` (default; what the
            scripted expert and the datasets use) or ``"pybullet"`` (PyBullet's IK as calvin_env calls it).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        scene: str = "D",
        task: str = LH_MTLC,
        episode_index: int = 0,
        n_envs: int = 1,
        num_chains: int = NUM_CALVIN_CHAINS,
        chain_seed: int = 0,
        subtask_steps: int = EP_LEN,
        instructions_path: str | None = None,
        sample_instructions: bool = False,
        static_size: int = 200,
        gripper_size: int = 84,
        render_scale: int = 2,
        fast_render: bool = True,
        strict_push_into: bool = False,
        render_mode: str = "rgb_array",
        obs_type: str = OBS_PIXELS,
        chains: Sequence[Chain] | None = None,
        chain_tasks: Sequence[str] | None = None,
        controller: str = "converged",
    ):
        super().__init__()
        self.control = ControlConfig.preset(controller)
        self.scene = check_scene(scene)
        self.protocol = check_protocol(task)
        if subtask_steps < 1:
            raise ValueError(f"subtask_steps must be >= 1, got {subtask_steps}")
        if n_envs < 1 or episode_index < 0:
            raise ValueError(
                f"need n_envs >= 1 and episode_index >= 0, got n_envs={n_envs}, episode_index={episode_index}"
            )
        if render_scale < 1:
            raise ValueError(f"render_scale must be >= 1, got {render_scale}")
        if render_mode != "rgb_array":
            raise ValueError(f"render_mode must be 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.obs_type = check_obs_type(obs_type)
        self.subtask_steps = int(subtask_steps)
        self.num_chains, self.chain_seed = int(num_chains), int(chain_seed)
        self.static_size, self.gripper_size = int(static_size), int(gripper_size)
        self.render_scale, self.fast_render = int(render_scale), fast_render
        self.sample_instructions = sample_instructions
        protocol_tasks = TASK_NAMES if self.protocol == LH_MTLC else (self.protocol,)
        self.instructions = (
            InstructionTable.default_eval()
            if instructions_path is None
            else InstructionTable.from_file(instructions_path, tasks=protocol_tasks)
        )
        self.oracle = TaskOracle(strict_push_into=strict_push_into)
        if chain_tasks is not None:
            if self.protocol != LH_MTLC:
                raise ValueError(f"chain_tasks are only used by the {LH_MTLC!r} protocol, not {self.protocol!r}")
            chain_tasks = chain_task_pool(chain_tasks)
        self.chain_tasks = chain_tasks
        self.num_subtasks = chain_length(chain_tasks) if self.protocol == LH_MTLC else 1
        self._max_episode_steps = self.num_subtasks * self.subtask_steps
        self._next_episode = int(episode_index)
        self._stride = int(n_envs)
        self._chains: list[Chain] | None = None  # built on first reset (takes a moment for a non-default set)
        if chains is not None:
            if chain_tasks is not None:
                raise ValueError("give either chains (a list of one's own) or chain_tasks (chains drawn from them)")
            if self.protocol != LH_MTLC:
                raise ValueError(f"chains are only used by the {LH_MTLC!r} protocol, not {self.protocol!r}")
            for i, chain in enumerate(chains):
                if not chain_is_valid(chain.initial_state, chain.tasks):
                    raise ValueError(
                        f"chains[{i}] {list(chain.tasks)} is not a valid chain from {dict(chain.initial_state)}"
                    )
            self._chains = list(chains)
            if not self._chains:
                raise ValueError("chains must not be empty")
            self.num_subtasks = max(len(c.tasks) for c in self._chains)
            self._max_episode_steps = self.num_subtasks * self.subtask_steps
        self._sim = None
        self._video_camera = None  # obs_type "state": the static camera's renderer, built by the first render()

        state_spaces = {
            "agent_pos": spaces.Box(-np.inf, np.inf, (15,), np.float32),
            "environment_state": spaces.Box(-np.inf, np.inf, (24,), np.float32),
        }
        if self.obs_type == OBS_PIXELS:
            pixels = {
                "static": spaces.Box(0, 255, (self.static_size, self.static_size, 3), np.uint8),
                "gripper": spaces.Box(0, 255, (self.gripper_size, self.gripper_size, 3), np.uint8),
            }
            self.observation_space = spaces.Dict({"pixels": spaces.Dict(pixels), **state_spaces})
        else:
            self.observation_space = spaces.Dict(state_spaces)
        # Out-of-range values are clipped to [-1, 1] by the simulator (calvin_env would scale anything).
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)

        self.episode_tasks: tuple[str, ...] = ()
        self.subtask_index = 0
        self.task_description = ""
        self.task = ""
        self._steps_in_subtask = 0
        self._start_info: dict | None = None
        self._frames: dict[str, np.ndarray] | None = None
        self._sim_version = 0  # bumped whenever the scene may have changed; keys the cached video frame
        self._frames_version = -1

    # ------------------------------------------------------------------------------------------------ set-up
    @property
    def sim(self):
        """The ``CalvinSim``, built on first use."""
        if self._sim is None:
            from lerobot_spil.envs.calvin.sim import CalvinSim

            self._sim = CalvinSim(
                scene=self.scene,
                static_size=self.static_size,
                gripper_size=self.gripper_size,
                render=self.obs_type == OBS_PIXELS,
                fast_render=self.fast_render,
                control=self.control,
            )
        return self._sim

    @property
    def current_subtask(self) -> str | None:
        """Task name of the subtask being asked for (None once the episode is over)."""
        if self.subtask_index < len(self.episode_tasks):
            return self.episode_tasks[self.subtask_index]
        return None

    def _chain(self, index: int) -> Chain:
        if self._chains is None:
            self._chains = sample_chains(self.num_chains, self.chain_seed, progress=False, tasks=self.chain_tasks)
        return self._chains[index % len(self._chains)]

    def _instruction(self, task: str) -> str:
        if self.sample_instructions:
            return self.instructions.sample(task, self.np_random)
        return self.instructions.first(task)

    def _set_subtask(self, index: int) -> None:
        self.subtask_index = index
        self._steps_in_subtask = 0
        task = self.current_subtask
        self.task_description = self._instruction(task) if task is not None else ""
        self.task = self.task_description

    def _start_scene(self, initial_state) -> None:
        robot_obs, scene_obs = initial_condition_to_obs(initial_state, self.scene, self.sim.block_names)
        self.sim.reset(robot_obs=robot_obs, scene_obs=scene_obs)
        # One still step, like calvin_env's reset: blocks placed 1 mm above a surface settle onto it, so the
        # first subtask's start info already has their support contacts.
        self.sim.step(NOOP_OPEN)

    def _setup_single_task(self, episode: int) -> None:
        starts = single_task_starts(self.protocol)
        errors = []
        for attempt in range(SETUP_ATTEMPTS):
            start = starts[(episode + attempt) % len(starts)]
            self._start_scene(start.initial_state)
            failed = self._run_expert_setup(start.setup) if start.setup else None
            if failed is None:
                info = self.sim.get_info()
                if task_preconditions_hold(self.protocol, info, self.scene):
                    return
                failed = f"(done, but the scene shows {symbolic_state_from_info(info, self.scene)})"
            errors.append(f"{list(start.setup)} from {dict(start.initial_state)}: setup failed at {failed!r}")
        raise RuntimeError(
            f"CalvinEnv: could not bring about the precondition of {self.protocol!r} in scene {self.scene} "
            f"after {SETUP_ATTEMPTS} attempts: " + "; ".join(errors)
        )

    def _run_expert_setup(self, setup: Sequence[str]) -> str | None:
        """Do the setup tasks with the scripted expert; the first task it failed, or None."""
        from lerobot_spil.envs.calvin.expert import ScriptedExpert

        expert = ScriptedExpert(self.sim, seed=0)
        for task in setup:
            if not expert.run(task, max_steps=EP_LEN, oracle=self.oracle):
                return task
        return None

    # ------------------------------------------------------------------------------------------------ gym API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: the next LH-MTLC chain, or the single task's start (``options["episode_index"]``
        picks which). ``options["start_state"] = (robot_obs (15,), scene_obs (24,))`` starts from that state
        instead, e.g. the first frame of a dataset episode (a single-task env skips its set-up; a chain keeps its
        tasks)."""
        super().reset(seed=seed)
        options = options or {}
        episode = int(options.get("episode_index", self._next_episode))
        self._next_episode = episode + self._stride
        self.episode_index = episode
        start_state = options.get("start_state")
        if start_state is not None:
            robot_obs, scene_obs = (np.asarray(x, dtype=np.float64) for x in start_state)
            if robot_obs.shape != (15,) or scene_obs.shape != (24,):
                raise ValueError(
                    f"CalvinEnv.reset: options['start_state'] must be (robot_obs (15,), scene_obs (24,)), got "
                    f"shapes {robot_obs.shape} and {scene_obs.shape}"
                )
            self.episode_tasks = self._chain(episode).tasks if self.protocol == LH_MTLC else (self.protocol,)
            self.sim.reset(robot_obs=robot_obs, scene_obs=scene_obs)
        elif self.protocol == LH_MTLC:
            chain = self._chain(episode)
            self.episode_tasks = chain.tasks
            self._start_scene(chain.initial_state)
        else:
            self.episode_tasks = (self.protocol,)
            self._setup_single_task(episode)
        self._set_subtask(0)
        self._start_info = self.sim.get_info()
        obs = self._observation()
        return obs, self._info(is_success=False, completed=())

    def step(self, action: np.ndarray):
        if self._start_info is None:
            raise RuntimeError("CalvinEnv.step() called before reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (7,):
            raise ValueError(f"CalvinEnv: action has shape {np.shape(action)}, expected (7,) (CALVIN rel action)")
        if not np.isfinite(a).all():
            raise ValueError(
                f"CalvinEnv: action {a.tolist()} contains NaN or inf at step {self._steps_in_subtask} of subtask "
                f"{self.current_subtask!r}; the simulation state was not changed"
            )
        if self.current_subtask is None:  # stepped after the episode ended: nothing more to earn
            obs = self._observation()
            return obs, 0.0, True, False, self._info(is_success=True, completed=())
        self.sim.step(a, mode="rel")
        self._steps_in_subtask += 1
        current = self.sim.get_info()
        task = self.current_subtask
        completed = self.oracle.completed(self._start_info, current, {task})
        reward, terminated, truncated = 0.0, False, False
        if task in completed:
            reward = 1.0
            self._set_subtask(self.subtask_index + 1)
            self._start_info = current  # the next subtask starts from here (no reset in between)
            terminated = self.current_subtask is None
        elif self._steps_in_subtask >= self.subtask_steps:
            truncated = True  # this subtask ran out of time: CALVIN stops the chain at its first failure
        obs = self._observation()
        return (
            obs,
            reward,
            terminated,
            truncated,
            self._info(is_success=self.current_subtask is None, completed=completed),
        )

    def _observation(self) -> dict:
        self._sim_version += 1
        obs = {
            "agent_pos": self.sim.robot_obs().astype(np.float32),
            "environment_state": self.sim.scene_obs().astype(np.float32),
        }
        if self.obs_type == OBS_PIXELS:
            self._frames, self._frames_version = self.sim.render(), self._sim_version
            obs["pixels"] = {"static": self._frames["static"], "gripper": self._frames["gripper"]}
        return obs

    def _static_frame(self) -> np.ndarray:
        """The static camera of the current state: the observation's, or (``state``) rendered now, at most once
        per step (a finished episode, stepped no more, is not rendered again)."""
        if self._frames_version != self._sim_version:
            if self._video_camera is None:
                from lerobot_spil.envs.calvin.cameras import CameraRig

                size = (self.static_size, self.static_size)
                self._video_camera = CameraRig(self.sim.model, {"static": size}, fast=self.fast_render)
            self._frames, self._frames_version = self._video_camera.render(self.sim.data), self._sim_version
        return self._frames["static"]

    def _info(self, is_success: bool, completed) -> dict:
        return {
            "is_success": bool(is_success),
            "subtasks_completed": int(self.subtask_index),  # instructions done in a row so far
            "subtask": self.current_subtask or "",
            "episode_tasks": list(self.episode_tasks),
            "completed_tasks": sorted(completed),
            "task_description": self.task_description,  # the instruction now asked (after this step)
        }

    def render(self) -> np.ndarray:
        """The static camera, upscaled ``render_scale``×, over a strip with the progress and instruction."""
        if self._start_info is None:
            raise RuntimeError("CalvinEnv.render() called before reset()")
        frame = self._static_frame()
        if self.render_scale > 1:
            frame = cv2.resize(frame, None, fx=self.render_scale, fy=self.render_scale, interpolation=cv2.INTER_NEAREST)
        width = frame.shape[1]
        strip = np.full((max(36, 18 * self.render_scale), width, 3), 255, np.uint8)
        n = len(self.episode_tasks)
        done = min(self.subtask_index, n)
        header = f"{done}/{n} done" if self.current_subtask is None else f"{done + 1}/{n}: {self.current_subtask}"
        font_scale = 0.35 * max(1, self.render_scale) / 1.5
        cv2.putText(
            strip,
            header,
            (4, strip.shape[0] // 2 - 3),
            cv2.FONT_HERSHEY_SIMPLEX,
            font_scale,
            (90, 90, 90),
            1,
            cv2.LINE_AA,
        )
        cv2.putText(
            strip,
            self.task_description,
            (4, strip.shape[0] - 5),
            cv2.FONT_HERSHEY_SIMPLEX,
            font_scale,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        return np.ascontiguousarray(np.concatenate([frame, strip], axis=0))

    def close(self) -> None:
        if self._video_camera is not None:
            self._video_camera.close()
            self._video_camera = None
        if self._sim is not None:
            self._sim.close()
            self._sim = None
