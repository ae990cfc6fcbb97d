"""Per-sub-env inference state (``RolloutState``) and SPIL acting in a batch of sub-envs as lerobot-eval runs it:
an instruction change in one sub-env resets that sub-env alone, sub-envs that need a new skill at the same step
share one network pass, and non-finite outputs are reported with the step and the sub-env."""

from unittest import mock

import pytest
import torch

from _spil_helpers import observation, one_thread, save_prior, tiny_spil_config  # noqa: F401
from lerobot_spil.datasets.schema import STATE
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING
from lerobot_spil.policies.rollout_state import NonFiniteOutputError, RolloutState
from lerobot_spil.policies.spil.modeling_spil import SPILPolicy

STEPS = 24
CHANGE = 7  # the step at which sub-env 0 moves on to its next instruction


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    return save_prior(tmp_path_factory.mktemp("prior") / "pretrained_model")


def make_policy(prior_dir, **overrides) -> SPILPolicy:
    torch.manual_seed(0)
    policy = SPILPolicy(tiny_spil_config(prior_dir, plan_sampling="mode", replan_every=10, **overrides))
    return policy.eval()


def env_observation(env: int, step: int, task: str) -> dict:
    """Sub-env ``env``'s observation at ``step``: its own frames and robot state, moving from step to step."""
    obs = observation(task, seed=1000 * env + step)
    obs["observation.state"][:, :3] += 0.01 * torch.tensor([step, env, -step], dtype=torch.float32)
    return obs


def stack(observations: list[dict]) -> dict:
    """The batch lerobot-eval hands the policy for sub-envs with these observations."""
    out = {k: torch.cat([o[k] for o in observations]) for k in observations[0] if k != "task"}
    out["task"] = [t for o in observations for t in o["task"]]
    return out


def env0_task(step: int) -> str:
    return "open the drawer" if step < CHANGE else "push the sliding door to the left side"


ENV1_TASK = "lift the red block from the table"


def run(policy: SPILPolicy, envs: list[int], steps: int = STEPS) -> torch.Tensor:
    """Actions (steps, len(envs), 7) of one rollout of the given sub-envs, batched together."""
    policy.reset()
    actions = []
    for step in range(steps):
        batch = stack([env_observation(e, step, env0_task(step) if e == 0 else ENV1_TASK) for e in envs])
        actions.append(policy.select_action(batch))
    return torch.stack(actions)


def test_an_instruction_change_in_one_sub_env_leaves_the_other_as_if_alone(prior_dir):
    """Batch of 2, sub-env 0 changes instruction at step 7: sub-env 1's actions are those of a batch-1 run with
    its observations and instruction (and sub-env 0's those of its own batch-1 run)."""
    policy = make_policy(prior_dir)
    together = run(policy, [0, 1])
    alone_1, alone_0 = run(policy, [1]), run(policy, [0])
    torch.testing.assert_close(together[:, 1], alone_1[:, 0], rtol=0, atol=1e-5)
    torch.testing.assert_close(together[:, 0], alone_0[:, 0], rtol=0, atol=1e-5)
    # The test can fail: from step 7 on, sub-env 0's actions differ from a run that kept its first instruction.
    policy.reset()
    kept = torch.stack([policy.select_action(env_observation(0, s, "open the drawer")) for s in range(STEPS)])
    assert torch.equal(kept[:CHANGE], alone_0[:CHANGE])
    assert (kept[CHANGE:] - alone_0[CHANGE:]).abs().max() > 1e-3


def test_sub_envs_that_need_a_skill_at_the_same_step_share_one_network_pass(prior_dir):
    """In lock-step the batch of 2 costs as many passes as a batch of 1; after sub-env 0's reset at step 7 each
    pass encodes only the sub-envs whose queue ran dry (N_h = 5, replan every 10 actions)."""
    policy = make_policy(prior_dir)
    n_h = policy.config.skill_horizon
    model = policy.model
    with (
        mock.patch.object(model, "encode_observations", wraps=model.encode_observations) as enc,
        mock.patch.object(model.plan_proposal, "forward", wraps=model.plan_proposal.forward) as plan,
    ):
        run(policy, [0, 1])
    sizes = [call.args[0][STATE].shape[0] for call in enc.call_args_list]
    # Sub-env 0: skills at 0, 5, then 7 (reset), 12, 17, 22; sub-env 1: every 5 steps.
    skill_steps = {0: [0, 5, 7, 12, 17, 22], 1: list(range(0, STEPS, n_h))}
    expected = [sum(s in steps for steps in skill_steps.values()) for s in sorted(set().union(*skill_steps.values()))]
    assert sizes == expected == [2, 2, 1, 1, 1, 1, 1, 1, 1]
    # Plans: both at 0; sub-env 0 at 7 (new instruction) and 17; sub-env 1 at 10 and 20.
    assert [call.args[0].shape[0] for call in plan.call_args_list] == [2, 1, 1, 1, 1]


@pytest.mark.parametrize("latent_plan", [True, False])
def test_without_the_latent_plan_skills_do_not_depend_on_plan_proposal(prior_dir, latent_plan):
    """``latent_plan=False`` (the ablation): other plan proposal weights leave the actions as they were; with the
    plan (the method) they change them."""
    policy = make_policy(prior_dir, latent_plan=latent_plan)
    before = run(policy, [0, 1])
    torch.manual_seed(123)
    for p in policy.model.plan_proposal.parameters():
        p.data.normal_(0.0, 0.5)
    after = run(policy, [0, 1])
    if latent_plan:
        assert (before - after).abs().max() > 1e-3
    else:
        torch.testing.assert_close(before, after, rtol=0, atol=1e-6)


def test_reset_restarts_every_sub_env(prior_dir):
    policy = make_policy(prior_dir)
    first = run(policy, [0, 1])
    policy.select_action(stack([env_observation(0, 0, "open the drawer"), env_observation(1, 0, ENV1_TASK)]))
    assert torch.equal(run(policy, [0, 1]), first)  # run() calls reset(): nothing of the previous rollout is left


def test_a_different_number_of_sub_envs_starts_afresh(prior_dir):
    policy = make_policy(prior_dir)
    alone = run(policy, [1], steps=3)
    policy.reset()
    policy.select_action(stack([env_observation(0, 0, env0_task(0)), env_observation(1, 0, ENV1_TASK)]))
    again = torch.stack([policy.select_action(env_observation(1, s, ENV1_TASK)) for s in range(3)])
    torch.testing.assert_close(again, alone, rtol=0, atol=1e-5)


@pytest.mark.parametrize("rnn", ["gru", "lstm"])
def test_recurrent_selectors_keep_their_hidden_state_per_sub_env(prior_dir, rnn):
    """GRU and LSTM selectors (an LSTM's state is an (h, c) pair) go through the same per-sub-env slots."""
    policy = make_policy(prior_dir, selector_rnn_type=rnn)
    together = run(policy, [0, 1])
    torch.testing.assert_close(together[:, 1], run(policy, [1])[:, 0], rtol=0, atol=1e-5)


def test_predict_action_chunk_advances_every_sub_env_by_one_skill(prior_dir):
    policy = make_policy(prior_dir)
    n_h = policy.config.skill_horizon
    queued = run(policy, [0, 1], steps=2 * n_h)
    policy.reset()
    chunks = [policy.predict_action_chunk(stack([env_observation(e, s, env0_task(s) if e == 0 else ENV1_TASK)
                                                 for e in (0, 1)])) for s in (0, n_h)]  # fmt: skip
    chunked = torch.cat(chunks, dim=1).transpose(0, 1)
    torch.testing.assert_close(chunked[:CHANGE], queued[:CHANGE], rtol=0, atol=1e-6)  # until sub-env 0's change
    torch.testing.assert_close(chunked[:, 1], queued[:, 1], rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------------------- non-finite outputs


def test_nan_weights_are_reported_with_step_and_sub_env(prior_dir):
    """A diverged checkpoint (NaN weights) names the policy, the step, the sub-env and the instruction, instead
    of failing inside torch's Categorical with a dump of NaN tensors."""
    for sampling in ("sample", "mode"):
        policy = make_policy(prior_dir)
        policy.config.plan_sampling = sampling
        with torch.no_grad():
            policy.model.plan_proposal.net[-1].bias.fill_(float("nan"))
        batch = stack([env_observation(0, 0, "open the drawer"), env_observation(1, 0, ENV1_TASK)])
        with pytest.raises(NonFiniteOutputError) as err:
            policy.select_action(batch)
        msg = str(err.value)
        assert "spil produced non-finite values (NaN/inf) in its plan proposal logits at rollout step 0" in msg
        assert "sub-env 0 (step 0 of instruction 'open the drawer')" in msg
        assert f"sub-env 1 (step 0 of instruction {ENV1_TASK!r})" in msg
        assert "its observation is finite, so the weights or the computation produce them" in msg


def test_non_finite_observation_of_one_sub_env_is_named(prior_dir):
    """NaN in sub-env 1's robot state at step 5 reaches only sub-env 1's actions; the error says so."""
    policy = make_policy(prior_dir)
    for step in range(5):
        policy.select_action(stack([env_observation(0, step, "open the drawer"), env_observation(1, step, ENV1_TASK)]))
    bad = env_observation(1, 5, ENV1_TASK)
    bad["observation.state"][0, 4] = float("nan")  # an orientation angle: the skill's frame
    message = r"in its actions at rollout step 5 for sub-env 1 \(step 5 of"
    with pytest.raises(NonFiniteOutputError, match=message) as err:
        policy.select_action(stack([env_observation(0, 5, "open the drawer"), bad]))
    assert "sub-env 0" not in str(err.value)
    assert "the observation already holds non-finite values in ['observation.state']" in str(err.value)


def test_nan_images_are_caught_before_the_plan_distribution(prior_dir):
    policy = make_policy(prior_dir)
    policy.config.plan_sampling = "sample"
    bad = env_observation(0, 0, "open the drawer")
    bad["observation.images.static"][0, :, 3, 3] = float("nan")
    with pytest.raises(NonFiniteOutputError, match="plan proposal logits.*'observation.images.static'"):
        policy.select_action(bad)


# ------------------------------------------------------------------------------------- RolloutState itself


def test_rollout_state_slots_follow_their_sub_envs():
    state = RolloutState()
    assert state.begin_step(["a", "b", "c"]).tolist() == [True, True, True]
    state.put("goal", torch.tensor([[1.0], [2.0], [3.0]]))
    state.put("hidden", torch.arange(12.0).view(2, 3, 2), batch_dim=1)  # (layers, B, H)
    state.put("pair", (torch.ones(1, 2, 4), torch.zeros(1, 2, 4)), envs=[2, 0], batch_dim=1)
    state.end_step()
    assert state.begin_step(["a", "B", "c"]).tolist() == [False, True, False]  # sub-env 1's instruction changed
    assert state.holds("goal").tolist() == [True, False, True]
    assert state.holds("goal", [2, 1]).tolist() == [True, False]
    assert state.get("goal", [2, 1]).tolist() == [[3.0], [0.0]]  # sub-env 1 reads as zeros now
    assert state.get("goal", [1]) is None
    assert torch.equal(state.get("hidden", [0, 2]), torch.arange(12.0).view(2, 3, 2)[:, [0, 2]])
    assert state.holds("pair").tolist() == [True, False, True]
    assert torch.equal(state.get("pair", torch.tensor([False, False, True]))[0], torch.ones(1, 1, 4))
    assert state.task_steps.tolist() == [1, 0, 1] and state.rollout_step == 1
    held = state.get("goal")
    state.put("goal", torch.tensor([[9.0]]), envs=[1])
    assert held.tolist() == [[1.0], [0.0], [3.0]]  # a value handed out earlier is never written into
    assert state.get("goal").tolist() == [[1.0], [9.0], [3.0]]
    with pytest.raises(ValueError, match="expected one per sub-env given"):
        state.put("goal", torch.zeros(2, 1), envs=[0])
    assert state.begin_step(["a", "b"]).tolist() == [True, True]  # another batch size: all start afresh
    assert state.get("goal") is None and state.rollout_step == 1


def test_rollout_state_counts_steps_since_events_per_sub_env():
    state = RolloutState()
    state.begin_step(["a", "b"])
    assert state.steps_since("plan").tolist() == [-1, -1]  # never marked
    state.mark("plan")
    for _ in range(3):
        state.end_step()
        state.begin_step(["a", "b"])
    state.mark("plan", [1])
    assert state.steps_since("plan").tolist() == [3, 0]
    state.end_step(5)  # a whole chunk handed out at once
    state.begin_step(["a2", "b"])
    assert state.steps_since("plan").tolist() == [-1, 5] and state.task_steps.tolist() == [0, 8]


def test_rollout_state_queues_actions_per_sub_env():
    state = RolloutState()
    state.begin_step(["x", "y"])
    assert state.envs_needing_actions().tolist() == [0, 1]
    state.push_actions([0, 1], torch.arange(12.0).view(2, 3, 2))
    assert state.pop_actions().tolist() == [[0.0, 1.0], [6.0, 7.0]]
    state.end_step()
    state.begin_step(["x2", "y"])  # sub-env 0 reset: its queue is empty, sub-env 1 keeps its two actions
    assert state.queued().tolist() == [0, 2] and state.envs_needing_actions().tolist() == [0]
    state.push_actions([0], torch.full((1, 3, 2), -1.0))
    assert state.pop_actions().tolist() == [[-1.0, -1.0], [8.0, 9.0]]
    with pytest.raises(RuntimeError, match="still hold queued actions"):
        state.push_actions([1], torch.zeros(1, 3, 2))
    state.pop_actions()
    with pytest.raises(RuntimeError, match=r"queues of sub-envs \[1\] are empty"):
        state.pop_actions()


def test_language_embedding_rows_follow_the_sub_envs(prior_dir):
    """Each sub-env's latent goal comes from its own row of the instruction embeddings."""
    policy = make_policy(prior_dir)
    batch = stack([env_observation(0, 0, "open the drawer"), env_observation(1, 0, ENV1_TASK)])
    policy.select_action(batch)
    goals = policy._rollout.get("goal")
    expected = policy.model.language_goal_encoder(batch[OBS_LANGUAGE_EMBEDDING])
    torch.testing.assert_close(goals, expected, rtol=0, atol=1e-6)
