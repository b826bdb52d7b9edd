"""Fixtures: tiny random checkpoints (navwm_vlm.testing), a fake Hugging Face cache, test frames."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from navwm_vlm.testing import KINDS, build


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("vlm")
    return {kind: build(kind, root / kind) for kind in KINDS}


@pytest.fixture(scope="session")
def fake_hf_cache(tmp_path_factory: pytest.TempPathFactory, tiny_models: dict[str, Path]) -> Path:
    """A Hugging Face hub cache holding the tiny CLIP as ``navwm-test/tiny-clip``."""
    cache = tmp_path_factory.mktemp("hf") / "hub"
    repo = cache / "models--navwm-test--tiny-clip"
    commit = "0123456789abcdef0123456789abcdef01234567"
    shutil.copytree(tiny_models["clip"], repo / "snapshots" / commit)
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    return cache
