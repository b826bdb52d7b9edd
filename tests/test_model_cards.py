"""Every shipped model's README is a model card in the Hugging Face form: YAML metadata (license,
datasets, metrics) first, then intended use, limitations, training (its command) and evaluation."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

ASSETS = Path(__file__).resolve().parents[1] / "navwm_cli" / "assets"
CARDS = sorted(ASSETS.glob("*/README.md"))
HISTORY = ("replaces", "replaced", "since 20", "the old ", "session", "issue ", "checkout")


def front_matter(text: str) -> dict:
    assert text.startswith("---\n"), "a model card starts with its YAML metadata"
    return yaml.safe_load(text.split("---\n", 2)[1])


@pytest.mark.parametrize("card", CARDS, ids=lambda p: p.parent.name)
def test_a_model_card_has_its_metadata_and_sections(card):
    text = card.read_text(encoding="utf-8")
    meta = front_matter(text)
    assert meta["license"] == "mit" and meta["library_name"] == "navwm"
    assert meta["datasets"] and meta["metrics"] and meta["tags"]
    for section in ("## Intended use", "## Limitations", "## Training"):
        assert f"\n{section}" in text, f"{card.parent.name}: no {section!r} section"
    assert "navwm " in text.split("## Training", 1)[1], "the training section gives the command"
    assert "## Evaluation" in text or "Closed loop" in text
    lowered = text.lower()
    assert not [w for w in HISTORY if w in lowered], f"{card.parent.name}: words about how it came to be"


def test_every_shipped_model_has_a_card():
    assert {p.parent.name for p in CARDS} == {p.name for p in ASSETS.iterdir() if p.is_dir()}
    assert len(CARDS) >= 6
