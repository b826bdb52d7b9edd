"""Reference I3D outputs from piergiaj/pytorch-i3d's own ``InceptionI3d``, for navwm's parity test.

A script, not a test. pytorch-i3d is not a package: point ``--pytorch-i3d`` at the
``pytorch_i3d.py`` of a clone of github.com/piergiaj/pytorch-i3d (it needs only torch and numpy):

    python benchmarks/i3d_reference.py --pytorch-i3d ~/src/pytorch-i3d/pytorch_i3d.py \
        [--out tests/fixtures/i3d_reference.json]

It (a) writes deterministic stand-in weights with ``navwm_cli/metrics/testdata.py`` (loaded by
file path: no navwm import) in the layout of the real ``models/rgb_imagenet.pt``; (b) loads them
into ``InceptionI3d(400, in_channels=3)`` with ``strict=True``; (c) runs fixed clips through
its ``forward`` (per-time logits) and ``extract_features`` (the 2x7x7-pooled 1024-d features),
including a 200-px, 10-frame clip whose odd intermediate sizes exercise the ``SAME`` padding;
and writes the leading values and fixed random projections to the JSON fixture that
``tests/test_metrics_fvd.py`` compares navwm's network against.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import tempfile
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
CLIPS = {"224x12": (12, 224), "224x24": (24, 224), "200x10": (10, 200)}  # name: (frames, side)


def load_module(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pytorch-i3d", type=Path, required=True, help="pytorch_i3d.py of a piergiaj/pytorch-i3d clone")
    parser.add_argument("--out", type=Path, default=REPO / "tests" / "fixtures" / "i3d_reference.json")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    td = load_module(REPO / "navwm_cli" / "metrics" / "testdata.py", "metrics_testdata")
    ref = load_module(args.pytorch_i3d, "pytorch_i3d")
    with tempfile.TemporaryDirectory() as tmp:
        weights = td.save_i3d_weights(tmp, seed=args.seed)
        model = ref.InceptionI3d(400, in_channels=3)
        model.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True), strict=True)
    model.eval()
    rows = []
    with torch.no_grad():
        for k, (name, (frames, side)) in enumerate(CLIPS.items()):
            x = td.i3d_clip_tensor(args.seed, k, frames, side)
            logits = model(x)[0].double().numpy()  # (400, t)
            pooled = model.extract_features(x)[0].flatten(1).double().numpy()  # (1024, t)
            rows.append({"name": name, "frames": frames, "side": side, "time_positions": logits.shape[1],
                         "logits_head": logits[:td.I3D_HEAD].T.tolist(), "logits_projections": (logits.T @ td.i3d_projections(args.seed, 400)).tolist(),
                         "pool_projections": (pooled.T @ td.i3d_projections(args.seed, 1024)).tolist()})
    result = {
        "about": "piergiaj/pytorch-i3d InceptionI3d(400) forward and extract_features on stand-in weights; "
                 "see benchmarks/i3d_reference.py",
        "seed": args.seed,
        "versions": {name: md.version(name) for name in ("torch", "numpy")},
        "clips": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for row in rows:
        print(row["name"], row["time_positions"], row["logits_head"][0][:3])


if __name__ == "__main__":
    main()
