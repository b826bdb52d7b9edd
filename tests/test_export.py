"""`navwm export --format torchscript|onnx`: parity with eager, dynamic batch, and the exported
directory planned with through the same commands as a checkpoint."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from navwm_cli.checkpoint import CheckpointError, load_checkpoint
from navwm_cli.world.graph import GraphError, GraphNetwork, export_graph, parity
from navwm_cli.world.model import WorldModel

from .helpers import train_tiny

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def prior_run(sim_dataset, tmp_path_factory):
    """A one-step tiny unet3d with the geometric prior (the shipped model's kind) on real sim frames."""
    root = tmp_path_factory.mktemp("export")
    return train_tiny(sim_dataset, root / "run", "model.geometric_prior=true", "model.overrides.frame_film=true")


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_a_graph_matches_eager_at_another_batch_size_and_imagines_the_same(prior_run, sim_dataset, tmp_path, fmt):
    info = export_graph(prior_run, tmp_path / fmt, fmt)
    assert info["parity_max_abs_diff"] <= 1e-4
    config = json.loads((tmp_path / fmt / "config.json").read_text())
    assert config["graph"]["format"] == fmt and "prior" in config["graph"]["inputs"]
    assert config["graph"]["parameters"] == sum(p.numel() for p in WorldModel.from_checkpoint(prior_run).model.parameters())
    assert "graph of the denoiser network" in (tmp_path / fmt / "MODEL_CARD.md").read_text()
    eager, graph = WorldModel.from_checkpoint(prior_run), WorldModel.from_checkpoint(tmp_path / fmt)
    assert isinstance(graph.model, GraphNetwork) and graph.geometric_prior
    # Through the whole runtime (encode, prior, sampler, decode) at a batch the graph was not traced at.
    rgb = np.stack([np.asarray(Image.open(sim_dataset / "traj_00000" / f"{k}.jpg")) for k in range(5)])[:, None]
    depth = np.load(sim_dataset / "traj_00000" / "depth.npz")["depth"][:5, None].astype(np.float32)
    actions = np.tile(np.array([0.1, 0.0, 1.0, 0.0], np.float32), (5, 11, 1)) * np.arange(1, 12)[None, :, None]
    actions[..., 2:] = [1.0, 0.0]
    a = eager.imagine(rgb, actions, context_depth=depth, mean=True)
    b = graph.imagine(rgb, actions, context_depth=depth, mean=True)
    assert a["rgb"].shape == b["rgb"].shape == (5, 11, 32, 32, 3)
    assert float((a["latents"] - b["latents"]).abs().max()) < 1e-4


def test_an_exported_graph_plans_through_navwm_plan(prior_run, sim_dataset, tmp_path, capsys):
    from navwm_cli.cli.app import main

    def run(*args: str) -> dict:
        try:
            main([*args, "--json"])
        except SystemExit as exc:
            assert not exc.code, capsys.readouterr().err
        return json.loads(capsys.readouterr().out)

    assert run("export", "--checkpoint", str(prior_run), "--out", str(tmp_path / "onnx"), "--format", "onnx")["format"] == "onnx"
    traj = sim_dataset / "traj_00000"
    Image.open(traj / "0.jpg").save(tmp_path / "now.png")
    np.save(tmp_path / "now.npy", np.load(traj / "depth.npz")["depth"][0].astype(np.float32))
    plans = {name: run("plan", "--checkpoint", str(ck), "--image", str(tmp_path / "now.png"), "--depth",
                       str(tmp_path / "now.npy"), "--goal-point", "1.0,0.5", "--samples", "6", "--iterations", "2",
                       "--out", str(tmp_path / f"p-{name}"))
             for name, ck in (("eager", prior_run), ("onnx", tmp_path / "onnx"))}
    np.testing.assert_allclose(plans["onnx"]["waypoints"], plans["eager"]["waypoints"], atol=1e-3)


def test_export_refuses_what_it_cannot_do(prior_run, tmp_path):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "README.md").write_text("mine")
    with pytest.raises(CheckpointError, match="not empty"):
        export_graph(prior_run, tmp_path / "busy", "onnx")
    export_graph(prior_run, tmp_path / "busy", "torchscript", force=True)
    assert (tmp_path / "busy" / "README.md").read_text() == "mine"  # --force keeps what it did not write
    assert not [p for p in (tmp_path / "busy").iterdir() if p.name.startswith(".tmp-")]
    with pytest.raises(GraphError, match="already an exported torchscript graph"):
        export_graph(tmp_path / "busy", tmp_path / "again", "onnx")
    with pytest.raises(CheckpointError, match="holds an exported torchscript graph, not weights"):
        load_checkpoint(tmp_path / "busy").weights()
    with pytest.raises(GraphError, match="--format 'tflite'"):
        export_graph(prior_run, tmp_path / "x", "tflite")
    # A tolerance no graph can meet fails the export and writes nothing.
    with pytest.raises(GraphError, match="differs from eager"):
        export_graph(prior_run, tmp_path / "strict", "onnx", tolerance=-1.0)
    assert not any((tmp_path / "strict").iterdir())


def test_parity_catches_a_graph_that_is_not_the_model(prior_run, tmp_path):
    """The check can fail: a graph of other weights differs from eager by far more than the tolerance."""
    export_graph(prior_run, tmp_path / "ts", "torchscript")
    wm = WorldModel.from_checkpoint(prior_run)
    graph = WorldModel.from_checkpoint(tmp_path / "ts").model
    other = WorldModel.from_checkpoint(prior_run).model
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.05 * torch.randn_like(p))
    shape = tuple(wm.codec.latent_shape(wm.image_size))
    assert parity(wm.model, graph, shape) < 1e-5
    assert parity(other, graph, shape) > 1e-3


def test_micro_batched_calls_get_what_each_would_get_alone(prior_run, sim_dataset):
    """Three robots' calls merged into one batch: each gets its own noise and its own rows."""
    import threading

    from navwm_cli.planning.models import WorldModelAdapter
    from navwm_cli.serve.batching import MicroBatcher

    adapter = WorldModelAdapter(WorldModel.from_checkpoint(prior_run))
    rng = np.random.default_rng(0)
    frames = np.stack([np.asarray(Image.open(sim_dataset / "traj_00000" / f"{k}.jpg")) for k in range(3)])
    depth = np.load(sim_dataset / "traj_00000" / "depth.npz")["depth"][:3].astype(np.float32)
    calls = []
    for k, n in enumerate((2, 3, 1)):
        actions = np.zeros((n, 11, 4), np.float32)
        actions[..., 0] = np.cumsum(rng.uniform(0, 0.1, (n, 11)), axis=1)
        actions[..., 2] = 1.0
        calls.append((np.repeat(frames[k:k + 1, None], n, 0), actions, 17 + k, np.repeat(depth[k:k + 1, None], n, 0)))
    alone = [adapter.imagine(c, a, None, seed=s, context_depth=d) for c, a, s, d in calls]
    batcher = MicroBatcher(adapter, wait_s=0.2)
    got: dict[int, dict] = {}

    def robot(k: int) -> None:
        c, a, s, d = calls[k]
        got[k] = batcher.bind().imagine(c, a, None, seed=s, context_depth=d)

    threads = [threading.Thread(target=robot, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert list(batcher.batches) == [3]  # one world-model call for the three
    for k in range(3):
        assert float((got[k]["latents"] - alone[k]["latents"]).abs().max()) < 1e-4
        assert got[k]["rgb"].shape == alone[k]["rgb"].shape
