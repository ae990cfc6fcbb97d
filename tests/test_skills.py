"""Base-skill labelling, eq. 1, on hand-computed windows — the paper's soft variant and the original code's."""

import pytest
import torch

from lerobot_spil.skills import BASE_SKILLS, label_base_skills


def window(*steps: list[float]) -> torch.Tensor:
    return torch.tensor([steps], dtype=torch.float32)  # (1, T, 7)


# t0: translation |(0.3, 0.4, 0)| = 0.5; t1: rotation |(0.1, 0, 0)| = 0.1; t2: gripper 1 → -1 (change 2).
MIXED = window([0.3, 0.4, 0, 0, 0, 0, 1], [0, 0, 0, 0.1, 0, 0, 1], [0, 0, 0, 0, 0, 0, -1])


def test_base_skill_order_is_the_papers():
    assert BASE_SKILLS == ("translation", "rotation", "grasp")


def test_paper_variant_soft_probabilities_by_hand():
    # w·mass = (1.4·0.5, 3.0·0.1, 0.75·2) = (0.7, 0.3, 1.5); total 2.5.
    p = label_base_skills(MIXED)
    torch.testing.assert_close(p, torch.tensor([[0.28, 0.12, 0.60]]))


def test_paper_variant_literal_gripper_magnitude():
    # grasp mass = 0.75 · (|1| + |1| + |-1|) = 2.25; total 3.25.
    p = label_base_skills(MIXED, gripper_measure="magnitude")
    torch.testing.assert_close(p, torch.tensor([[0.7, 0.3, 2.25]]) / 3.25)


def test_paper_variant_sums_per_step_magnitudes_code_variant_norms_the_energy():
    # Translation split over two steps along different axes, then a rotation of norm 0.5.
    x = window([0.3, 0, 0, 0, 0, 0, 1], [0, 0.4, 0, 0, 0, 0, 1], [0, 0, 0, 0.3, 0, 0.4, 1])
    # paper: trans 1.4·(0.3 + 0.4) = 0.98, rot 3.0·0.5 = 1.5 → rotation 1.5/2.48.
    torch.testing.assert_close(label_base_skills(x), torch.tensor([[0.98, 1.5, 0.0]]) / 2.48)
    # code: trans ‖(0.3, 0.4, 0)‖/1.4 = 0.357, rot 0.5/3.0 = 0.167 → translation (weights are divisors).
    torch.testing.assert_close(label_base_skills(x, variant="code"), torch.tensor([[1.0, 0.0, 0.0]]))


def test_code_variant_hard_labels_by_hand():
    # trans 0.5/1.4 = 0.357, rot 0.1/3 = 0.033 < eps → -1, grasp 2/0.75 = 2.67 → grasp.
    assert label_base_skills(MIXED, variant="code").tolist() == [[0.0, 0.0, 1.0]]
    # A large rotation wins: rot ‖(1.0, 0.5, 0) + (1.0, 0, 0)‖ / 3 = 0.69 > trans 0.3/1.4 = 0.21.
    x = window([0.3, 0, 0, 1.0, 0.5, 0, 1], [0, 0, 0, 1.0, 0, 0, 1])
    assert label_base_skills(x, variant="code").tolist() == [[0.0, 1.0, 0.0]]


def test_code_variant_suppresses_tiny_rotations():
    # Only a rotation of energy 0.1/3 = 0.033: below eps it scores -1 and the tie (0, 0) goes to translation.
    x = window([0, 0, 0, 0.1, 0, 0, 1], [0, 0, 0, 0, 0, 0, 1])
    assert label_base_skills(x, variant="code").tolist() == [[1.0, 0.0, 0.0]]
    assert label_base_skills(x, variant="code", rotation_eps=0.0).tolist() == [[0.0, 1.0, 0.0]]
    # The paper's variant has no suppression: the window is pure rotation.
    torch.testing.assert_close(label_base_skills(x), torch.tensor([[0.0, 1.0, 0.0]]))


def test_magic_weights_are_config_values():
    # With equal weights the MIXED masses are (0.5, 0.1, 2) → total 2.6.
    p = label_base_skills(MIXED, weights=(1.0, 1.0, 1.0))
    torch.testing.assert_close(p, torch.tensor([[0.5, 0.1, 2.0]]) / 2.6)


def test_padded_steps_are_ignored_by_both_variants():
    # The last step is padding with a large translation and a gripper flip; unpadded, both would change.
    x = torch.cat([MIXED[:, :2], window([5, 5, 5, 0, 0, 0, -1])], dim=1)
    is_pad = torch.tensor([[False, False, True]])
    # Without the padded step: masses (0.7, 0.3, 0) → (0.7, 0.3, 0).
    torch.testing.assert_close(label_base_skills(x, is_pad), torch.tensor([[0.7, 0.3, 0.0]]))
    assert label_base_skills(x, is_pad, variant="code").tolist() == [[1.0, 0.0, 0.0]]
    assert label_base_skills(x, variant="code").tolist() == [[1.0, 0.0, 0.0]]
    assert label_base_skills(x)[0, 0] > 0.7  # unmasked, the padded translation dominates


def test_motionless_window_is_uniform_for_the_paper_variant():
    x = torch.zeros(2, 5, 7)
    x[..., 6] = 1.0
    torch.testing.assert_close(label_base_skills(x), torch.full((2, 3), 1 / 3))


def test_batched_leading_dims_and_rows_sum_to_one():
    x = torch.rand(4, 3, 5, 7) * 2 - 1
    p = label_base_skills(x)
    assert p.shape == (4, 3, 3)
    torch.testing.assert_close(p.sum(-1), torch.ones(4, 3))
    torch.testing.assert_close(p[2, 1], label_base_skills(x[2, 1][None])[0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"variant": "soft"}, "label variant"),
        ({"gripper_measure": "abs"}, "gripper_measure"),
        ({"weights": (1.0, -1.0, 1.0)}, "positive"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        label_base_skills(MIXED, **kwargs)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"\(\.\.\., T, 7\)"):
        label_base_skills(torch.zeros(2, 5, 6))
    with pytest.raises(ValueError, match="is_pad"):
        label_base_skills(MIXED, torch.zeros(1, 4, dtype=torch.bool))
