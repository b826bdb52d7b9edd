"""navwm-vlm: the scorers load tiny random checkpoints offline and score as the models do."""

from __future__ import annotations

import importlib.metadata as md

import numpy as np
import pytest
import torch
from navwm_vlm import BLIPScorer, CLIPScorer, SigLIPScorer, register_scorers
from navwm_vlm.loading import ImageTransform, ModelNotFoundError
from navwm_vlm.testing import IMAGE, TEXT_LEN, imagination, random_frames

from navwm_cli.scoring.base import ScorerError

GOAL = "go to the red sofa"
N, L = 6, 3


def make(kind: str, tiny_models, **options):
    if kind == "blip-itm":
        return BLIPScorer(model_path=tiny_models["blip"], head="itm", device="cpu", **options)
    if kind == "blip-contrastive":
        return BLIPScorer(model_path=tiny_models["blip"], head="contrastive", device="cpu", **options)
    cls = {"siglip": SigLIPScorer, "clip": CLIPScorer}[kind]
    return cls(model_path=tiny_models[kind], device="cpu", **options)


def reference_similarity(kind: str, scorer, frames: np.ndarray) -> np.ndarray:
    """(M,) the model's own similarity of each (IMAGE x IMAGE) frame to GOAL, via its forward()."""
    from transformers import AutoImageProcessor

    model, tok = scorer.backend.model, scorer.backend.tokenizer
    processor = AutoImageProcessor.from_pretrained(scorer.backend.source.location, local_files_only=True)
    pixels = processor(images=list(frames), return_tensors="pt")["pixel_values"]
    with torch.no_grad():
        if kind == "siglip":
            ids = tok([GOAL], padding="max_length", max_length=TEXT_LEN, return_tensors="pt")["input_ids"]
            out = model(input_ids=ids, pixel_values=pixels)
            return ((out.logits_per_text[0] - model.logit_bias) / model.logit_scale.exp()).double().numpy()
        ids = tok([GOAL], return_tensors="pt")
        if kind == "clip":
            out = model(input_ids=ids["input_ids"], attention_mask=ids["attention_mask"], pixel_values=pixels)
            return (out.logits_per_text[0] / model.logit_scale.exp()).double().numpy()
        m = len(frames)
        kw = {"input_ids": ids["input_ids"].expand(m, -1), "attention_mask": ids["attention_mask"].expand(m, -1)}
        if kind == "blip-itm":
            logits = model(pixel_values=pixels, use_itm_head=True, **kw).itm_score
            return (logits[:, 1] - logits[:, 0]).double().numpy()
        return model(pixel_values=pixels, use_itm_head=False, input_ids=ids["input_ids"],
                     attention_mask=ids["attention_mask"]).itm_score[:, 0].double().numpy()


KINDS = ["siglip", "clip", "blip-itm", "blip-contrastive"]


def test_hook_registers_the_three_text_scorers():
    got: list[type] = []
    register_scorers(got.append)
    assert [(c.scorer_id, c.goal_kind) for c in got] == [("siglip", "text"), ("clip", "text"), ("blip", "text")]


def test_installed_plugin_is_loaded_by_navwm():
    try:
        md.distribution("navwm-vlm")
    except md.PackageNotFoundError:
        pytest.skip("navwm-vlm is not installed (pip install -e plugins/navwm-vlm)")
    from navwm_cli import plugins

    plugins.reset()
    try:
        scorers = plugins.get_registry().scorers
        assert {sid: scorers[sid] for sid in ("siglip", "clip", "blip")} == {
            "siglip": SigLIPScorer, "clip": CLIPScorer, "blip": BLIPScorer}
    finally:
        plugins.reset()


@pytest.mark.parametrize("kind", KINDS)
def test_costs_follow_the_models_own_similarity(kind, tiny_models):
    scorer = make(kind, tiny_models)
    rgb = random_frames(N, L)
    sims_ref = reference_similarity(kind, scorer, rgb[:, -1])  # (N,)
    assert np.ptp(sims_ref) > 1e-4, "the candidates must differ for this test to mean anything"
    goal = scorer.encode_goal(GOAL)
    costs = scorer.score(imagination(rgb), goal)
    assert costs.shape == (N,) and np.isfinite(costs).all()
    np.testing.assert_allclose(scorer.similarities(imagination(rgb), goal), sims_ref, rtol=1e-4, atol=1e-5)
    # the paper's cost: 1 - softmax over the candidates, with the model's logit scale
    z = scorer.backend.scale * sims_ref
    expected = 1 - np.exp(z - z.max()) / np.exp(z - z.max()).sum()
    np.testing.assert_allclose(costs, expected, rtol=1e-4, atol=1e-6)
    assert costs.sum() == pytest.approx(N - 1)
    assert np.argmin(costs) == np.argmax(sims_ref)
    assert scorer.batch_relative


@pytest.mark.parametrize("kind", ["siglip", "clip", "blip-contrastive"])
def test_cosine_cost_is_negative_similarity_and_chunk_independent(kind, tiny_models):
    scorer = make(kind, tiny_models, cost="cosine", batch_size=4)
    assert not scorer.batch_relative
    rgb = random_frames(N, L, seed=1)
    goal = scorer.encode_goal(GOAL)
    whole = scorer.score(imagination(rgb), goal)
    np.testing.assert_allclose(whole, -reference_similarity(kind, scorer, rgb[:, -1]), rtol=1e-4, atol=1e-5)
    im = imagination(rgb)
    chunked = np.concatenate([scorer.score(im.take(slice(0, 2)), goal), scorer.score(im.take(slice(2, N)), goal)])
    np.testing.assert_allclose(chunked, whole, rtol=1e-5, atol=1e-6)


def test_blip_match_cost_is_one_minus_match_probability(tiny_models):
    scorer = make("blip-itm", tiny_models, cost="match")
    rgb = random_frames(N, L, seed=2)
    log_odds = reference_similarity("blip-itm", scorer, rgb[:, -1])
    costs = scorer.score(imagination(rgb), scorer.encode_goal(GOAL))
    np.testing.assert_allclose(costs, 1 - 1 / (1 + np.exp(-log_odds)), rtol=1e-4, atol=1e-6)
    assert not scorer.batch_relative


def test_frames_mean_averages_the_per_frame_similarity(tiny_models):
    scorer = make("clip", tiny_models, frames="mean", cost="cosine")
    last = make("clip", tiny_models, frames="last", cost="cosine")
    rgb = random_frames(N, L, seed=3)
    goal = scorer.encode_goal(GOAL)
    per_frame = np.stack([last.score(imagination(rgb[:, t:t + 1]), goal) for t in range(L)], axis=1)  # (N, L)
    np.testing.assert_allclose(scorer.score(imagination(rgb), goal), per_frame.mean(axis=1), rtol=1e-5, atol=1e-6)
    assert not np.allclose(per_frame[:, -1], per_frame.mean(axis=1))


def test_frames_of_another_size_are_resized_like_the_processor(tiny_models):
    """The batched torch transform matches the model's real (PIL) image processor."""
    from transformers import AutoImageProcessor

    for kind in ("clip", "siglip"):
        processor = AutoImageProcessor.from_pretrained(tiny_models[kind], local_files_only=True)
        transform = ImageTransform.from_config(processor.to_dict())
        frames = random_frames(3, 1, size=(48, 64), seed=4)[:, 0]  # (3, 48, 64, 3), not square
        ours = transform(frames, "cpu", torch.float32)
        theirs = processor(images=list(frames), return_tensors="pt")["pixel_values"]
        assert ours.shape == theirs.shape == (3, 3, IMAGE, IMAGE)
        assert (ours - theirs).abs().mean() < 0.03, kind


def test_loads_a_model_id_from_a_populated_cache_offline(fake_hf_cache, tiny_models, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    by_id = CLIPScorer(model_id="navwm-test/tiny-clip", cache_dir=fake_hf_cache, device="cpu", cost="cosine")
    by_path = make("clip", tiny_models, cost="cosine")
    rgb = random_frames(N, L, seed=5)
    np.testing.assert_allclose(by_id.score(imagination(rgb), by_id.encode_goal(GOAL)),
                               by_path.score(imagination(rgb), by_path.encode_goal(GOAL)), rtol=1e-6)


def test_missing_model_id_names_the_id_and_the_cache(tmp_path):
    with pytest.raises(ModelNotFoundError) as err:
        SigLIPScorer(cache_dir=tmp_path / "empty-cache")
    msg = str(err.value)
    assert "google/siglip-base-patch16-224" in msg and str(tmp_path / "empty-cache") in msg
    assert isinstance(err.value, ScorerError)


def test_missing_model_directory_is_named(tmp_path):
    with pytest.raises(ModelNotFoundError, match="does not exist"):
        CLIPScorer(model_path=tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelNotFoundError, match=r"empty has no config\.json"):
        BLIPScorer(model_path=tmp_path / "empty")


def test_bad_options_are_scorer_errors(tiny_models):
    with pytest.raises(ScorerError, match=r"^scorer 'clip': unknown option colour='red'; its options are: model_path,"):
        make("clip", tiny_models, colour="red")
    with pytest.raises(ScorerError, match=r"^scorer 'siglip': option cost=dot is not valid: expected one of softmax, "
                                          r"cosine$"):
        make("siglip", tiny_models, cost="dot")
    with pytest.raises(ScorerError, match=r"^scorer 'siglip': option frames=first is not valid: expected one of last"):
        make("siglip", tiny_models, frames="first")
    with pytest.raises(ScorerError, match="cost=cosine needs head=contrastive"):
        make("blip-itm", tiny_models, cost="cosine")
    with pytest.raises(ScorerError, match=r"^scorer 'clip': option backend=onnx is not valid: expected one of "
                                          r"transformers, open_clip$"):
        make("clip", tiny_models, backend="onnx")
    with pytest.raises(ScorerError, match="option model_name is for backend=open_clip"):
        make("clip", tiny_models, model_name="ViT-B-32")


@pytest.mark.parametrize(("spec", "message"), [
    ("siglip:temperature=abc", "scorer 'siglip': option temperature=abc is not valid: expected a number > 0, or none"),
    ("clip:batch_size=0", "scorer 'clip': option batch_size=0 is not valid: expected an integer >= 1"),
    ("blip:head=both", "scorer 'blip': option head=both is not valid: expected one of itm, contrastive"),
    ("blip:cost=match,frames=all", "scorer 'blip': option frames=all is not valid: expected one of last, mean"),
])
def test_a_bad_spec_value_is_one_error_before_any_model_loads(spec, message):
    from navwm_cli.plugins import get_registry
    from navwm_cli.scoring.spec import build_scorer

    with pytest.raises(ScorerError) as err:  # no model_path: it would fail to load if it got that far
        build_scorer(spec, "text", get_registry().scorers)
    assert str(err.value) == message


def test_the_options_are_typed_and_blip_adds_its_own():
    from navwm_vlm.scorers import VLMOptions

    assert issubclass(SigLIPScorer.Options, VLMOptions) and SigLIPScorer.Options is not CLIPScorer.Options
    assert SigLIPScorer.Options.parse({"temperature": "0.5", "batch_size": "8"}).values()["temperature"] == 0.5
    assert BLIPScorer.Options().head == "itm" and "head" not in CLIPScorer.Options().values()


def test_wrong_goal_kind_is_refused(tiny_models):
    with pytest.raises(ScorerError, match="wants a text goal"):
        make("clip", tiny_models).encode_goal(np.zeros((8, 8, 3), np.uint8))


def test_temperature_overrides_the_model_scale(tiny_models):
    scorer = make("clip", tiny_models, temperature=1e-3)
    rgb = random_frames(N, L, seed=6)
    costs = scorer.score(imagination(rgb), scorer.encode_goal(GOAL))
    assert sorted(np.round(costs, 6)) == [0.0] + [1.0] * (N - 1)  # a near-zero temperature is an argmax


@pytest.mark.parametrize("cls", [SigLIPScorer, CLIPScorer, BLIPScorer])
def test_contract_example_frame_beats_noise_frames(cls, tmp_path):
    """The hooks navwm's shared contract test uses: for_tests() and contract_example()."""
    scorer = cls.for_tests(tmp_path)
    text, frame = cls.contract_example(np.random.default_rng(0), IMAGE, IMAGE)
    noise = np.random.default_rng(1).integers(0, 256, (20, 1, IMAGE, IMAGE, 3), dtype=np.uint8)
    rgb = np.concatenate([np.broadcast_to(frame, (1, 1, *frame.shape)), noise])
    costs = scorer.score(imagination(rgb), scorer.encode_goal(text))
    assert (costs[0] < costs[1:]).all()
