"""FVD: the I3D network against piergiaj/pytorch-i3d's (fixture), SAME padding, the clip protocol, loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from navwm_cli.metrics import MetricError, testdata
from navwm_cli.metrics.fvd import fvd, i3d_features, i3d_input
from navwm_cli.metrics.i3d import find_i3d_weights, load_i3d, same_padding
from navwm_cli.metrics.testdata import I3D_FILE, clips, random_i3d_state_dict, save_i3d_weights, save_inception_weights

FIXTURE = Path(__file__).parent / "fixtures" / "i3d_reference.json"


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
        x = testdata.i3d_clip_tensor(ref["seed"], k, row["frames"], row["side"])
        with torch.inference_mode():
            trunk = net.trunk(x)  # (1, 1024, t, 1, 1)
            logits = net.logits(trunk)[0].flatten(1).double().numpy()  # (400, t), as forward
        pooled = trunk[0].flatten(1).double().numpy()  # (1024, t)
        assert logits.shape == (400, row["time_positions"]), row["name"]
        np.testing.assert_allclose(logits[: testdata.I3D_HEAD].T, row["logits_head"], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(logits.T @ testdata.i3d_projections(ref["seed"], 400), row["logits_projections"],
                                   rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(pooled.T @ testdata.i3d_projections(ref["seed"], 1024), row["pool_projections"],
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


def _tf1_by_hand(image: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """TF1 resize_bilinear (align_corners=False, half_pixel_centers=False) written out pixel by pixel."""
    in_h, in_w = image.shape
    out = np.zeros((out_h, out_w), np.float32)
    for i in range(out_h):
        y = np.float32(i) * (np.float32(in_h) / np.float32(out_h))
        y0, y1 = int(np.floor(y)), min(int(np.ceil(y)), in_h - 1)
        for j in range(out_w):
            x = np.float32(j) * (np.float32(in_w) / np.float32(out_w))
            x0, x1 = int(np.floor(x)), min(int(np.ceil(x)), in_w - 1)
            fx, fy = np.float32(x - np.floor(x)), np.float32(y - np.floor(y))
            top = image[y0, x0] + (image[y0, x1] - image[y0, x0]) * fx
            bottom = image[y1, x0] + (image[y1, x1] - image[y1, x0]) * fx
            out[i, j] = top + (bottom - top) * fy
    return out


def test_tf1_resize_is_the_original_fvds_resize():
    from navwm_cli.metrics.fvd import tf1_resize_bilinear

    small = torch.tensor([[0.0, 10.0], [20.0, 30.0]])[None, None]
    # output i samples input i * 2 / 4: rows and columns 0, 0.5, 1, 1.5 -> the last pixel repeats
    expected = [[0, 5, 10, 10], [10, 15, 20, 20], [20, 25, 30, 30], [20, 25, 30, 30]]
    assert tf1_resize_bilinear(small, (4, 4))[0, 0].tolist() == expected
    assert tf1_resize_bilinear(torch.tensor([[[[1.0, 2.0, 4.0]]]]), (1, 2))[0, 0, 0].tolist() == [1.0, 3.0]  # 0, 1.5
    image = np.random.default_rng(0).integers(0, 256, (5, 7)).astype(np.float32)
    got = tf1_resize_bilinear(torch.from_numpy(image)[None, None], (224, 224))[0, 0].numpy()
    np.testing.assert_array_equal(got, _tf1_by_hand(image, 224, 224))
    torch_style = F.interpolate(torch.from_numpy(image)[None, None], size=(224, 224), mode="bilinear",
                                align_corners=False)[0, 0].numpy()
    assert np.abs(torch_style - got).max() > 10  # half-pixel centres: a different image


def test_fvd_resizes_like_the_original_by_default(net):
    a = clips(seed=5, n=1, frames=12, size=64)
    x = i3d_input(a)
    frame = torch.from_numpy(a[0, 3]).permute(2, 0, 1)[None].float()  # (1, 3, 64, 64)
    from navwm_cli.metrics.fvd import tf1_resize_bilinear

    torch.testing.assert_close(x[0, :, 3], (2.0 * tf1_resize_bilinear(frame, (224, 224)) / 255.0 - 1.0)[0],
                               rtol=0, atol=0)
    old = i3d_input(a, resize="torch")
    assert old.shape == x.shape and float((old - x).abs().max()) > 0.01
    with pytest.raises(MetricError, match="resize must be one of"):
        i3d_input(a, resize="nearest")
