"""CalvinEnv: spaces, chain bookkeeping (reward per subtask, instruction changes, stop at first failure), single
task starts, rendering with the instruction, bad input, and the registered EnvConfig types."""

import mujoco
import numpy as np
import pytest
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import env_to_policy_features, preprocess_observation

from lerobot_spil.envs.calvin.chains import Chain, initial_scene_states, sample_chains
from lerobot_spil.envs.calvin.configuration_calvin import EnvOptionError
from lerobot_spil.envs.calvin.env import CalvinEnv
from lerobot_spil.envs.calvin.instructions import InstructionTable
from lerobot_spil.envs.calvin.pybullet_replay import load_replays

NOOP = np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32)
EVAL = InstructionTable.default_eval()
# red on the desk, blue and pink on the shelf, everything off/closed/right
STATE = {"led": 0, "lightbulb": 0, "slider": "right", "drawer": "closed", "red_block": "table",
         "blue_block": "slider_left", "pink_block": "slider_right", "grasped": 0}  # fmt: skip
# five tasks of five categories that a test can complete by setting joints and poses
CHEAT_CHAIN = Chain(
    STATE, ("open_drawer", "move_slider_left", "turn_on_lightbulb", "rotate_red_block_left", "push_into_drawer")
)


def set_joint(env, joint, value):
    m, d = env.sim.model, env.sim.data
    d.qpos[m.jnt_qposadr[m.joint(joint).id]] = value
    mujoco.mj_forward(m, d)


def move_block(env, name, pos=None, dyaw=0.0):
    m, d = env.sim.model, env.sim.data
    adr = m.jnt_qposadr[m.body(name).jntadr[0]]
    if pos is not None:
        d.qpos[adr : adr + 3] = pos
    w, _, _, z = d.qpos[adr + 3 : adr + 7]
    yaw = 2 * np.arctan2(z, w) + dyaw
    d.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    mujoco.mj_forward(m, d)


CHEATS = {
    "open_drawer": lambda env: set_joint(env, "base__drawer", 0.21),
    "move_slider_left": lambda env: set_joint(env, "base__slide", 0.27),
    "turn_on_lightbulb": lambda env: set_joint(env, "base__switch", 0.088),
    "rotate_red_block_left": lambda env: move_block(env, "block_red", dyaw=np.pi / 2),
    "push_into_drawer": lambda env: move_block(
        env, "block_red", pos=env.sim.data.xpos[env.sim.model.body("drawer_link").id] + [0, -0.06, 0.027]
    ),
}


@pytest.fixture(scope="module")
def env():
    e = CalvinEnv(scene="D", subtask_steps=12, chains=[CHEAT_CHAIN])
    yield e
    e.close()


def test_spaces_and_observation(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["pixels"]["static"].shape == (200, 200, 3) and obs["pixels"]["gripper"].shape == (84, 84, 3)
    assert obs["pixels"]["static"].dtype == np.uint8 and obs["agent_pos"].dtype == np.float32
    np.testing.assert_allclose(obs["environment_state"], env.sim.scene_obs(), atol=1e-6)
    assert env.action_space.shape == (7,) and env.action_space.low.min() == -1 and env.action_space.high.max() == 1
    assert env.metadata["render_fps"] == 30 and env._max_episode_steps == 5 * 12
    assert info == {"is_success": False, "subtasks_completed": 0, "subtask": "open_drawer",
                    "episode_tasks": list(CHEAT_CHAIN.tasks), "completed_tasks": [],
                    "task_description": "pull the handle to open the drawer"}  # fmt: skip
    assert env.task_description == env.task == EVAL.first("open_drawer") == "pull the handle to open the drawer"
    # LeRobot's own preprocessing turns it into the schema's keys
    batch = {k: (v[None] if not isinstance(v, dict) else {c: im[None] for c, im in v.items()}) for k, v in obs.items()}
    keys = set(preprocess_observation(batch))
    assert keys == {
        "observation.images.static",
        "observation.images.gripper",
        "observation.state",
        "observation.environment_state",
    }


def test_full_chain_rewards_and_instruction_changes(env):
    env.reset(seed=0)
    total, seen = 0.0, []
    for i, task in enumerate(CHEAT_CHAIN.tasks):
        assert env.current_subtask == task and env.task_description == EVAL.first(task)
        seen.append(env.task_description)
        _, r, term, trunc, info = env.step(NOOP)  # a still step: nothing done
        assert (r, term, trunc) == (0.0, False, False)
        CHEATS[task](env)
        for _ in range(3):  # a block set just above a surface may take a step or two to land on it
            _, r, term, trunc, info = env.step(NOOP)
            if r:
                break
        total += r
        assert r == 1.0 and info["subtasks_completed"] == i + 1 and task in info["completed_tasks"]
        assert term == (i == 4) and not trunc and info["is_success"] == (i == 4)
    assert total == 5 and env.task_description == "" and len(set(seen)) == 5


def test_chain_stops_at_first_failure(env):
    env.reset(seed=0)
    CHEATS["open_drawer"](env)
    _, r, *_ = env.step(NOOP)
    assert r == 1 and env.current_subtask == "move_slider_left"
    # the slider is not moved: after subtask_steps steps the episode ends unsuccessfully
    rewards = []
    for step in range(12):  # noqa: B007 (checked after the loop)
        _, r, term, trunc, info = env.step(NOOP)
        rewards.append(r)
        if term or trunc:
            break
    assert step == 11 and trunc and not term and sum(rewards) == 0 and not info["is_success"]
    assert info["subtasks_completed"] == 1  # CALVIN's chain length of this episode
    # stepping on after the end earns nothing
    assert env.step(NOOP)[1] == 0.0


def test_subtask_start_info_is_taken_after_the_previous_success(env):
    """The drawer opened for subtask 1 must not count again later (CALVIN takes a fresh start_info)."""
    env.reset(seed=0)
    CHEATS["open_drawer"](env)
    env.step(NOOP)
    assert env._start_info["scene_info"]["doors"]["base__drawer"]["current_state"] > 0.12


def test_render_shows_instruction(env):
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[1] == 2 * 200 and frame.shape[0] > 2 * 200
    strip_before = frame[400:].copy()
    assert (strip_before < 128).any()  # text drawn on the white strip
    CHEATS["open_drawer"](env)
    env.step(NOOP)
    assert not np.array_equal(env.render()[400:], strip_before)  # the new instruction is shown


def test_bad_actions(env):
    env.reset(seed=0)
    state = env.sim.get_state()
    for bad in (np.array([np.nan, 0, 0, 0, 0, 0, 1]), np.array([0, 0, np.inf, 0, 0, 0, 1])):
        with pytest.raises(
            ValueError, match="contains NaN or inf .* subtask 'open_drawer'; the simulation state was not changed"
        ):
            env.step(bad)
        np.testing.assert_array_equal(env.sim.get_state(), state)
    with pytest.raises(ValueError, match=r"shape \(6,\), expected \(7,\)"):
        env.step(np.zeros(6))
    # out of range is clipped, not an error
    env.step(np.array([5.0, 0, 0, 0, 0, 0, 1]))


def test_bad_names_and_step_before_reset():
    with pytest.raises(ValueError, match="unknown CALVIN scene 'E'; valid scenes are A, B, C, D"):
        CalvinEnv(scene="E")
    with pytest.raises(ValueError, match="unknown CALVIN task/protocol 'open_door'; expected 'lh_mtlc'.*open_drawer"):
        CalvinEnv(task="open_door")
    with pytest.raises(RuntimeError, match="before reset"):
        CalvinEnv().step(NOOP)
    with pytest.raises(ValueError, match="not a valid chain"):
        CalvinEnv(chains=[Chain(STATE, ("close_drawer",) * 5)])


def test_episode_indices_stride_over_chains():
    official = sample_chains()
    envs = [CalvinEnv(episode_index=i, n_envs=2, subtask_steps=2) for i in range(2)]
    try:
        firsts = [e.reset(seed=i)[1]["episode_tasks"] for i, e in enumerate(envs)]
        assert firsts == [list(official[0].tasks), list(official[1].tasks)]
        assert envs[0].reset()[1]["episode_tasks"] == list(official[2].tasks)
        assert envs[1].reset(options={"episode_index": 7})[1]["episode_tasks"] == list(official[7].tasks)
    finally:
        for e in envs:
            e.close()


def test_single_task_episode():
    env = CalvinEnv(task="open_drawer", subtask_steps=5)
    try:
        obs, info = env.reset(seed=0)
        assert env._max_episode_steps == 5 and info["episode_tasks"] == ["open_drawer"]
        assert obs["environment_state"][1] < 0.05  # its precondition: the drawer is closed
        assert env.task_description == "pull the handle to open the drawer"
        CHEATS["open_drawer"](env)
        _, r, term, trunc, info = env.step(NOOP)
        assert (r, term, trunc, info["is_success"]) == (1.0, True, False, True)
    finally:
        env.close()


def test_reset_from_a_given_start_state():
    """``options["start_state"]`` starts the episode from that robot_obs and scene_obs (e.g. a dataset frame),
    scored from there: a drawer already open does not count as opening it; a wrong shape is refused by name."""
    env = CalvinEnv(task="open_drawer", obs_type="state", subtask_steps=5)
    try:
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.array([0.5, -0.5, 0.3, 0.0, 0.0, 0.2, 1.0]))
        robot_obs, scene_obs = env.sim.robot_obs(), env.sim.scene_obs()
        scene_obs[1] = 0.2  # drawer open
        env.reset(seed=0)
        obs, info = env.reset(options={"start_state": (robot_obs, scene_obs)})
        assert info["episode_tasks"] == ["open_drawer"]
        np.testing.assert_allclose(obs["agent_pos"][:3], robot_obs[:3], atol=1e-3)
        np.testing.assert_allclose(obs["environment_state"], scene_obs, atol=1e-3)
        _, r, *_ = env.step(NOOP)
        assert r == 0.0  # the drawer was open at the start: nothing was opened
        with pytest.raises(ValueError, match=r"start_state.*\(15,\)"):
            env.reset(options={"start_state": (robot_obs[:7], scene_obs)})
    finally:
        env.close()


@pytest.mark.parametrize("task", ["place_in_drawer", "lift_pink_block_drawer", "unstack_block"])
def test_single_task_with_expert_setup(task):
    """Held, in-drawer or stacked blocks are first brought about by the scripted expert, then the task starts."""
    from lerobot_spil.envs.calvin.chains import symbolic_state_from_info, symbolic_state_from_scene_obs

    env = CalvinEnv(task=task, subtask_steps=3)
    try:
        env.reset(seed=0)
        state = symbolic_state_from_info(env._start_info, "D")
        expected = {"place_in_drawer": lambda s: s["grasped"] == 1 and s["drawer"] == "open",
                    "lift_pink_block_drawer": lambda s: s["pink_block"] == "drawer",
                    "unstack_block": lambda s: "stacked_top" in s.values()}[task]  # fmt: skip
        assert expected(state), state
        # the geometric reading of scene_obs alone agrees with the contact-based one
        assert symbolic_state_from_scene_obs(env.sim.scene_obs(), "D") == state
        assert env._steps_in_subtask == 0 and env.task_description == EVAL.first(task)
        _, r, _, trunc, _ = env.step(NOOP)  # the setup itself does not count as doing the task
        assert r == 0.0 and not trunc
    finally:
        env.close()


def test_own_instruction_table(tmp_path):
    table = tmp_path / "mine.yaml"
    table.write_text("open_drawer: [open it up, yank the drawer]\n")
    env = CalvinEnv(task="open_drawer", instructions_path=str(table), sample_instructions=True)
    env.reset(seed=0)
    assert env.task_description in ("open it up", "yank the drawer")
    env.close()
    with pytest.raises(ValueError, match="no sentences for task.*rotate_red_block_right"):
        CalvinEnv(task="lh_mtlc", instructions_path=str(table))


def test_env_config_types_and_vector_env():
    for scene in "abcd":
        cfg = make_env_config(f"calvin_{scene}")
        assert cfg.scene == scene.upper() and cfg.task == "lh_mtlc" and cfg.subtask_steps == 360
    cfg = make_env_config("calvin", scene="b", task="turn_on_led", subtask_steps=3)
    assert cfg.scene == "B"
    with pytest.raises(EnvOptionError, match="env type calvin_d is scene D"):
        make_env_config("calvin_d", scene="A")
    with pytest.raises(EnvOptionError, match="--env.task: unknown CALVIN task/protocol"):
        make_env_config("calvin_d", task="fly")
    features = env_to_policy_features(make_env_config("calvin_d"))
    assert {k: tuple(v.shape) for k, v in features.items()} == {
        "action": (7,), "observation.state": (15,), "observation.environment_state": (24,),
        "observation.images.static": (3, 200, 200), "observation.images.gripper": (3, 84, 84),
    }  # fmt: skip
    envs = make_env(make_env_config("calvin_d", subtask_steps=2), n_envs=2, use_async_envs=False)
    vec = envs["lh_mtlc"][0]
    try:
        vec.reset(seed=[0, 1])
        official = sample_chains()
        assert list(vec.call("task_description")) == [EVAL.first(official[i].tasks[0]) for i in range(2)]
        assert vec.call("_max_episode_steps")[0] == 10
        for _ in range(3):  # both chains time out after 2 steps; the frozen sub-envs are not reset again
            _, reward, term, trunc, _ = vec.step(np.tile(NOOP, (2, 1)))
        assert list(vec.call("episode_index")) == [0, 1]
    finally:
        vec.close()


def test_initial_states_used_are_calvins():
    env = CalvinEnv(subtask_steps=1)
    try:
        official = sample_chains()
        env.reset(seed=0)
        assert official[0].initial_state in initial_scene_states()
        from lerobot_spil.envs.calvin.chains import symbolic_state_from_info

        assert symbolic_state_from_info(env.sim.get_info(), "D") == dict(official[0].initial_state)
    finally:
        env.close()


@pytest.mark.parametrize("preset", ["calvin_d_lh_mtlc.yaml", "calvin_d_smoke.yaml", "calvin_d_state_lh_mtlc.yaml"])
def test_config_presets_parse(preset):
    """configs/env presets (for `lerobot-eval --config_path=...`) name a valid env config and eval fields."""
    import dataclasses
    from pathlib import Path

    import yaml
    from lerobot.configs.default import EvalConfig

    data = yaml.safe_load((Path(__file__).parents[1] / "configs" / "env" / preset).read_text())
    env_fields = dict(data["env"])
    cfg = make_env_config(env_fields.pop("type"), **env_fields)
    assert cfg.type == "calvin_d" and cfg.task == "lh_mtlc"
    assert EvalConfig(**data["eval"]).n_episodes == data["eval"]["n_episodes"]
    assert set(data) == {"env", "eval"} and {f.name for f in dataclasses.fields(EvalConfig)} >= set(data["eval"])


def test_state_observation_setting_renders_nothing_and_scores_the_same():
    """``obs_type="state"``: robot_obs + scene_obs only, no renderer while stepping; the same physics, chain,
    instructions and reward as with cameras; ``render()`` (eval videos) builds the static camera on first use."""
    blind = CalvinEnv(scene="D", subtask_steps=12, chains=[CHEAT_CHAIN], obs_type="state")
    seeing = CalvinEnv(scene="D", subtask_steps=12, chains=[CHEAT_CHAIN])
    try:
        obs, info = blind.reset(seed=0)
        ref, ref_info = seeing.reset(seed=0)
        assert set(obs) == {"agent_pos", "environment_state"} and blind.observation_space.contains(obs)
        assert blind.sim._cameras is None and blind._video_camera is None  # no renderer built
        assert info == ref_info and blind.task_description == seeing.task_description
        batch = {k: v[None] for k, v in obs.items()}
        assert set(preprocess_observation(batch)) == {"observation.state", "observation.environment_state"}
        rng = np.random.default_rng(0)
        for _ in range(5):  # the same actions give the same states: same physics, no camera in the loop
            action = rng.uniform(-1, 1, 7)
            obs, *_ = blind.step(action)
            ref, *_ = seeing.step(action)
            np.testing.assert_array_equal(obs["agent_pos"], ref["agent_pos"])
            np.testing.assert_array_equal(obs["environment_state"], ref["environment_state"])
        assert blind._video_camera is None
        total = {}
        for name, env in (("state", blind), ("pixels", seeing)):
            env.reset(seed=0)
            rewards = []
            for task in CHEAT_CHAIN.tasks:
                CHEATS[task](env)
                for _ in range(3):
                    _, r, term, _, info = env.step(NOOP)
                    if r:
                        break
                rewards.append(r)
            total[name] = (rewards, term, info["is_success"])
        assert total["state"] == total["pixels"] == ([1.0] * 5, True, True)
        # the video frame: rendered on demand, once per state, like the camera env's
        blind.reset(seed=0)
        seeing.reset(seed=0)
        frame = blind.render()
        assert blind._video_camera is not None and blind.sim._cameras is None
        assert frame.shape == seeing.render().shape
        np.testing.assert_allclose(frame.astype(float).mean(), seeing.render().astype(float).mean(), atol=1.0)
        assert blind._frames_version == blind._sim_version  # cached: a second render() renders nothing new
        cached = blind._frames["static"]
        blind.render()
        assert blind._frames["static"] is cached
        blind.step(NOOP)
        blind.render()
        assert blind._frames["static"] is not cached
    finally:
        blind.close()
        seeing.close()


def test_state_env_config_has_no_camera_features():
    cfg = make_env_config("calvin_d", obs_type="state")
    assert set(cfg.features) == {"action", "agent_pos", "environment_state"}
    assert cfg.gym_kwargs["obs_type"] == "state"
    features = env_to_policy_features(cfg)
    assert {k: tuple(v.shape) for k, v in features.items()} == {
        "action": (7,), "observation.state": (15,), "observation.environment_state": (24,),
    }  # fmt: skip
    for scene in "abc":
        assert not any(k.startswith("pixels") for k in make_env_config(f"calvin_{scene}", obs_type="state").features)
    with pytest.raises(EnvOptionError, match="unknown CALVIN obs_type 'pixels'; expected 'pixels_agent_pos'.*'state'"):
        make_env_config("calvin_d", obs_type="pixels")
    with pytest.raises(ValueError, match="unknown CALVIN obs_type"):
        CalvinEnv(obs_type="rgb")
    vec = make_env(make_env_config("calvin_d", obs_type="state", subtask_steps=2), n_envs=2)["lh_mtlc"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
        assert set(obs) == {"agent_pos", "environment_state"} and obs["agent_pos"].shape == (2, 15)
        obs, *_ = vec.step(np.tile(NOOP, (2, 1)))
        assert obs["environment_state"].shape == (2, 24)
    finally:
        vec.close()


def test_async_vector_env_answers_instructions_from_the_step_info():
    """``call("task_description")`` on the async vector env answers from the info each step brings back (no
    round trip to the workers) and agrees with the sub-envs, also when an instruction changes mid-chain."""
    import gymnasium as gym
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION, freeze_after_episode_end

    from lerobot_spil.envs.calvin.configuration_calvin import InstructionsFromInfo

    # the caching logic, on sub-envs a test can reach into: the instruction changes when a subtask is done
    vec = InstructionsFromInfo(gym.vector.SyncVectorEnv(
        [freeze_after_episode_end(lambda: CalvinEnv(subtask_steps=12, chains=[CHEAT_CHAIN], obs_type="state"))]
        * 2, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP))  # fmt: skip
    try:
        vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
        assert vec.call("task_description") == (EVAL.first("open_drawer"),) * 2
        CHEATS["open_drawer"](vec.env.envs[1].unwrapped)
        vec.step(np.tile(NOOP, (2, 1)))
        expected = (EVAL.first("open_drawer"), EVAL.first("move_slider_left"))
        assert vec.call("task_description") == vec.call("task") == expected
        assert vec.env.call("task_description") == expected  # what the sub-envs say themselves
        assert vec.call("_max_episode_steps") == (60, 60)  # anything else goes to the wrapped env
    finally:
        vec.close()

    # the real async env of lerobot-eval --eval.use_async_envs=true
    vec = make_env(make_env_config("calvin_d", obs_type="state", subtask_steps=3), n_envs=2, use_async_envs=True)
    vec = vec["lh_mtlc"][0]
    try:
        assert isinstance(vec, InstructionsFromInfo)
        vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
        official = sample_chains()
        for _ in range(4):  # past the end of both chains (3 steps): frozen sub-envs keep their last instruction
            assert vec.call("task_description") == vec.env.call("task_description")
            vec.step(np.tile(NOOP, (2, 1)))
        assert vec.call("task_description") == tuple(EVAL.first(official[i].tasks[0]) for i in range(2))
        assert vec.num_envs == 2 and vec.unwrapped.metadata["render_fps"] == 30
    finally:
        vec.close()


def test_chain_tasks_subset_env(tmp_path):
    # --env.chain_tasks: the sub-env plays chains drawn from the subset (3 subtasks for the articulated tasks)
    subset = "open_drawer, close_drawer,move_slider_left,move_slider_right,turn_on_led,turn_off_led,turn_on_lightbulb"
    cfg = make_env_config("calvin_d", obs_type="state", chain_tasks=subset + ",turn_off_lightbulb")
    assert cfg.chain_task_list[:2] == ["open_drawer", "close_drawer"]
    env = CalvinEnv(**cfg.gym_kwargs)
    try:
        assert env.num_subtasks == 3 and env._max_episode_steps == 3 * 360
        _, info = env.reset(seed=0)
        assert len(env.episode_tasks) == 3 and set(env.episode_tasks) <= set(cfg.chain_task_list)
        assert env.task_description == env.instructions.first(env.episode_tasks[0])
    finally:
        env.close()
    with pytest.raises(EnvOptionError, match="unknown --env.chain_tasks name.*'open_drawr'"):
        make_env_config("calvin_d", chain_tasks="open_drawr,close_drawer")
    with pytest.raises(EnvOptionError, match="--env.chain_tasks draws LH-MTLC chains"):
        make_env_config("calvin_d", task="open_drawer", chain_tasks="close_drawer")


def test_env_controller_option_reaches_the_sim():
    """--env.controller=pybullet drives the robot with PyBullet's IK; the default stays the converged one."""
    with pytest.raises(EnvOptionError, match="--env.controller: unknown CALVIN controller 'bullet'"):
        make_env_config("calvin_d", controller="bullet")
    paths = {}
    for controller in ("converged", "pybullet"):
        cfg = make_env_config("calvin_d", obs_type="state", task="open_drawer", controller=controller)
        vec = cfg.create_envs(n_envs=1)[cfg.task][0]
        try:
            vec.reset(seed=[0])
            sim = vec.envs[0].unwrapped.sim
            assert sim.control.ik_method == controller
            for _ in range(12):
                obs, *_ = vec.step(np.array([[1.0, 0, 0, 0, 0, 0, 1.0]], dtype=np.float32))
            paths[controller] = obs["agent_pos"][0, :3].copy()
        finally:
            vec.close()
    # 12 steps of +x from the eval start pose, as recorded in PyBullet CALVIN: the pybullet controller ends on
    # the recording, the converged one drifts sideways by ~7 mm
    recorded = load_replays()["axis0+1"][1][12, :3]
    assert np.linalg.norm(paths["pybullet"] - recorded) < 0.002, (paths, recorded)
    assert np.linalg.norm(paths["converged"] - recorded) > 0.005, (paths, recorded)
