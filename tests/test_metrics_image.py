"""Per-frame metrics: PSNR and SSIM against hand-computed values, LPIPS against the lpips package's."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from navwm_cli.metrics import MetricError
from navwm_cli.metrics.image import lpips, psnr, ssim
from navwm_cli.scoring.lpips import load_lpips
from navwm_cli.scoring.lpips_testdata import image_pairs, save_lpips_weights

LPIPS_FIXTURE = Path(__file__).parent / "fixtures" / "lpips_reference.json"


def _const(value: int, shape: tuple[int, ...] = (2, 3, 32, 32, 3)) -> np.ndarray:
    return np.full(shape, value, dtype=np.uint8)


def test_pooled_psnr_is_of_the_mean_error_so_exact_copies_do_not_dominate():
    from navwm_cli.metrics.image import pooled_psnr

    a = np.zeros((2, 3, 8, 8, 3), np.uint8)
    b = a.copy()
    b[1] += 20  # window 1 off by 20 everywhere, window 0 exact
    got = pooled_psnr(b, a)
    assert got.shape == (3,)
    np.testing.assert_allclose(got, 10 * math.log10(255**2 / (400 / 2)))
    assert psnr(b, a).mean() > 80  # the mean of per-window PSNRs: swamped by the exact window's 148 dB


def test_psnr_hand_computed_and_reexported():
    a = np.random.default_rng(0).integers(0, 200, (2, 3, 16, 16, 3)).astype(np.uint8)
    got = psnr(a + 10, a)  # every pixel off by 10: MSE = 100
    assert got.shape == (2, 3)
    np.testing.assert_allclose(got, 10 * math.log10(255**2 / 100))
    b = a.copy()
    b[0, 0, 0, 0, 0] += 51  # one pixel of one frame off by 51
    assert psnr(b, a)[0, 0] == pytest.approx(10 * math.log10(255**2 / (51**2 / (16 * 16 * 3))))
    assert psnr(b, a)[1, 2] == pytest.approx(10 * math.log10(255**2 / 1e-10))  # identical frames: capped, finite

    from navwm_cli.evaluation import generation, imagine

    assert generation.psnr is psnr and imagine.psnr is psnr  # old imports keep working


def test_ssim_of_constant_images_is_the_luminance_term():
    """Flat images have no contrast or structure: SSIM = (2 mx my + C1) / (mx^2 + my^2 + C1)."""
    got = ssim(_const(128), _const(64))
    mx, my, c1 = 128 / 255, 64 / 255, 0.01**2
    assert got.shape == (2, 3)
    np.testing.assert_allclose(got, (2 * mx * my + c1) / (mx**2 + my**2 + c1), rtol=1e-5)
    np.testing.assert_allclose(ssim(_const(77), _const(77)), 1.0, atol=2e-4)  # float32 variances of flat images


def test_ssim_falls_with_noise_and_is_symmetric():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (4, 48, 48, 3)).astype(np.uint8)
    noisy = [np.clip(a + rng.normal(0, s, a.shape), 0, 255).astype(np.uint8) for s in (5, 20, 60)]
    s = [float(ssim(n, a).mean()) for n in noisy]
    assert 1.0 > s[0] > s[1] > s[2] > 0.0
    np.testing.assert_allclose(ssim(noisy[1], a), ssim(a, noisy[1]), rtol=1e-6)


@pytest.mark.parametrize("metric", [psnr, ssim])
def test_wrong_inputs_are_one_clear_error(metric):
    with pytest.raises(MetricError, match="uint8"):
        metric(_const(1).astype(np.float32), _const(1))
    with pytest.raises(MetricError, match="one shape"):
        metric(_const(1), _const(1, (2, 3, 32, 31, 3)))


def test_ssim_needs_its_window():
    with pytest.raises(MetricError, match="at least 11x11"):
        ssim(_const(1, (1, 8, 8, 3)), _const(1, (1, 8, 8, 3)))


def test_lpips_metric_equals_the_lpips_package(tmp_path):
    """The uint8 pair of the LPIPS fixture through the metric wrapper (any leading shape) gives the package's value."""
    ref = json.loads(LPIPS_FIXTURE.read_text())
    net = load_lpips(*save_lpips_weights(tmp_path, seed=ref["seed"]))
    pair = next(p for p in image_pairs(seed=ref["seed"]) if p["uint8"])
    want = next(r["lpips"] for r in ref["pairs"] if r["name"] == pair["name"])
    a = np.stack([pair["a"], pair["b"]])[None]  # (1, 2, 64, 64, 3)
    b = np.stack([pair["b"], pair["b"]])[None]
    got = lpips(a, b, net)
    assert got.shape == (1, 2)
    assert got[0, 0] == pytest.approx(want, rel=1e-5) and got[0, 1] == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(MetricError, match="at least 31x31"):
        lpips(_const(1, (1, 16, 16, 3)), _const(1, (1, 16, 16, 3)), net)


FAKE_DREAMSIM = '''
"""A stand-in with the dreamsim package's API (dreamsim(pretrained, device, cache_dir) -> (model, preprocess)),
for the adapter's own logic only: it downloads when its weights folder lacks them, and prints, as the package does."""
import os
import numpy as np
import torch
from PIL import Image

def dreamsim(pretrained=True, device="cuda", cache_dir="./models", normalize_embeds=True):
    if not os.path.exists(os.path.join(cache_dir, "ensemble_lora")):
        print("Downloading checkpoint")
        torch.hub.download_url_to_file("https://example.invalid/dreamsim.zip", os.path.join(cache_dir, "p.zip"))
    print(f"Using cached {cache_dir}")

    class Model(torch.nn.Module):
        def forward(self, a, b):
            return 1 - torch.nn.functional.cosine_similarity(a.flatten(1), b.flatten(1))

    def preprocess(img):
        x = np.array(img.convert("RGB").resize((224, 224), Image.BICUBIC))
        return torch.from_numpy(x).permute(2, 0, 1)[None].float() / 255

    return Model().to(device), preprocess
'''


def test_dreamsim_adapter_refuses_downloads(tmp_path, monkeypatch, capsys):
    from navwm_cli.metrics.dreamsim import DreamSim, dreamsim_installed

    fake = not dreamsim_installed()
    if fake:
        with pytest.raises(MetricError, match="needs the dreamsim package"):
            DreamSim(tmp_path)
        (tmp_path / "fake_dreamsim.py").write_text(FAKE_DREAMSIM)
        spec = importlib.util.spec_from_file_location("dreamsim", tmp_path / "fake_dreamsim.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        monkeypatch.setitem(sys.modules, "dreamsim", module)  # removed again after the test
    weights = tmp_path / "weights"
    with pytest.raises(MetricError, match=f"DreamSim weights missing: {weights} does not exist"):
        DreamSim(weights)
    weights.mkdir()
    if not fake:
        return  # the real package is installed: its downloads are not for a test to try
    with pytest.raises(MetricError, match="wanted to download https://example.invalid/dreamsim.zip"):
        DreamSim(weights)
    assert list(weights.iterdir()) == []  # nothing was fetched
    (weights / "ensemble_lora").mkdir()
    metric = DreamSim(weights, batch_size=2)
    assert capsys.readouterr().out == ""  # the package's prints stay off stdout (--json)
    a = np.random.default_rng(0).integers(0, 256, (1, 3, 40, 40, 3)).astype(np.uint8)
    d = metric(a, np.concatenate([a[:, :1], 255 - a[:, 1:]], axis=1))
    assert d.shape == (1, 3) and d[0, 0] == pytest.approx(0.0, abs=1e-5) and (d[0, 1:] > 0.05).all()


def test_region_error_pools_each_region_on_its_own():
    from navwm_cli.metrics.image import RegionError

    truth = np.zeros((2, 4, 4, 3), np.uint8)
    pred = truth.copy()
    valid = np.zeros((2, 4, 4), bool)
    valid[:, :, :2] = True
    pred[~valid] = 10  # error only in the holes
    r = RegionError()
    r.add(pred, truth, valid)
    out = r.psnr()
    assert out["hole_fraction"] == 0.5
    assert out["valid"] == pytest.approx(10 * np.log10(255.0**2 / 1e-10))  # exact: the MSE floor
    assert out["holes"] == pytest.approx(10 * np.log10(255.0**2 / 100.0))
    with pytest.raises(MetricError, match="valid mask"):
        r.add(pred, truth, valid[:, :3])
