"""LH-MTLC chains: CALVIN's 192 initial states, valid reproducible chains, the official cached set, concrete
start states (and that the scene really shows the intended symbolic state in every scene)."""

import json
from collections import Counter

import numpy as np
import pytest

from lerobot_spil.envs.calvin import chains as C
from lerobot_spil.envs.calvin.tasks import TASK_CATEGORIES, TASK_NAMES, next_symbolic_states


def test_192_initial_states():
    states = C.initial_scene_states()
    assert len(states) == 192
    assert len({tuple(s.values()) for s in states}) == 192
    for s in states:
        places = [s["red_block"], s["blue_block"], s["pink_block"]]
        assert places.count("table") in (1, 2)
        assert places.count("slider_left") <= 1 and places.count("slider_right") <= 1
        assert s["grasped"] == 0


def test_chains_per_state_split_like_calvin():
    counts = C.chains_per_state(1000)
    assert sum(counts) == 1000 and Counter(counts) == {6: 40, 5: 152}


def test_official_set_is_valid_and_matches_generator():
    chains = C.sample_chains()  # seed 0, 1000 chains: the cached official set, shuffled
    assert len(chains) == 1000
    for chain in chains:
        assert len(chain.tasks) == 5 and C.chain_is_valid(chain.initial_state, chain.tasks)
        assert len({TASK_CATEGORIES[t] for t in chain.tasks}) == 5
    # the cache holds the chains state by state: regenerate a few states and compare exactly
    cached = C.load_chains(C._CACHE_PATH)
    offsets = np.concatenate([[0], np.cumsum(C.chains_per_state(1000))])
    for i in (0, 77, 191):
        assert C.chains_for_state(i) == cached[offsets[i] : offsets[i + 1]]
    # CALVIN's first official chain (calvin_agent get_sequences(1000)[0])
    assert chains[0].tasks == ("rotate_blue_block_right", "move_slider_right", "lift_red_block_slider",
                               "place_in_slider", "turn_off_lightbulb")  # fmt: skip
    assert dict(chains[0].initial_state) == {"led": 1, "lightbulb": 1, "slider": "left", "drawer": "open",
                                             "red_block": "slider_left", "blue_block": "table",
                                             "pink_block": "slider_right", "grasped": 0}  # fmt: skip


def test_chains_reproducible_from_seed():
    a = C.sample_chains(6, seed=3, progress=False)
    b = C.sample_chains(6, seed=3, progress=False)
    c = C.sample_chains(6, seed=4, progress=False)
    assert a == b and a != c
    for chain in a + c:
        assert C.chain_is_valid(chain.initial_state, chain.tasks)


def test_chain_validity_rules():
    state = C.initial_scene_states()[0]  # all off/closed, red+blue on the desk, pink on the shelf's right
    assert state["pink_block"] == "slider_right" and state["slider"] == "right"
    assert C.chain_is_valid(
        state, ["open_drawer", "move_slider_left", "turn_on_led", "lift_pink_block_slider", "place_in_drawer"]
    )
    # same category twice (two drawer tasks)
    assert not C.chain_is_valid(
        state, ["open_drawer", "close_drawer", "turn_on_led", "move_slider_left", "lift_red_block_table"]
    )
    # precondition fails in sequence: the door still covers the pink block
    assert not C.chain_is_valid(
        state, ["lift_pink_block_slider", "open_drawer", "turn_on_led", "move_slider_left", "stack_block"]
    )
    with pytest.raises(ValueError, match="unknown task name"):
        C.chain_is_valid(state, ["open_the_drawer"])


def test_load_chains_errors(tmp_path):
    bad = tmp_path / "chains.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="chains.json: cannot read chains"):
        C.load_chains(bad)
    state = C.initial_scene_states()[0]
    bad.write_text(json.dumps([{"initial_state": state, "tasks": ["close_drawer"] * 5}]))
    with pytest.raises(ValueError, match="chain 0 .* is not a valid chain"):
        C.load_chains(bad)
    bad.write_text(json.dumps([{"tasks": []}]))
    with pytest.raises(ValueError, match="chain 0 is not"):
        C.load_chains(bad)
    good = C.sample_chains()[:3]
    C.save_chains(good, tmp_path / "ok.json")
    assert C.load_chains(tmp_path / "ok.json") == good


def test_fnv1_32_matches_pyhash_vectors():
    # pyhash's fnv1_32 test vectors (bytes and a Python str, hashed as UTF-16-LE)
    assert C._fnv1_32(b"test") == 3698262380
    assert C._fnv1_32("test".encode("utf-16-le")) == 3910690890


def test_initial_condition_to_obs():
    state = {"led": 1, "lightbulb": 1, "slider": "left", "drawer": "open", "red_block": "table",
             "blue_block": "slider_left", "pink_block": "table", "grasped": 0}  # fmt: skip
    robot_obs, scene_obs = C.initial_condition_to_obs(state, "D", ["block_red", "block_blue", "block_pink"])
    np.testing.assert_allclose(robot_obs, C.EVAL_START_ROBOT_OBS)
    assert scene_obs[0] == pytest.approx(0.28) and scene_obs[1] == pytest.approx(0.22)
    assert scene_obs[3] == pytest.approx(0.088) and scene_obs[4] == 1 and scene_obs[5] == 1
    slots = C.block_slots("D")
    np.testing.assert_allclose(scene_obs[12:15], slots.slider_left)
    table = {tuple(np.round(scene_obs[6:9], 6)), tuple(np.round(scene_obs[18:21], 6))}
    assert table == {tuple(np.round(p, 6)) for p in slots.table}
    for k in (11, 17, 23):
        assert C.BLOCK_YAW_RANGE[0] <= scene_obs[k] <= C.BLOCK_YAW_RANGE[1]
    # deterministic per state; a scene whose scene_obs lists the blocks in another order gets them there
    _, again = C.initial_condition_to_obs(state, "D", ["block_red", "block_blue", "block_pink"])
    np.testing.assert_array_equal(scene_obs, again)
    _, scene_a = C.initial_condition_to_obs(state, "A", ["block_pink", "block_blue", "block_red"])
    assert scene_a[17] == scene_obs[17]  # blue keeps its yaw, now in the middle slot in both orders
    assert scene_a[11] == scene_obs[23] and scene_a[23] == scene_obs[11]
    with pytest.raises(ValueError, match="unknown CALVIN scene 'E'; valid scenes are A, B, C, D"):
        C.initial_condition_to_obs(state, "E")
    with pytest.raises(ValueError, match="'drawer' is not table/slider_left/right"):
        C.initial_condition_to_obs({**state, "red_block": "drawer"}, "D")


def test_single_task_starts_cover_all_34_tasks():
    for task in TASK_NAMES:
        starts = C.single_task_starts(task)
        assert starts, task
        for start in starts[:20]:
            state = dict(start.initial_state)
            for t in start.setup:
                (state,) = next_symbolic_states(state, t)
            assert len(next_symbolic_states(state, task)) == 1, (task, start)
    assert C.single_task_starts("open_drawer")[0].setup == ()
    assert C.single_task_starts("place_in_drawer")[0].setup[0].startswith("lift_")
    assert len(C.single_task_starts("unstack_block")[0].setup) == 2


@pytest.mark.parametrize("scene", ["A", "B", "C", "D"])
def test_scene_shows_the_symbolic_state(scene):
    """Reset the sim to concrete start states; blocks must rest where the symbolic state says."""
    from lerobot_spil.envs.calvin.sim import CalvinSim

    sim = CalvinSim(scene, render=False)
    states = C.initial_scene_states()
    for state in states[::23]:  # 9 states covering every block place and door/light combination order
        robot_obs, scene_obs = C.initial_condition_to_obs(state, scene, sim.block_names)
        sim.reset(robot_obs, scene_obs)
        sim.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        info = sim.get_info()
        assert C.symbolic_state_from_info(info, scene) == state, (scene, state)
        assert C.symbolic_state_from_scene_obs(sim.scene_obs(), scene) == state, (scene, state)
        for task in ("open_drawer", "lift_red_block_table", "push_into_drawer", "turn_on_led"):
            expected = C.task_preconditions_hold(task, state)
            assert C.task_preconditions_hold(task, info, scene) == expected
            assert C.task_preconditions_hold(task, sim.scene_obs(), scene) == expected
    sim.close()


@pytest.mark.parametrize(
    ("index", "seed", "values"),
    [
        (
            0,
            432992106,
            [
                0.22999541,
                -0.11999514,
                1.44187093,
                0.05000009,
                -0.12000018,
                1.4098807,
                0.07034163,
                0.09240447,
                1.56306162,
            ],
        ),
        (
            100,
            3717197060,
            [
                0.05000009,
                -0.12000018,
                1.54772705,
                -0.24085166,
                0.09240447,
                1.55295559,
                0.22999541,
                -0.11999514,
                1.38804133,
            ],
        ),
    ],
)
def test_concrete_states_match_calvins_get_env_state_for_initial_condition(index, seed, values):
    """Reference values from running calvin_agent's get_env_state_for_initial_condition on these states."""
    state = C.initial_scene_states()[index]
    assert C.state_seed(state) == seed
    _, scene_obs = C.initial_condition_to_obs(state, "D", ["block_red", "block_blue", "block_pink"])
    np.testing.assert_allclose(scene_obs[[6, 7, 11, 12, 13, 17, 18, 19, 23]], values, atol=1e-7)


ARTICULATED = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "turn_on_led", "turn_off_led",
               "turn_on_lightbulb", "turn_off_lightbulb")  # fmt: skip


def test_chains_from_a_task_subset_follow_calvins_rules():
    # The 8 articulated tasks span 3 categories (slider, drawer, lights): chains of 3, one task per category,
    # each applicable in turn, from CALVIN's initial states; reproducible from the seed.
    assert C.chain_length(ARTICULATED) == 3 and C.chain_length(None) == 5
    chains = C.sample_chains(192, seed=0, progress=False, tasks=ARTICULATED)  # one per initial state
    assert len(chains) == 192 and chains == C.sample_chains(192, seed=0, progress=False, tasks=ARTICULATED)
    starts = {tuple(s.values()) for s in C.initial_scene_states()}
    for chain in chains:
        assert len(chain.tasks) == 3 and set(chain.tasks) <= set(ARTICULATED)
        assert len({TASK_CATEGORIES[t] for t in chain.tasks}) == 3
        assert C.chain_is_valid(chain.initial_state, chain.tasks)
        assert tuple(chain.initial_state.values()) in starts
    assert len({t for c in chains for t in c.tasks}) == 8  # every task of the subset gets asked
    # all 34 named: the official set itself
    assert C.sample_chains(tasks=TASK_NAMES, progress=False) == C.sample_chains(progress=False)


def test_task_subset_without_a_chain_from_some_state_is_refused():
    # open_drawer alone: the initial states with an open drawer have no chain
    with pytest.raises(ValueError, match=r"no chain of 1 tasks from \['open_drawer'\].*'drawer': 'open'"):
        C.sample_chains(192, progress=False, tasks=["open_drawer"])
    with pytest.raises(ValueError, match="unknown chain task name.*'open_drawr'"):
        C.sample_chains(10, progress=False, tasks=["open_drawr"])
