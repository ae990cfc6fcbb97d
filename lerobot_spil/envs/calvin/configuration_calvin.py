"""LeRobot ``EnvConfig`` types for the MuJoCo CALVIN benchmark: ``calvin`` (any scene) and ``calvin_a`` … ``calvin_d``.

``lerobot-eval --env.type=calvin_d --policy.path=...`` runs CALVIN's LH-MTLC evaluation (chains of 5
instructions; ``--eval.n_episodes=1000`` for the full official set); ``--env.task=open_drawer`` evaluates one
task alone. Observations reach the policy as ``observation.images.static``, ``observation.images.gripper``,
``observation.state`` (robot_obs, 15) and ``observation.environment_state`` (scene_obs, 24) — the keys of
the project's dataset schema — and the instruction as ``task``. ``--env.obs_type=state`` is CALVIN's
state-observation setting: ``observation.state`` and ``observation.environment_state`` only, nothing rendered
(except the frames of the recorded eval videos).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any, ClassVar

import gymnasium as gym
from draccus.utils import DecodingError
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_spil.envs.calvin.chains import NUM_CALVIN_CHAINS, check_scene
from lerobot_spil.envs.calvin.controller import check_controller
from lerobot_spil.envs.calvin.env import (
    EP_LEN,
    LH_MTLC,
    OBS_PIXELS,
    CalvinEnv,
    check_obs_type,
    check_protocol,
)
from lerobot_spil.envs.calvin.scene_params import SCENES
from lerobot_spil.envs.calvin.sim import FPS, SUBSTEPS
from lerobot_spil.envs.calvin.tasks import check_task_names, split_task_list

# env observation key -> policy feature key (LeRobot's preprocess_observation does the same renaming)
ENV_TO_POLICY_KEYS = {
    ACTION: ACTION,
    "agent_pos": OBS_STATE,
    "environment_state": OBS_ENV_STATE,
    "pixels/static": f"{OBS_IMAGES}.static",
    "pixels/gripper": f"{OBS_IMAGES}.gripper",
}


class EnvOptionError(DecodingError):
    """A bad ``--env.*`` value. A draccus ``DecodingError``, which LeRobot's command-line parser (lerobot-eval,
    lerobot-train) prints as one line and exits 1 on; draccus wraps a ``ValueError`` from a config's
    ``__post_init__`` into a traceback that hides the message."""

    def __init__(self, message: str):
        super().__init__((), message)


class InstructionsFromInfo:
    """An async vector env of ``CalvinEnv`` whose ``call("task_description")`` (and ``"task"``) answers from the
    instructions the sub-envs sent with the last ``reset``/``step`` info, without asking the worker processes.

    ``lerobot-eval`` reads the instruction of every sub-env after every step; on an ``AsyncVectorEnv`` each
    ``call`` is one more send/receive with every worker (measured: a third of the main process's time per step
    with 2 workers). ``CalvinEnv`` puts the instruction it asks next into each step's and reset's info, which the
    vector env brings back anyway, so the answer is the same. Everything else is passed to the wrapped env.
    """

    _CACHED = ("task_description", "task")  # CalvinEnv.task equals task_description

    def __init__(self, env):
        self.env = env
        self._instructions: list[str] | None = None

    def _remember(self, info: dict) -> None:
        got = info.get("task_description")
        self._instructions = None if got is None else [str(t) for t in got]

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._remember(info)
        return obs, info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        self._remember(info)
        return obs, reward, terminated, truncated, info

    def call(self, name, *args, **kwargs):
        if name in self._CACHED and not args and not kwargs and self._instructions is not None:
            return tuple(self._instructions)
        return self.env.call(name, *args, **kwargs)

    @property
    def unwrapped(self):
        return self

    def close(self) -> None:
        self.env.close()

    def __getattr__(self, name):  # num_envs, metadata, spaces, get_attr, ...
        return getattr(self.env, name)


@EnvConfig.register_subclass("calvin")
@dataclass
class CalvinEnvConfig(EnvConfig):
    """MuJoCo CALVIN evaluation.

    Args:
        task: ``"lh_mtlc"`` (default): CALVIN's long-horizon chains of 5 subtasks, one chain per episode, reward
            +1 per subtask done in a row (``avg_sum_reward`` = CALVIN's average length); or one of the 34 task
            names for single-task evaluation from a state where its precondition holds.
        scene: "A", "B", "C" or "D" (CALVIN evaluates in D; the ``calvin_x`` types fix it).
        obs_type: ``"pixels_agent_pos"`` (default): both cameras, robot_obs and scene_obs; ``"state"``: CALVIN's
            state observations (robot_obs + scene_obs), no camera features, nothing rendered while stepping.
        subtask_steps: steps allowed per subtask, at 30 Hz (CALVIN: 360 = 12 s). Smaller only for smoke tests.
        num_chains: size of the chain list; episode ``k`` plays chain ``k % num_chains``.
        chain_seed: seed of the chain list; 0 with 1000 chains is CALVIN's official evaluation set (any other
            seed or size is generated on first reset, about a minute for 1000 chains).
        chain_tasks: comma-separated task names (``--env.chain_tasks=open_drawer,close_drawer,...``): draw the
            chains from these tasks only, by CALVIN's rules from its 192 initial states (e.g. the tasks a small
            dataset covers); chains are shorter than 5 when the tasks span fewer than 5 of CALVIN's 11 task
            categories (the 8 drawer, slider, LED and lightbulb tasks: 3). None: all 34, the official chains.
        instructions_path: YAML/JSON file ``task -> [sentences]`` to ask with instead of CALVIN's evaluation
            sentences (the first sentence of each task is used unless ``sample_instructions``).
        sample_instructions: draw one of a task's sentences per subtask (seeded by the episode's seed).
        static_size, gripper_size: square camera image sizes in pixels (CALVIN: 200 and 84); with ``state`` the
            static size is that of the eval video.
        render_scale: upscaling of the static camera in the eval videos, which also show the instruction.
        fast_render: no shadows/reflections/skybox (much faster on CPU).
        strict_push_into: push_into_drawer also requires the robot not to touch the block (calvin_env's
            docstring); default False is what calvin_env's code does (see ``tasks.push_object_into``).
        controller: robot controller preset: ``"converged"`` (default: the IK the scripted expert and every
            dataset and result here use) or ``"pybullet"`` (PyBullet's own IK as calvin_env calls it, which
            follows the recorded PyBullet paths closer; README: MuJoCo CALVIN vs PyBullet).
    """

    task: str | None = LH_MTLC
    scene: str = "D"
    obs_type: str = OBS_PIXELS
    fps: int = FPS
    subtask_steps: int = EP_LEN
    num_chains: int = NUM_CALVIN_CHAINS
    chain_seed: int = 0
    chain_tasks: str | None = None
    instructions_path: str | None = None
    sample_instructions: bool = False
    static_size: int = 200
    gripper_size: int = 84
    render_scale: int = 2
    fast_render: bool = True
    strict_push_into: bool = False
    controller: str = "converged"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: dict(ENV_TO_POLICY_KEYS))

    # Scene of a preset type (calvin_a … calvin_d); None for the generic ``calvin`` type.
    preset_scene: ClassVar[str | None] = None

    def __post_init__(self):
        for name, check in (
            ("task", check_protocol),
            ("scene", check_scene),
            ("obs_type", check_obs_type),
            ("controller", check_controller),
        ):
            value = LH_MTLC if name == "task" and self.task is None else getattr(self, name)
            try:
                setattr(self, name, check(value))
            except ValueError as e:
                raise EnvOptionError(f"--env.{name}: {e}") from None
        if self.preset_scene is not None and self.scene != self.preset_scene:
            raise EnvOptionError(
                f"env type {self.type} is scene {self.preset_scene}; got --env.scene={self.scene!r} "
                "(use --env.type=calvin --env.scene=... for another scene)"
            )
        if self.fps != FPS:
            raise EnvOptionError(
                f"--env.fps: CALVIN runs at {FPS} Hz ({SUBSTEPS} physics substeps per step); got {self.fps}"
            )
        if self.chain_tasks is not None:
            if self.task != LH_MTLC:
                raise EnvOptionError(f"--env.chain_tasks draws LH-MTLC chains; it needs --env.task={LH_MTLC}")
            try:
                check_task_names(self.chain_task_list, "--env.chain_tasks")
            except ValueError as e:
                raise EnvOptionError(str(e)) from None
            if not self.chain_task_list:
                raise EnvOptionError("--env.chain_tasks names no task (leave it out for all 34)")
        for name in ("subtask_steps", "num_chains", "static_size", "gripper_size", "render_scale"):
            if getattr(self, name) < 1:
                raise EnvOptionError(f"--env.{name} must be >= 1, got {getattr(self, name)}")
        # What the env observes, so that a policy built from (or checked against) the env sees no camera in the
        # state setting.
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(15,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(24,)),
        }
        if self.obs_type == OBS_PIXELS:
            self.features["pixels/static"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.static_size, self.static_size, 3)
            )
            self.features["pixels/gripper"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.gripper_size, self.gripper_size, 3)
            )
        self.features_map = {key: ENV_TO_POLICY_KEYS[key] for key in self.features}

    @property
    def chain_task_list(self) -> list[str] | None:
        """``chain_tasks`` as a list of names (None: all 34 tasks)."""
        if self.chain_tasks is None:
            return None
        return split_task_list(self.chain_tasks)

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        return {
            "scene": self.scene,
            "task": self.task,
            "obs_type": self.obs_type,
            "num_chains": self.num_chains,
            "chain_seed": self.chain_seed,
            "chain_tasks": self.chain_task_list,
            "subtask_steps": self.subtask_steps,
            "instructions_path": self.instructions_path,
            "sample_instructions": self.sample_instructions,
            "static_size": self.static_size,
            "gripper_size": self.gripper_size,
            "render_scale": self.render_scale,
            "fast_render": self.fast_render,
            "strict_push_into": self.strict_push_into,
            "controller": self.controller,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, Any]]:
        """``{task: {0: vector env of n_envs CalvinEnv}}``; sub-env ``i`` plays episodes i, i + n_envs, ...

        Every sub-env is wrapped in LeRobot's ``FreezeAfterEpisodeEnd``, so a finished chain is neither
        stepped nor auto-reset (which would skip a chain) while the other sub-envs finish theirs. Async sub-envs
        (one process each) send the instruction with every step's info, so that lerobot-eval's per-step
        ``call("task_description")`` needs no second round trip to the workers (see :class:`InstructionsFromInfo`).
        """
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        fns = [partial(CalvinEnv, episode_index=i, n_envs=n_envs, **self.gym_kwargs) for i in range(n_envs)]
        if use_async_envs and n_envs > 1:
            probe = fns[0]()  # cheap: the simulator is built on first reset
            vec = InstructionsFromInfo(
                _LazyAsyncVectorEnv(fns, probe.observation_space, probe.action_space, probe.metadata)
            )
            probe.close()
        else:
            vec = gym.vector.SyncVectorEnv(
                [freeze_after_episode_end(fn) for fn in fns], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP
            )
        return {self.task: {0: vec}}


@EnvConfig.register_subclass("calvin_a")
@dataclass
class CalvinAEnvConfig(CalvinEnvConfig):
    """Scene A (training scene of the ABC→D split)."""

    scene: str = "A"
    preset_scene: ClassVar[str | None] = "A"


@EnvConfig.register_subclass("calvin_b")
@dataclass
class CalvinBEnvConfig(CalvinEnvConfig):
    """Scene B (training scene of the ABC→D split)."""

    scene: str = "B"
    preset_scene: ClassVar[str | None] = "B"


@EnvConfig.register_subclass("calvin_c")
@dataclass
class CalvinCEnvConfig(CalvinEnvConfig):
    """Scene C (training scene of the ABC→D split)."""

    scene: str = "C"
    preset_scene: ClassVar[str | None] = "C"


@EnvConfig.register_subclass("calvin_d")
@dataclass
class CalvinDEnvConfig(CalvinEnvConfig):
    """Scene D: CALVIN's evaluation scene (D→D and ABC→D)."""

    scene: str = "D"
    preset_scene: ClassVar[str | None] = "D"


PRESETS: dict[str, type[CalvinEnvConfig]] = {
    "A": CalvinAEnvConfig,
    "B": CalvinBEnvConfig,
    "C": CalvinCEnvConfig,
    "D": CalvinDEnvConfig,
}
assert set(PRESETS) == set(SCENES)
