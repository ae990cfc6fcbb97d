"""lerobot-spil-viz-skills: encodes a dataset's windows with a prior and draws the latent space as a PNG."""

import numpy as np
import pytest
from lerobot.configs import FeatureType, PolicyFeature
from PIL import Image

from _synthetic import make_synthetic_play_dataset
from lerobot_spil.policies.skill_prior.configuration_skill_prior import SkillPriorConfig
from lerobot_spil.policies.skill_prior.modeling_skill_prior import SkillPriorPolicy
from lerobot_spil.policies.skill_prior.viz_skills import SKILL_COLORS, main, visualize_skills


@pytest.fixture(scope="module")
def prior_and_dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viz_skills")
    root = tmp / "dataset"
    make_synthetic_play_dataset(root, "local/viz", num_episodes=3, episode_len=30, segment_len=5, seed=1)
    config = SkillPriorConfig(encoder_hidden_dim=16, decoder_hidden_dim=16, locator_hidden_dim=8, device="cpu")
    config.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (15,))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    SkillPriorPolicy(config).save_pretrained(tmp / "prior")
    return tmp / "prior", root, tmp


def _has_colour(pixels: np.ndarray, hex_colour: str, tol: int = 40) -> bool:
    rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return bool((np.abs(pixels[..., :3].astype(int) - rgb).max(-1) < tol).any())


@pytest.mark.parametrize("method", ["pca", "tsne"])
def test_png_has_the_requested_size_and_all_three_skills(prior_and_dataset, method):
    prior, root, tmp = prior_and_dataset
    out = tmp / f"space_{method}.png"
    written = visualize_skills([
        f"--policy.path={prior}", f"--dataset.root={root}", "--dataset.repo_id=local/viz",
        f"--output={out}", f"--method={method}", "--width=5", "--height=4", "--dpi=50", "--tsne_iterations=250",
    ])  # fmt: skip
    assert written == out and out.is_file()
    image = Image.open(out)
    assert image.format == "PNG" and image.size == (250, 200)
    pixels = np.asarray(image.convert("RGB"))
    for name, colour in SKILL_COLORS.items():
        assert _has_colour(pixels, colour), f"no {name} point drawn"


def test_episode_selection_and_bad_flags(prior_and_dataset, capsys):
    prior, root, tmp = prior_and_dataset
    out = tmp / "ep0.png"
    status = main([f"--policy.path={prior}", f"--dataset.root={root}", f"--output={out}", "--method=pca",
                   "--dataset.repo_id=local/viz", "--dataset.episodes=[0]"])  # fmt: skip
    assert status == 0  # the console script exits with this status
    assert out.is_file()
    with pytest.raises(SystemExit):
        main([f"--policy.path={prior}", f"--dataset.root={root}", "--dataset.episodes=zero"])
    with pytest.raises(SystemExit):
        main([f"--dataset.root={root}"])  # --policy.path is required
    assert "--policy.path" in capsys.readouterr().err
