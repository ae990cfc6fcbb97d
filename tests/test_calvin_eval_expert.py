"""The evaluation loop with real motion: the scripted expert acts through CalvinEnv.step on chains, and the env's
oracle and chain bookkeeping count the subtasks it really does (no state is set by hand here)."""

import numpy as np
import pytest

from lerobot_spil.envs.calvin.chains import Chain, chain_is_valid
from lerobot_spil.envs.calvin.env import CalvinEnv

STATE = {"led": 0, "lightbulb": 0, "slider": "right", "drawer": "closed", "red_block": "table",
         "blue_block": "slider_left", "pink_block": "slider_right", "grasped": 0}  # fmt: skip
CHAIN = Chain(STATE, ("open_drawer", "move_slider_left", "turn_on_led", "lift_red_block_table", "place_in_drawer"))


def drive_with_expert(env: CalvinEnv, seed: int = 0) -> tuple[float, list[str], list[str]]:
    """One episode: the expert plans each current subtask; idles (gripper kept) if its plan ends early."""
    from lerobot_spil.envs.calvin.expert import ScriptedExpert, TaskNotFeasible

    env.reset(seed=seed)
    expert = ScriptedExpert(env.sim, seed=seed)
    total, instructions, done = 0.0, [env.task_description], False
    while not done:
        expert.reset()
        reward = 0.0
        try:
            for action in expert.plan(env.current_subtask):
                _, reward, term, trunc, info = env.step(action)
                done = term or trunc
                if reward or done:
                    break
        except TaskNotFeasible:
            pass
        while not (reward or done):
            _, reward, term, trunc, info = env.step(np.array([0, 0, 0, 0, 0, 0, expert._gripper_cmd()]))
            done = term or trunc
        total += reward
        if reward and not done:
            instructions.append(env.task_description)
    return total, instructions, info["episode_tasks"]


@pytest.mark.slow
def test_expert_chain_is_counted_subtask_by_subtask():
    assert chain_is_valid(CHAIN.initial_state, CHAIN.tasks)
    env = CalvinEnv(chains=[CHAIN])
    try:
        total, instructions, tasks = drive_with_expert(env)
    finally:
        env.close()
    # the expert opens the drawer, slides the door, presses the button and lifts the block in this scene
    assert total >= 4, f"expert completed only {total} of {tasks}"
    # the instruction moved on after each completed subtask, to the next task's evaluation sentence
    n = min(int(total) + 1, len(tasks))
    assert instructions == [env.instructions.first(t) for t in tasks[:n]]
