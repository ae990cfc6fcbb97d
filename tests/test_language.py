"""Instruction embeddings (lerobot_spil.language) and the ``spil_language_embedding`` processor step."""

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline, ProcessorStepRegistry

from _spil_helpers import one_thread, tiny_spil_config  # noqa: F401
from lerobot_spil.datasets.schema import NO_INSTRUCTION
from lerobot_spil.language import OBS_LANGUAGE_EMBEDDING, LanguageEmbeddingStep, SentenceEmbedder
from lerobot_spil.policies.spil.processor_spil import make_spil_pre_post_processors

SENTENCES = ["pull the handle to open the drawer", "push the handle to close the drawer"]


def test_default_model_is_offline_384d_and_cached_per_unique_string():
    embedder = SentenceEmbedder()
    out = embedder([SENTENCES[0], SENTENCES[1], SENTENCES[0], NO_INSTRUCTION])
    assert out.shape == (4, 384) and out.dtype == torch.float32
    assert embedder.num_model_calls == 1
    assert torch.equal(out[0], out[2]) and not torch.allclose(out[0], out[1])
    assert torch.equal(out[3], torch.zeros(384))  # play frames: no instruction, no model call
    assert out[0].norm() == pytest.approx(1.0, abs=1e-3)  # all-MiniLM-L6-v2 normalises its embeddings
    embedder(SENTENCES[::-1])
    assert embedder.num_model_calls == 1  # nothing new: served from the cache
    # Similar instructions are closer than unrelated ones (a real sentence model, not a hash).
    more = embedder(["open the drawer", "turn on the light bulb"])
    assert torch.dot(out[0], more[0]) > torch.dot(out[0], more[1])


def test_play_only_batches_never_load_the_model():
    embedder = SentenceEmbedder(model_name_or_path="/nonexistent/model")
    assert torch.equal(embedder([NO_INSTRUCTION] * 3), torch.zeros(3, 384))
    with pytest.raises(ValueError, match="/nonexistent/model"):
        embedder(["open the drawer"])


def test_wrong_embedding_size_is_a_clear_error():
    with pytest.raises(ValueError, match=r"expected \(N, 16\)"):
        SentenceEmbedder(embedding_dim=16)(["open the drawer"])


def test_step_is_registered_and_in_the_spil_preprocessor_with_lerobots_standard_steps():
    assert ProcessorStepRegistry.get("spil_language_embedding") is LanguageEmbeddingStep
    pre, post = make_spil_pre_post_processors(tiny_spil_config(None, language_embedding_dim=384))
    names = [type(s)._registry_name for s in pre.steps]
    assert names == [
        "rename_observations_processor", "to_batch_processor", "spil_language_embedding",
        "device_processor", "normalizer_processor",
    ]  # fmt: skip
    assert [type(s)._registry_name for s in post.steps] == ["unnormalizer_processor", "device_processor"]


def test_pipeline_embeds_tasks_and_round_trips_with_its_cache(tmp_path):
    pre, _ = make_spil_pre_post_processors(tiny_spil_config(None, language_embedding_dim=384))
    batch = {"observation.state": torch.zeros(2, 15), "task": [SENTENCES[0], NO_INSTRUCTION]}
    out = pre(batch)
    emb = out[OBS_LANGUAGE_EMBEDDING]
    assert emb.shape == (2, 384) and out["task"] == batch["task"]
    single = pre({"observation.state": torch.zeros(15), "task": SENTENCES[1]})  # eval: one unbatched frame
    assert single[OBS_LANGUAGE_EMBEDDING].shape == (1, 384)

    pre.save_pretrained(tmp_path)
    loaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename="policy_preprocessor.json",
        # what lerobot-eval passes: overrides address the standard steps by registry name
        overrides={"device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}},
    )
    step = next(s for s in loaded.steps if isinstance(s, LanguageEmbeddingStep))
    assert sorted(step.embedder.cache) == sorted(SENTENCES)
    again = loaded(batch)[OBS_LANGUAGE_EMBEDDING]
    assert torch.equal(again, emb)
    assert step.embedder.num_model_calls == 0  # cached vectors came from the saved state


def test_step_rejects_a_missing_task():
    pre, _ = make_spil_pre_post_processors(tiny_spil_config(None, language_embedding_dim=384))
    with pytest.raises(ValueError, match="complementary_data\\['task'\\]"):
        pre({"observation.state": torch.zeros(1, 15), "task": None})
