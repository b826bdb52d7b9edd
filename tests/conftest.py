"""Shared fixtures: tiny datasets and isolated plugin state."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# The suite runs in two pytest-xdist workers (`-n 2` in pyproject.toml). Each gets its share of the
# cores for torch's threads (and passes it to the CLI subprocesses it starts): more threads than
# cores make them fight. Set before any test module imports torch; OMP_NUM_THREADS, if given, wins.
if "PYTEST_XDIST_WORKER" in os.environ and "OMP_NUM_THREADS" not in os.environ:
    _workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    os.environ["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // _workers))


@pytest.fixture(autouse=True)
def _fresh_plugins():
    """Every test starts with no plugins loaded, so environment changes take effect."""
    from navwm_cli import plugins

    plugins.reset()
    yield
    plugins.reset()


def make_poses(T: int, seed: int = 0) -> np.ndarray:
    """A smooth (T, 3) trajectory: forward at 0.125 m/step while turning slowly."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.1, T))
    xy = np.cumsum(0.125 * np.stack([np.cos(yaw), np.sin(yaw)], axis=1), axis=0)
    return np.concatenate([xy, yaw[:, None]], axis=1)


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory):
    """6 real trajectories of apartment-7 at 32 px, collected by the simulator's expert (with its detours).

    Shared by the tests that need real geometry (the warp baseline, the geometric prior): random
    pixels cannot tell a model that follows its actions from one that does not.
    """
    from navwm_cli.config import load_config
    from navwm_cli.data.collect import collect

    root = tmp_path_factory.mktemp("sim") / "apartment-7"
    cfg = load_config(None, ["robot.image_size=32", "collect.trajectories=6", "collect.workers=0",
                             "collect.min_steps=30", "collect.test_fraction=0.34"])
    collect(["apartment-7"], root, cfg)
    return root


@pytest.fixture
def tiny_dataset(tmp_path):
    """A 3-trajectory GNM dataset (no simulator), with splits and dataset.yaml."""
    from navwm_cli.data import format as fmt

    root = tmp_path / "ds"
    rng = np.random.default_rng(0)
    names = []
    for k, T in enumerate((20, 25, 30)):
        rgb = rng.integers(0, 255, (T, 16, 16, 3), dtype=np.uint8)
        depth = rng.uniform(0.2, 5.0, (T, 16, 16)).astype(np.float32)
        name = f"traj_{k:05d}"
        fmt.write_trajectory(root, name, rgb, make_poses(T, k), depth, {"k": k})
        names.append(name)
    fmt.DatasetInfo(fps=4.0, metric_waypoint_spacing=0.125, image_size=[16, 16], source="test").write(root)
    fmt.write_splits(root, {"train": names[:2], "test": names[2:]})
    return root
