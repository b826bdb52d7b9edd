"""The pixel codec, the image conversions and the codec base contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navwm_cli.codecs import (
    CODECS,
    Codec,
    CodecError,
    PixelCodec,
    SDVAECodec,
    TAESDCodec,
    depth_to_unit,
    images_from_uint8,
    images_to_uint8,
    unit_to_depth,
)
from navwm_cli.errors import NavwmError


def _rgb(B=2, H=16, W=16, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (B, H, W, 3), dtype=np.uint8)


def test_uint8_conversion_round_trip():
    rgb = _rgb()
    x = images_from_uint8(rgb)
    assert x.shape == (2, 3, 16, 16) and x.dtype == torch.float32
    assert float(x.min()) >= -1 and float(x.max()) <= 1
    assert x[0, :, 3, 5].tolist() == pytest.approx((rgb[0, 3, 5] / 127.5 - 1).tolist())
    np.testing.assert_array_equal(images_to_uint8(x), rgb)
    assert images_from_uint8(rgb[0]).shape == (1, 3, 16, 16)
    with pytest.raises(CodecError, match="uint8"):
        images_from_uint8(rgb.astype(np.float32))


@pytest.mark.parametrize("factor", [1, 2, 4])
def test_pixel_exact_round_trip(factor):
    codec = PixelCodec(factor=factor)
    x = images_from_uint8(_rgb(H=16, W=32))
    z = codec.encode(x)
    assert tuple(z.shape[1:]) == codec.latent_shape((16, 32)) == (3 * factor**2, 16 // factor, 32 // factor)
    assert torch.equal(codec.decode(z), x)
    np.testing.assert_array_equal(images_to_uint8(codec.decode(z)), _rgb(H=16, W=32))


def test_pixel_space_to_depth_shape_64px():
    assert PixelCodec(factor=4).latent_shape(64) == (48, 16, 16)
    assert PixelCodec(factor=4, with_depth=True).latent_shape(64) == (64, 16, 16)
    with pytest.raises(CodecError, match=r"64x64 is not divisible by factor 3"):
        PixelCodec(factor=3).latent_shape(64)


@pytest.mark.parametrize("transform", ["linear", "log"])
@pytest.mark.parametrize("factor", [1, 2])
def test_pixel_with_depth_round_trip(transform, factor):
    codec = PixelCodec(factor=factor, with_depth=True, max_depth=10.0, depth_transform=transform)
    x = images_from_uint8(_rgb())
    depth = torch.from_numpy(np.random.default_rng(1).uniform(0, 10, (2, 16, 16)).astype(np.float16).astype(np.float32))
    z = codec.encode(x, depth)
    assert z.shape == (2, 4 * factor**2, 16 // factor, 16 // factor)
    assert float(z.min()) >= -1 and float(z.max()) <= 1
    rgb, d = codec.decode_rgbd(z)
    assert torch.equal(rgb, x) and torch.equal(codec.decode(z), x)
    torch.testing.assert_close(d, depth, atol=1e-5, rtol=1e-5)
    # (B, 1, H, W) depth is accepted too
    torch.testing.assert_close(codec.encode(x, depth[:, None]), z)


def test_depth_transform_values():
    d = torch.tensor([0.0, 2.5, 5.0, 10.0, 25.0, float("inf"), float("nan")])
    assert depth_to_unit(d, 10.0, "linear").tolist() == pytest.approx([-1, -0.5, 0, 1, 1, 1, -1])
    log = depth_to_unit(d, 10.0, "log")
    assert log[0] == -1 and log[3] == 1 and log[1] > -0.5  # log spends more range close by
    torch.testing.assert_close(unit_to_depth(log[:4], 10.0, "log"), d[:4])


def test_pixel_errors_name_the_input():
    codec = PixelCodec(with_depth=True)
    x = images_from_uint8(_rgb())
    with pytest.raises(CodecError, match="needs depth"):
        codec.encode(x)
    with pytest.raises(CodecError, match=r"depth must be \(2, 16, 16\).*got \(2, 8, 8\)"):
        codec.encode(x, torch.zeros(2, 8, 8))
    with pytest.raises(CodecError, match="without depth"):
        PixelCodec().encode(x, torch.zeros(2, 16, 16))
    with pytest.raises(CodecError, match=r"\(B, 3, H, W\).*got \(2, 16, 16\)"):
        PixelCodec().encode(torch.zeros(2, 16, 16))
    with pytest.raises(CodecError, match=r"latents must be \(B, 12, h, w\)"):
        PixelCodec(factor=2).decode(torch.zeros(1, 3, 8, 8))
    with pytest.raises(CodecError, match="factor must be a positive integer, got 0"):
        PixelCodec(factor=0)
    with pytest.raises(CodecError, match=r"unknown option\(s\) \['facter'\]"):
        PixelCodec(facter=2)
    with pytest.raises(CodecError, match="depth_transform"):
        PixelCodec(depth_transform="sqrt")
    assert issubclass(CodecError, NavwmError)


def test_config_round_trip_and_registry():
    codec = PixelCodec(factor=2, with_depth=True, depth_transform="log")
    d = codec.to_dict()
    assert d == {"codec": "pixel", "factor": 2, "with_depth": True, "max_depth": 10.0, "depth_transform": "log"}
    assert PixelCodec.from_dict(d).config == codec.config
    with pytest.raises(CodecError, match="from a 'sd-vae' config"):
        PixelCodec.from_dict({"codec": "sd-vae"})
    assert [PixelCodec, SDVAECodec, TAESDCodec] == CODECS
    assert [c.codec_id for c in CODECS] == ["pixel", "sd-vae", "taesd"]
    assert all(issubclass(c, Codec) for c in CODECS)
