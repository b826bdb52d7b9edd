import numpy as np
import pytest

from navwm_cli.config import DataSection
from navwm_cli.data.windows import WindowDataset, random_offsets, relative_actions
from navwm_cli.errors import DataError


def test_relative_actions_in_the_current_frame():
    # robot at (1, 1) facing +y; a point 2 m further along +y is 2 m straight ahead
    poses = np.array([[1.0, 1.0, np.pi / 2], [1.0, 3.0, np.pi / 2], [0.0, 1.0, np.pi]])
    a = relative_actions(poses, 0, np.array([1, 2]))
    np.testing.assert_allclose(a[0], [2, 0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(a[1], [0, 1, 0, 1], atol=1e-6)  # 1 m to the left, turned +90 deg
    np.testing.assert_allclose(relative_actions(poses, 0, np.array([1]), scale=0.5)[0, :2], [4, 0], atol=1e-6)


def test_uniform_windows(tiny_dataset):
    ds = WindowDataset([tiny_dataset], "train", DataSection(context=2, horizon=11, stride=1))
    # trajectories of 20 and 25 frames: t in [1, T - 12]
    assert len(ds) == (20 - 12) + (25 - 12)
    item = ds[0]
    assert item["frames"].shape == (13, 16, 16, 3) and item["frames"].dtype == np.uint8
    assert item["actions"].shape == (11, 4)
    assert item["offsets"].tolist() == list(range(1, 12))
    assert item["t"] == 1
    np.testing.assert_allclose(np.hypot(item["actions"][:, 2], item["actions"][:, 3]), 1, atol=1e-5)


def test_random_offsets_follow_the_paper():
    rng = np.random.default_rng(0)
    lasts = []
    for _ in range(300):
        off = random_offsets(rng, 11, 20)
        assert len(off) == 11 and np.all(np.diff(off) > 0) and off[0] >= 1 and 11 <= off[-1] <= 20
        lasts.append(off[-1])
    assert set(lasts) == set(range(11, 21))  # the final frame is drawn over the whole range


def test_random_windows_are_seeded_and_clipped(tiny_dataset):
    cfg = DataSection(sampling="random", max_offset=20)
    ds = WindowDataset([tiny_dataset], None, cfg, seed=3, with_depth=True)
    T_of = {k: len(t.poses) for k, t in enumerate(ds.trajs)}
    for i in range(0, len(ds), 7):
        k, t = ds.index[i]
        assert t + ds.offsets(i)[-1] <= T_of[k] - 1
    assert ds.offsets(5).tolist() == ds.offsets(5).tolist()
    ds2 = WindowDataset([tiny_dataset], None, cfg, seed=3)
    assert ds2.offsets(5).tolist() == ds.offsets(5).tolist()
    ds2.set_epoch(1)
    assert any(ds2.offsets(i).tolist() != ds.offsets(i).tolist() for i in range(10))
    assert ds[0]["depth"].shape == (12, 16, 16)


def test_normalize_uses_metric_spacing(tiny_dataset):
    plain = WindowDataset([tiny_dataset], "train", DataSection())
    norm = WindowDataset([tiny_dataset], "train", DataSection(normalize=True))
    np.testing.assert_allclose(norm[3]["actions"][:, :2] * 0.125, plain[3]["actions"][:, :2], rtol=1e-5)


def test_too_short_is_a_clear_error(tiny_dataset):
    with pytest.raises(DataError, match="no windows of 1 context \\+ 40 future frames"):
        WindowDataset([tiny_dataset], "train", DataSection(horizon=40, max_offset=40))
