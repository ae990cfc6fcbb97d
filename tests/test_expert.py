"""Scripted CALVIN expert: one task per family in scene D succeeds (judged by the task oracle), and its parts."""

import numpy as np
import pytest

from lerobot_spil.envs.calvin.expert import (
    ExpertConfig,
    ScriptedExpert,
    TaskNotFeasible,
    block_grasp_yaw,
    wrap_angle,
)
from lerobot_spil.envs.calvin.expert_table import (
    episode_frames,
    format_frames_table,
    format_table,
    main,
    prepare_episode,
    run_episode,
)
from lerobot_spil.envs.calvin.sim import CalvinSim
from lerobot_spil.envs.calvin.tasks import TaskOracle

# one task of every family (categories of CALVIN, plus the LED/bulb split of "lights")
FAMILY_TASKS = [
    "rotate_red_block_left",
    "push_pink_block_right",
    "move_slider_left",
    "open_drawer",
    "lift_blue_block_table",
    "lift_pink_block_drawer",
    "place_in_drawer",
    "stack_block",
    "unstack_block",
    "turn_on_lightbulb",
    "turn_off_led",
    "push_into_drawer",
]


@pytest.fixture(scope="module")
def sim():
    s = CalvinSim("D", render=False)
    yield s
    s.close()


@pytest.mark.parametrize("task", FAMILY_TASKS)
def test_expert_succeeds_on_every_family(sim, task):
    results = [run_episode(sim, task, seed) for seed in (11, 12)]
    assert all(results), f"{task}: oracle success {results} over seeds 11, 12"


def test_expert_with_noise_and_variation_still_succeeds(sim):
    cfg = ExpertConfig(speed_range=(0.5, 1.0), action_noise=0.15, path_variation=0.01)
    assert run_episode(sim, "close_drawer", 3, cfg)
    assert run_episode(sim, "turn_on_led", 4, cfg)


def test_steps_to_success_say_what_an_annotation_window_can_hold(sim):
    """The expert's steps until the oracle sees the task done: an LED press fits CALVIN's 64-frame window, a
    90° block turn does not; with fewer steps allowed than it needs, the same seeded episode fails (None)."""
    led, turn = episode_frames(sim, "turn_on_led", 4), episode_frames(sim, "rotate_red_block_left", 4)
    assert led is not None and turn is not None and led < 40 < 64 < turn, (led, turn)
    assert episode_frames(sim, "rotate_red_block_left", 4, max_steps=turn - 1) is None
    assert episode_frames(sim, "rotate_red_block_left", 4, max_steps=turn) == turn
    text = format_frames_table({"turn_on_led": {"D": [led, None]}, "rotate_red_block_left": {"D": [turn]}}, ["D"], 64)
    assert f"| turn_on_led | {led} | 0% |" in text and f"| rotate_red_block_left | {turn} | 100% |" in text
    assert "| **all** |  | **50%** |" in text  # 1 of the 2 successes is longer than 64 steps


def shortest_done_span(sim, task: str, seed: int, config: ExpertConfig) -> int:
    """Fewest steps between two states of one seeded expert episode in which the oracle sees ``task`` done:
    what an annotation window's tail must span to label it."""
    rng = np.random.default_rng(seed)
    prepare_episode(sim, task, rng, config)
    expert, oracle = ScriptedExpert(sim, config, seed=int(rng.integers(2**31))), TaskOracle()
    infos = [sim.get_info()]
    for action in expert.plan(task):
        sim.step(action)
        infos.append(sim.get_info())
    spans = [
        end - start
        for end in range(len(infos))
        for start in range(end)
        if task in oracle.completed(infos[start], infos[end], [task])
    ]
    assert spans, f"{task}: the oracle never saw it done"
    return min(spans)


def test_quick_block_turns_fit_the_part_of_an_annotation_window_that_labels_them(sim):
    """CALVIN's annotator labels a task done between a window's 16–31-frame cut and its 64th frame, so within
    33 steps at worst. The expert's default block turn (0.3, ramp 15) needs more than that to reach 60°, so it is
    rarely labelled; the quick turn (1.0, ramp 8) fits."""
    window_tail = 64 - 31
    slow = shortest_done_span(sim, "rotate_red_block_left", 4, ExpertConfig())
    quick = shortest_done_span(sim, "rotate_red_block_left", 4, ExpertConfig(block_turn_speed=1.0, block_turn_ramp=8))
    assert quick <= window_tail < slow, (quick, slow)


def test_noise_changes_the_path_but_a_seed_reproduces_it(sim):
    cfg = ExpertConfig(speed_range=(0.5, 1.0), action_noise=0.2, path_variation=0.02)

    def actions(seed):
        prepare_episode(sim, "open_drawer", np.random.default_rng(0))
        return np.array(list(ScriptedExpert(sim, cfg, seed=seed).plan("open_drawer")))

    a, b, c = actions(1), actions(1), actions(2)
    assert a.shape == b.shape and np.array_equal(a, b)
    assert a.shape != c.shape or not np.allclose(a, c)
    assert np.all(np.abs(a[:, :6]) <= 1.0) and set(np.unique(a[:, 6])) <= {-1.0, 1.0}


def test_expert_mirrors_the_controller_target(sim):
    """The expert steers the sim's target pose (calvin_env use_target_pose): its mirror must stay exact."""
    prepare_episode(sim, "turn_on_led", np.random.default_rng(0))
    expert = ScriptedExpert(sim)
    for a in expert.plan("turn_on_led"):
        sim.step(a)
    target_pos, target_euler = expert.target_pose()
    extra = sim.get_state()[-10:]  # CalvinSim snapshot: target pos (3), target euler (3), ...
    np.testing.assert_allclose(target_pos, extra[:3], atol=1e-9)
    np.testing.assert_allclose(target_euler, extra[3:6], atol=1e-9)


def test_infeasible_tasks_raise_before_acting(sim):
    sim.reset()  # default scene D: drawer closed, all blocks on the table or shelf, nothing held
    expert = ScriptedExpert(sim)
    before = sim.get_state()
    for task in ("close_drawer", "lift_red_block_drawer", "place_in_slider", "turn_off_lightbulb", "unstack_block"):
        with pytest.raises(TaskNotFeasible):
            next(expert.plan(task))
    np.testing.assert_array_equal(before, sim.get_state())
    with pytest.raises(ValueError, match="valid CALVIN tasks"):
        next(expert.plan("open_the_fridge"))


def test_tasks_needing_an_empty_hand_refuse_while_holding(sim):
    prepare_episode(sim, "place_in_slider", np.random.default_rng(1))  # the expert lifted a block
    expert = ScriptedExpert(sim)
    assert expert.geometry.held_block() is not None
    with pytest.raises(TaskNotFeasible, match="holds"):
        next(expert.plan("open_drawer"))


def test_grasp_yaw_is_the_candidate_nearest_the_wrist():
    assert block_grasp_yaw(0.1, near=2.0) == pytest.approx(0.1 + np.pi)
    assert block_grasp_yaw(0.1, near=1.5) == pytest.approx(0.1)
    assert block_grasp_yaw(0.1, near=0.0) == pytest.approx(0.1)
    assert block_grasp_yaw(-3.0, near=1.5) == pytest.approx(-3.0 + np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def test_success_is_judged_by_the_oracle(sim):
    """A plan cut short does not count: run() only reports what the oracle saw."""
    prepare_episode(sim, "open_drawer", np.random.default_rng(0))
    assert not ScriptedExpert(sim).run("open_drawer", max_steps=5)
    assert not TaskOracle().completed(sim.get_info(), sim.get_info(), ["open_drawer"])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"speed": 0.0},
        {"speed_range": (0.8, 0.2)},
        {"action_noise": -1.0},
        {"noise_correlation": 1.0},
        {"waypoint_steps": 0},
        {"block_turn_speed": 0.0},
        {"block_turn_speed": 1.5},
        {"block_turn_ramp": 0},
    ],
)
def test_config_validation(kwargs):
    with pytest.raises(ValueError, match="ExpertConfig"):
        ExpertConfig(**kwargs)


def test_table_command_prints_markdown(capsys, tmp_path):
    out = tmp_path / "table.md"
    assert (
        main(["--episodes", "1", "--scenes", "D", "--tasks", "turn_on_led,move_slider_right", "--output", str(out)])
        == 0
    )
    text = capsys.readouterr().out
    assert "| turn_on_led | 100 |" in text and "| move_slider_right | 100 |" in text
    assert "| turn_on_led | 100 |" in out.read_text() and out.with_suffix(".json").exists()
    assert format_table({"open_drawer": {"D": 0.95}}, ["D"], 20).splitlines()[2] == "| open_drawer | 95 |"
    with pytest.raises(SystemExit):
        main(["--scenes", "E"])


@pytest.mark.parametrize("block_yaw", [1.56, 1.88, 1.95])
def test_lift_from_the_shelf_slot_next_to_the_cabinet_wall(block_yaw):
    """Scene B's right shelf slot is ~6 cm from the cabinet side: the 0.2 m hand must grasp the block there
    (square or skewed) without sweeping it off or landing a finger on it."""
    sim = CalvinSim("B", render=False)
    try:
        rng = np.random.default_rng(0)
        for _ in range(50):  # a start state with the pink block in the right slot, next to the wall
            prepare_episode(sim, "lift_pink_block_slider", rng)
            if sim.data.xpos[sim.model.body("block_pink").id][0] > 0.2:
                break
        else:
            pytest.fail("no start state with the pink block in scene B's right shelf slot")
        scene_obs = sim.scene_obs().copy()
        i = sim.block_names.index("block_pink")
        scene_obs[6 + 6 * i + 5] = block_yaw
        sim.reset(sim.robot_obs().copy(), scene_obs)
        for _ in range(5):
            sim.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        assert ScriptedExpert(sim, seed=0).run("lift_pink_block_slider"), f"block yaw {block_yaw}"
    finally:
        sim.close()
