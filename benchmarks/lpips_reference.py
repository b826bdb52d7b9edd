"""Reference LPIPS numbers from the ``lpips`` package, for navwm's parity test.

A script, not a test, run once in a separate environment that has torchvision and lpips (the
navwm stack is torchvision-free):

    python3 -m venv /tmp/lpips-ref
    /tmp/lpips-ref/bin/pip install torch==2.14.1 torchvision==0.29.1 lpips
    /tmp/lpips-ref/bin/python benchmarks/lpips_reference.py [--out tests/fixtures/lpips_reference.json]

It (a) writes deterministic stand-in weights with ``navwm_cli/scoring/lpips_testdata.py`` (loaded
by file path: numpy and torch only, no navwm import) in the two real file layouts,
``alexnet-owt-7be5be79.pth`` (torchvision AlexNet, ``features.*``) and ``alex.pth`` (LPIPS v0.1
heads); (b) builds ``lpips.LPIPS(net="alex", pnet_rand=True, model_path=alex.pth)``, which loads
the heads, and loads the AlexNet ``features.*`` into its trunk, whose slices keep torchvision's
layer indices (``features.3`` is ``slice2.3``); (c) computes LPIPS on the fixed image pairs and
writes them, with the package versions, to the JSON fixture that
``tests/test_scoring_lpips.py`` compares navwm's own network against.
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
SLICE_OF = {0: 1, 1: 1, 2: 2, 3: 2, 4: 2, 5: 3, 6: 3, 7: 3, 8: 4, 9: 4, 10: 5, 11: 5}  # features index -> slice


def load_testdata():
    path = REPO / "navwm_cli" / "scoring" / "lpips_testdata.py"
    spec = importlib.util.spec_from_file_location("lpips_testdata", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def reference_model(alex_path: Path, heads_path: Path):
    import lpips

    model = lpips.LPIPS(net="alex", version="0.1", pretrained=True, pnet_rand=True, model_path=str(heads_path),
                        verbose=False)
    features = torch.load(alex_path, map_location="cpu", weights_only=True)
    trunk = {f"slice{SLICE_OF[int(k.split('.')[1])]}.{k.split('.', 1)[1]}": v
             for k, v in features.items() if k.startswith("features.")}
    model.net.load_state_dict(trunk, strict=True)  # every trunk parameter replaced
    heads = torch.load(heads_path, map_location="cpu", weights_only=True)
    for k, v in heads.items():  # the heads really came from our file
        assert torch.equal(model.state_dict()[k], v), k
    return model.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "tests" / "fixtures" / "lpips_reference.json")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import lpips

    td = load_testdata()
    with tempfile.TemporaryDirectory() as tmp:
        alex_path, heads_path = td.save_lpips_weights(tmp, seed=args.seed)
        model = reference_model(alex_path, heads_path)
        rows = []
        with torch.no_grad():
            for pair in td.image_pairs(seed=args.seed):
                if pair["uint8"]:
                    a, b = lpips.im2tensor(pair["a"]), lpips.im2tensor(pair["b"])
                else:
                    a, b = torch.from_numpy(pair["a"])[None], torch.from_numpy(pair["b"])[None]
                d = model(a, b)
                rows.append({"name": pair["name"], "shape": list(a.shape), "lpips": float(d.flatten()[0])})
            # a batch of two at once: the reference broadcasts like navwm's scorer does (N against 1)
            p = td.image_pairs(seed=args.seed)
            batch = torch.from_numpy(np.stack([p[0]["b"], p[1]["b"]]))
            d = model(batch, torch.from_numpy(p[0]["a"])[None]).flatten()
            rows.append({"name": "batch-64-near-mid-vs-64-near-a", "shape": list(batch.shape),
                         "lpips": [float(v) for v in d]})
    result = {
        "about": "LPIPS v0.1 alex from the reference lpips package on stand-in weights; see benchmarks/lpips_reference.py",
        "seed": args.seed,
        "versions": {name: md.version(name) for name in ("lpips", "torch", "torchvision", "numpy")},
        "pairs": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for row in rows:
        print(f"{row['name']:>34}  {row['lpips']}")


if __name__ == "__main__":
    main()
