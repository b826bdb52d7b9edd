"""Reference FID numbers from pytorch-fid, for navwm's parity test.

A script, not a test, run once in a separate environment that has torchvision and pytorch-fid
(the navwm stack is torchvision-free):

    python3 -m venv /tmp/lpips-ref
    /tmp/lpips-ref/bin/pip install torch==2.14.1 torchvision==0.29.1 pytorch-fid
    /tmp/lpips-ref/bin/python benchmarks/fid_reference.py [--out tests/fixtures/fid_reference.json]

It (a) writes deterministic stand-in weights with ``navwm_cli/metrics/testdata.py`` (loaded by
file path: numpy and torch only, no navwm import) in the layout of the real
``pt_inception-2015-12-05-6726825d.pth``; (b) builds pytorch-fid's own
``InceptionV3([3], resize_input=True, normalize_input=True, use_fid_inception=True)``, whose
``fid_inception_v3()`` loads that file with ``strict=True`` (its URL download is pointed at the
file); (c) computes the 2048-d pool features of two fixed small image sets (uint8 / 255, as
pytorch-fid's ``ToTensor``), their statistics (``np.mean``, ``np.cov(rowvar=False)``) and
``calculate_frechet_distance`` between them, plus the Fréchet distance of a well-conditioned
16-d case; and writes features (the first values and fixed random projections), distances and
package versions to the JSON fixture that ``tests/test_metrics_fid.py`` compares navwm against.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
SETS = {"a": (4, 64), "b": (4, 96)}  # name: (images, side); both are resized to 299 by the network


def load_testdata():
    path = REPO / "navwm_cli" / "metrics" / "testdata.py"
    spec = importlib.util.spec_from_file_location("metrics_testdata", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def reference_model(weights: Path):
    from pytorch_fid import inception

    inception.load_state_dict_from_url = lambda *a, **k: torch.load(weights, map_location="cpu", weights_only=True)
    model = inception.InceptionV3([3], resize_input=True, normalize_input=True, use_fid_inception=True).eval()
    sd = torch.load(weights, map_location="cpu", weights_only=True)
    first, last = model.blocks[0][0], model.blocks[3][2]  # Conv2d_1a_3x3, Mixed_7c: the file's tensors
    assert torch.equal(first.conv.weight, sd["Conv2d_1a_3x3.conv.weight"])
    assert torch.equal(last.branch_pool.bn.running_var, sd["Mixed_7c.branch_pool.bn.running_var"])
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "tests" / "fixtures" / "fid_reference.json")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from pytorch_fid.fid_score import calculate_frechet_distance

    td = load_testdata()
    proj = td.fid_projection_matrix(args.seed)
    rows, feats = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        model = reference_model(td.save_inception_weights(tmp, seed=args.seed))
        for k, (name, (n, side)) in enumerate(SETS.items()):
            images = td.image_sets(seed=args.seed + k, n=n, size=side)[k]  # (n, side, side, 3) uint8
            x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0  # ToTensor
            with torch.no_grad():
                f = model(x)[0].squeeze(3).squeeze(2).numpy()  # (n, 2048), as get_activations
            feats[name] = f
            rows.append({"set": name, "images": n, "side": side, "head": f[:, :td.FID_HEAD].tolist(),
                         "projections": (f.astype(np.float64) @ proj).tolist()})
    stats = {name: (np.mean(f, axis=0), np.cov(f, rowvar=False)) for name, f in feats.items()}
    fid = float(calculate_frechet_distance(*stats["a"], *stats["b"]))
    x, y = td.fid_gaussian_case(args.seed)
    gauss = float(calculate_frechet_distance(x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False)))
    result = {
        "about": "pytorch-fid InceptionV3([3]) features and calculate_frechet_distance on stand-in weights; "
                 "see benchmarks/fid_reference.py",
        "seed": args.seed,
        "versions": {name: md.version(name) for name in ("pytorch-fid", "torch", "torchvision", "numpy", "scipy")},
        "sets": rows,
        "fid_a_b": fid,
        "frechet_gaussian_16d": gauss,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"FID(a, b) = {fid}; Fréchet distance of the 16-d case = {gauss}")


if __name__ == "__main__":
    main()
