"""sd-vae and taesd through the real loading path: tiny random-weight autoencoders saved offline."""

from __future__ import annotations

import os

import pytest
import torch

diffusers = pytest.importorskip("diffusers")

from navwm_cli.codecs import CodecError, SDVAECodec, TAESDCodec  # noqa: E402

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def tiny_kl(**overrides):
    torch.manual_seed(0)
    cfg = {
        "block_out_channels": (8, 16),
        "down_block_types": ("DownEncoderBlock2D",) * 2,
        "up_block_types": ("UpDecoderBlock2D",) * 2,
        "latent_channels": 4,
        "norm_num_groups": 8,
        "layers_per_block": 1,
        "sample_size": 16,
        **overrides,
    }
    return diffusers.AutoencoderKL(**cfg)


def tiny_tiny():
    torch.manual_seed(0)
    return diffusers.AutoencoderTiny(
        encoder_block_out_channels=(8, 8),
        decoder_block_out_channels=(8, 8),
        num_encoder_blocks=(1, 1),
        num_decoder_blocks=(1, 1),
        latent_channels=4,
    )


@pytest.fixture(scope="module")
def kl_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("weights") / "tiny-kl"
    tiny_kl().save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("weights") / "tiny-taesd"
    tiny_tiny().save_pretrained(path)
    return path


def test_sd_vae_loads_from_directory_and_matches_diffusers(kl_dir):
    codec = SDVAECodec(pretrained=str(kl_dir))
    x = torch.rand(2, 3, 16, 16) * 2 - 1
    z = codec.encode(x)
    assert tuple(z.shape[1:]) == codec.latent_shape(16) == (4, 8, 8)
    reference = diffusers.AutoencoderKL.from_pretrained(kl_dir).eval()
    with torch.no_grad():
        want = reference.encode(x).latent_dist.mean * 0.18215
        torch.testing.assert_close(z, want)
        torch.testing.assert_close(codec.decode(z), reference.decode(want / 0.18215).sample.clamp(-1, 1))
    assert codec.scale == 0.18215
    assert codec.to_dict()["codec"] == "sd-vae"
    assert SDVAECodec.from_dict(codec.to_dict()).directory == codec.directory


def test_sd_vae_sampling_and_subfolder(tmp_path, kl_dir):
    full = tmp_path / "sd-checkpoint"
    tiny_kl().save_pretrained(full / "vae")
    codec = SDVAECodec(pretrained=str(full), subfolder="vae", sample_posterior=True, scaling_factor=1.0)
    x = torch.zeros(1, 3, 16, 16)
    torch.manual_seed(1)
    a = codec.encode(x)
    torch.manual_seed(2)
    b = codec.encode(x)
    assert not torch.equal(a, b)  # a posterior sample, not the mean


def test_taesd_loads_from_directory(tiny_dir):
    codec = TAESDCodec(pretrained=str(tiny_dir))
    x = torch.rand(3, 3, 16, 16) * 2 - 1
    z = codec.encode(x)
    assert tuple(z.shape[1:]) == codec.latent_shape(16) == (4, 8, 8)
    reference = diffusers.AutoencoderTiny.from_pretrained(tiny_dir).eval()
    with torch.no_grad():
        torch.testing.assert_close(z, reference.encode(x).latents)
        out = codec.decode(z)
    assert out.shape == x.shape and float(out.abs().max()) <= 1
    assert codec.scale == 1.0
    with pytest.raises(CodecError, match="sample_posterior"):
        TAESDCodec(pretrained=str(tiny_dir), sample_posterior=True)


def test_cached_hub_id_loads_offline(tmp_path, kl_dir):
    """An id already in a Hugging Face cache (the hub's on-disk layout) loads with no network."""
    cache = tmp_path / "hub"
    repo = cache / "models--navwm-test--tiny-vae"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(COMMIT)
    tiny_kl().save_pretrained(repo / "snapshots" / COMMIT)
    codec = SDVAECodec(pretrained="navwm-test/tiny-vae", cache_dir=str(cache))
    assert codec.directory == repo / "snapshots" / COMMIT
    assert codec.encode(torch.zeros(1, 3, 16, 16)).shape == (1, 4, 8, 8)


def test_missing_directory_names_the_path(tmp_path):
    missing = tmp_path / "no" / "such" / "vae"
    with pytest.raises(CodecError, match=f"sd-vae codec: weights directory {missing} does not exist"):
        SDVAECodec(pretrained=str(missing))
    with pytest.raises(CodecError, match="taesd codec: weights directory"):
        TAESDCodec(pretrained=str(missing))


def test_uncached_id_names_the_id_and_cache(tmp_path):
    cache = tmp_path / "empty-hub"
    cache.mkdir()
    with pytest.raises(CodecError) as info:
        SDVAECodec(pretrained="stabilityai/sd-vae-ft-ema", cache_dir=str(cache))
    msg = str(info.value)
    assert "'stabilityai/sd-vae-ft-ema'" in msg and str(cache) in msg
    assert str(cache / "models--stabilityai--sd-vae-ft-ema") in msg
    assert not any(cache.iterdir()), "the lookup wrote into the cache (a download attempt?)"


def test_directory_without_weights_or_config(tmp_path, kl_dir):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CodecError, match=f"{empty / 'config.json'} is missing"):
        SDVAECodec(pretrained=str(empty))
    (empty / "config.json").write_text((kl_dir / "config.json").read_text())
    with pytest.raises(CodecError, match=rf"no weights \(\*.safetensors or \*.bin\) in {empty}"):
        SDVAECodec(pretrained=str(empty))


def test_fingerprint_tracks_the_weight_files(tmp_path):
    path = tmp_path / "vae"
    tiny_kl().save_pretrained(path)
    before = SDVAECodec(pretrained=str(path)).fingerprint()
    weights = next(path.glob("*.safetensors"))
    os.utime(weights, ns=(weights.stat().st_atime_ns, weights.stat().st_mtime_ns + 10**9))
    after = SDVAECodec(pretrained=str(path)).fingerprint()
    assert before["directory"] == after["directory"] == str(path.resolve())
    assert before != after


def test_bad_inputs(kl_dir):
    codec = SDVAECodec(pretrained=str(kl_dir))
    with pytest.raises(CodecError, match=r"15x16 is not divisible by its downsampling factor 2"):
        codec.encode(torch.zeros(1, 3, 15, 16))
    with pytest.raises(CodecError, match=r"latents must be \(B, 4, h, w\)"):
        codec.decode(torch.zeros(1, 3, 8, 8))
    with pytest.raises(CodecError, match="without depth"):
        codec.encode(torch.zeros(1, 3, 16, 16), torch.zeros(1, 16, 16))
    with pytest.raises(CodecError, match="dtype"):
        SDVAECodec(pretrained=str(kl_dir), dtype="float64")


def test_latent_cache_with_sd_vae_rekeys_on_new_weights(tmp_path):
    import numpy as np

    from navwm_cli.codecs import LatentCache, images_from_uint8
    from navwm_cli.data import format as fmt

    root = tmp_path / "ds"
    rgb = np.random.default_rng(0).integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)
    fmt.write_trajectory(root, "traj_0", rgb, np.zeros((3, 3)))
    weights = tmp_path / "vae"
    tiny_kl().save_pretrained(weights)
    codec = SDVAECodec(pretrained=str(weights))
    cache = LatentCache.build_or_load(root, codec, 16)
    frames = np.stack([fmt.load_frame(root / "traj_0", i, 16) for i in range(3)])
    np.testing.assert_allclose(
        cache.frames("traj_0", range(3)), codec.encode(images_from_uint8(frames)).numpy(), atol=1e-6
    )
    assert LatentCache.build_or_load(root, SDVAECodec(pretrained=str(weights)), 16).path == cache.path
    tiny_kl(layers_per_block=2).save_pretrained(weights)  # other weights written to the same directory
    f = next(weights.glob("*.safetensors"))
    os.utime(f, ns=(f.stat().st_atime_ns, f.stat().st_mtime_ns + 10**9))  # even on coarse-mtime filesystems
    assert LatentCache.build_or_load(root, SDVAECodec(pretrained=str(weights)), 16).path != cache.path
