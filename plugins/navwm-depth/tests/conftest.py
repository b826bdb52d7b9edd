"""Fixtures: tiny random Depth-Anything checkpoints (navwm_depth.testing)."""

from __future__ import annotations

from pathlib import Path

import pytest
from navwm_depth.testing import build_depth_anything


@pytest.fixture(scope="session")
def tiny_depth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_depth_anything(tmp_path_factory.mktemp("da") / "relative")


@pytest.fixture(scope="session")
def tiny_metric_depth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_depth_anything(tmp_path_factory.mktemp("da") / "metric", metric=True, seed=1)
