"""The optional open_clip backend; skipped where open_clip_torch (and so torchvision) is absent."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from navwm_vlm import CLIPScorer
from navwm_vlm.loading import ModelNotFoundError
from navwm_vlm.testing import imagination, random_frames

open_clip = pytest.importorskip("open_clip", reason="open_clip_torch is not installed (it needs torchvision)")

TINY = {
    "embed_dim": 8,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 16, "head_width": 8, "patch_size": 8},
    "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 16, "heads": 2, "layers": 1},
}


@pytest.fixture(scope="module")
def tiny_open_clip(tmp_path_factory):
    root = tmp_path_factory.mktemp("open_clip")
    (root / "navwm-tiny-clip.json").write_text(json.dumps(TINY))
    open_clip.add_model_config(root / "navwm-tiny-clip.json")
    torch.manual_seed(0)
    model = open_clip.create_model("navwm-tiny-clip")
    folder = root / "checkpoint"
    folder.mkdir()
    torch.save(model.state_dict(), folder / "open_clip_pytorch_model.bin")
    return folder


def test_open_clip_backend_scores_like_the_model(tiny_open_clip):
    scorer = CLIPScorer(backend="open_clip", model_name="navwm-tiny-clip", model_path=tiny_open_clip,
                        device="cpu", cost="cosine")
    rgb = random_frames(5, 2)
    costs = scorer.score(imagination(rgb), scorer.encode_goal("go to the red sofa"))
    assert costs.shape == (5,) and np.isfinite(costs).all()
    model = scorer.backend.model
    from PIL import Image

    with torch.no_grad():
        img = model.encode_image(torch.stack([scorer.backend.preprocess(Image.fromarray(f)) for f in rgb[:, -1]]))
        txt = model.encode_text(open_clip.get_tokenizer("navwm-tiny-clip")(["go to the red sofa"]))
    expected = -torch.nn.functional.cosine_similarity(img, txt).double().numpy()
    np.testing.assert_allclose(costs, expected, rtol=1e-4, atol=1e-5)
    assert np.ptp(expected) > 1e-5


def test_open_clip_backend_names_a_missing_checkpoint(tmp_path):
    with pytest.raises(ModelNotFoundError, match="has none of"):
        CLIPScorer(backend="open_clip", model_name="ViT-B-32", model_path=tmp_path)
