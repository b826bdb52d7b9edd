"""The fast runtime of a unet3d network computes what the eager network computes (world/fast.py).

Parity is checked on random networks of every shape the presets take (attention at some levels or
none, FiLM or additive time conditioning, a geometric prior or none, one or two context frames),
on the shipped models through the whole runtime world model, and for each way the planner calls it
(one context for all candidates, a context per row, flow times that differ by row).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navwm_cli.errors import ConfigError
from navwm_cli.models import build_model
from navwm_cli.world.fast import PARITY_TOLERANCE, FastUNet3D
from navwm_cli.world.model import RUNTIME_ENV, WorldModel

NETS = {
    "tiny": dict(name="unet3d-tiny", in_channels=16),
    "cpu-prior": dict(name="unet3d-cpu", in_channels=64, prior_channels=80),
    "cpu-fast": dict(name="unet3d-cpu-fast", in_channels=48, prior_channels=64),
    "additive-two-context": dict(name="unet3d-tiny", in_channels=16, scale_shift=False, context_frames=2,
                                 frame_film=True, in_kernel=1, horizon=5),
}


def _net(spec: dict) -> torch.nn.Module:
    spec = dict(spec)
    torch.manual_seed(0)
    net = build_model(spec.pop("name"), **spec).eval()
    with torch.no_grad():  # zero-initialised out-projections would hide the attention blocks: wake them
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return net


def _inputs(net: torch.nn.Module, B: int, shared: bool, same_time: bool = True) -> dict:
    cfg = net.config
    g = torch.Generator().manual_seed(1)
    C, L, Tc, hw = cfg.in_channels, cfg.horizon, cfg.context_frames, (16, 12)
    context = torch.rand(1 if shared else B, C, Tc, *hw, generator=g) * 2 - 1
    t = torch.zeros(B) if same_time else torch.rand(B, generator=g)
    out = {"x_t": torch.randn(B, C, L, *hw, generator=g), "t": t, "d": torch.full((B,), 0.5), "context": context,
           "actions": torch.randn(B, L, 4, generator=g) * 0.5}
    if cfg.prior_channels:
        out["prior"] = torch.rand(B, cfg.prior_channels, L, *hw, generator=g) * 2 - 1
    return out


@pytest.mark.parametrize("name", sorted(NETS))
@pytest.mark.parametrize("B, shared, same_time", [(3, True, True), (3, False, True), (3, True, False), (1, True, True)])
def test_the_fast_network_computes_the_eager_network(name, B, shared, same_time):
    net = _net(NETS[name])
    fast = FastUNet3D(net)
    x = _inputs(net, B, shared, same_time)
    with torch.no_grad():
        want = net(**{**x, "context": x["context"].expand(B, *x["context"].shape[1:])})
        got = fast(**x)
    assert got.shape == want.shape
    assert want.abs().max() > 0.1  # the outputs are not trivially small
    torch.testing.assert_close(got, want, atol=PARITY_TOLERANCE, rtol=0)


def test_a_fast_network_refuses_what_the_eager_one_refuses():
    net = _net(NETS["cpu-prior"])
    x = _inputs(net, 2, shared=True)
    with pytest.raises(Exception, match="geometric prior"):
        FastUNet3D(net)(**{**x, "prior": None})
    with pytest.raises(TypeError, match="runs a UNet3D"):
        FastUNet3D(torch.nn.Linear(2, 2))


@pytest.mark.parametrize("asset", ["unet3d-cpu-distilled-apartments", "unet3d-cpu-apartments", "unet3d-cpu-rgb-apartments"])
def test_the_shipped_models_imagine_the_same_futures_in_both_runtimes(asset):
    """The planner's call: one current frame broadcast to every candidate, posterior means."""
    fast = WorldModel.from_checkpoint(f"shipped:{asset}", runtime="fast")
    eager = fast.with_runtime("eager")
    assert (fast.runtime, eager.runtime) == ("fast", "eager")
    h, w = (48, 64) if "rgb" in asset else (64, 64)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (1, 1, h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4.0, (1, 1, h, w)).astype(np.float32)
    N, L = 5, fast.horizon
    actions = np.zeros((N, L, 4), np.float32)
    actions[..., 0] = np.linspace(0.0, 1.0, L)[None] * rng.uniform(0, 1, (N, 1))
    actions[..., 1] = rng.normal(0, 0.1, (N, L))
    phi = rng.normal(0, 0.3, (N, L))
    actions[..., 2], actions[..., 3] = np.cos(phi), np.sin(phi)
    batch = np.broadcast_to(frame, (N, *frame.shape[1:])), np.broadcast_to(depth, (N, *depth.shape[1:]))
    a = fast.imagine(batch[0], actions, context_depth=batch[1], seed=3, mean=True)
    b = eager.imagine(batch[0], actions, context_depth=batch[1], seed=3, mean=True)
    torch.testing.assert_close(a["latents"], b["latents"], atol=PARITY_TOLERANCE, rtol=0)
    assert np.abs(a["rgb"].astype(int) - b["rgb"]).max() <= 1
    # the same frame copied into every row (no broadcast) imagines the same again
    c = fast.imagine(np.ascontiguousarray(batch[0]), actions, context_depth=np.ascontiguousarray(batch[1]), seed=3,
                     mean=True)
    torch.testing.assert_close(c["latents"], a["latents"], atol=PARITY_TOLERANCE, rtol=0)


def test_the_runtime_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv(RUNTIME_ENV, "eager")
    assert WorldModel.from_checkpoint("shipped").runtime == "eager"
    monkeypatch.setenv(RUNTIME_ENV, "fast")
    assert WorldModel.from_checkpoint("shipped").runtime == "fast"
    monkeypatch.delenv(RUNTIME_ENV)
    assert WorldModel.from_checkpoint("shipped").runtime == "fast"
    monkeypatch.setenv(RUNTIME_ENV, "jit")
    with pytest.raises(ConfigError, match="NAVWM_RUNTIME='jit'"):
        WorldModel.from_checkpoint("shipped")
