"""FVD: the I3D network against piergiaj/pytorch-i3d's (fixture), SAME padding, the clip protocol, loading."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from navwm_cli.metrics import MetricError
from navwm_cli.metrics.fvd import fvd, i3d_features, i3d_input
from navwm_cli.metrics.i3d import find_i3d_weights, load_i3d, same_padding
from navwm_cli.metrics.testdata import I3D_FILE, clips, random_i3d_state_dict, save_i3d_weights, save_inception_weights

FIXTURE = Path(__file__).parent / "fixtures" / "i3d_reference.json"
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import i3d_reference  # noqa: E402  (the script that wrote the fixture: same clips and projections)

from navwm_cli.metrics import testdata  # noqa: E402


@pytest.fixture(scope="module")
def ref():
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def net(ref, tmp_path_factory):
    """Stand-in weights in the rgb_imagenet.pt layout, through the real loader."""
    return load_i3d(save_i3d_weights(tmp_path_factory.mktemp("i3d"), seed=ref["seed"]))


def test_same_padding_hand_checked():
    # TF SAME: total = max(k - s, 0) if n % s == 0 else max(k - n % s, 0); the larger half after
    assert same_padding((12, 224, 224), (7, 7, 7), (2, 2, 2)) == (2, 3, 2, 3, 2, 3)
    assert same_padding((3, 14, 14), (3, 3, 3), (2, 2, 2)) == (0, 1, 0, 1, 1, 1)  # odd: 3 % 2 = 1 -> pad 2
    assert same_padding((6, 25, 25), (1, 3, 3), (1, 2, 2)) == (1, 1, 1, 1, 0, 0)
    assert same_padding((5, 7, 7), (1, 1, 1), (1, 1, 1)) == (0, 0, 0, 0, 0, 0)


def test_network_equals_pytorch_i3d(ref, net):
    """Logits per time step and pooled features of piergiaj's InceptionI3d on the same weights and clips."""
    for k, row in enumerate(ref["clips"]):
        x = i3d_reference.clip_tensor(testdata, ref["seed"], k, row["frames"], row["side"])
        with torch.inference_mode():
            trunk = net.trunk(x)  # (1, 1024, t, 1, 1)
            logits = net.logits(trunk)[0].flatten(1).double().numpy()  # (400, t), as forward
        pooled = trunk[0].flatten(1).double().numpy()  # (1024, t)
        assert logits.shape == (400, row["time_positions"]), row["name"]
        np.testing.assert_allclose(logits[: i3d_reference.HEAD].T, row["logits_head"], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(logits.T @ i3d_reference.projections(ref["seed"], 400), row["logits_projections"],
                                   rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(pooled.T @ i3d_reference.projections(ref["seed"], 1024), row["pool_projections"],
                                   rtol=1e-4, atol=1e-4)


def test_fvd_protocol_on_small_clips(net):
    """12-frame 64-px clips are resized to 224 and scaled to [-1, 1]; FVD is 0 for a set against itself."""
    a, b = clips(seed=5, n=2, frames=12, size=64), clips(seed=6, n=2, frames=12, size=64)
    x = i3d_input(a[:1])
    assert x.shape == (1, 3, 12, 224, 224) and -1.0 <= float(x.min()) < float(x.max()) <= 1.0 + 1e-6
    assert float(x[0, :, 0, 0, 0].mul(127.5).add(127.5).sub(torch.from_numpy(a[0, 0, 0, 0]).float()).abs().max()) < 1e-3
    fa, fb = i3d_features(a, net, batch_size=1), i3d_features(b, net)
    assert fa.shape == (2, 400) and i3d_features(a[:1], net, kind="pool").shape == (1, 1024)
    with torch.inference_mode():
        np.testing.assert_allclose(fa[0], net(x)[0, :, 0].double().numpy(), rtol=1e-5)  # one time position
    assert fvd(fa, fa) == pytest.approx(0.0, abs=1e-8)
    assert fvd(fa, fb) > 1.0 and fvd(fa, fb) == pytest.approx(fvd(fb, fa), rel=1e-9)


def test_bad_clips_are_one_clear_error(net):
    with pytest.raises(MetricError, match="T >= 9"):
        i3d_input(np.zeros((1, 8, 64, 64, 3), np.uint8))
    with pytest.raises(MetricError, match="uint8 clips"):
        i3d_input(np.zeros((1, 12, 64, 64, 3), np.float32))
    with pytest.raises(MetricError, match="kind must be one of"):
        net.features(torch.zeros(1, 3, 12, 224, 224), kind="softmax")


def test_missing_or_wrong_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    with pytest.raises(MetricError) as exc:
        load_i3d()
    assert str(tmp_path / "torch" / "hub" / "checkpoints" / I3D_FILE) in str(exc.value) and "--i3d" in str(exc.value)
    wrong = save_inception_weights(tmp_path / "inception")  # a real-layout file of another network
    with pytest.raises(MetricError, match="is not a piergiaj/pytorch-i3d InceptionI3d"):
        load_i3d(wrong)
    sd = random_i3d_state_dict(classes=157)  # the Charades fine-tune: not the Kinetics-400 network
    torch.save(sd, tmp_path / "charades.pt")
    with pytest.raises(MetricError, match=r"logits.conv3d.weight has shape \(157, 1024, 1, 1, 1\)"):
        load_i3d(tmp_path / "charades.pt")
    assert find_i3d_weights(tmp_path / "charades.pt") == tmp_path / "charades.pt"
