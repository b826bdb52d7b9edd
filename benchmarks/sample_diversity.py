"""How much one-step samples vary with the seed: per-pixel standard deviation across seeds.

    python benchmarks/sample_diversity.py RUN [RUN ...] [--data data/apt7-100] [--windows 16] [--seeds 4]

A world model whose one-step outputs do not move with the seed is a regressor, not a sampler;
one whose outputs move a lot may be passing its input noise through.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from navwm_cli.evaluation.generation import test_windows
from navwm_cli.world.model import WorldModel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--data", nargs="+", default=["data/apt7-100"])
    ap.add_argument("--windows", type=int, default=16)
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args()
    for run in args.runs:
        wm = WorldModel.from_checkpoint(run)
        ds, idx = test_windows(args.data, wm.cfg.data, wm.image_size, limit=args.windows)
        items = [ds[i] for i in idx]
        tc = wm.cfg.data.context
        context = np.stack([it["frames"][:tc] for it in items])  # (N, Tc, H, W, 3)
        actions = np.stack([it["actions"] for it in items])  # (N, L, 4)
        outs = np.stack([wm.imagine(context, actions, steps=1, seed=s)["rgb"].astype(np.float32)
                         for s in range(args.seeds)])  # (S, N, L, H, W, 3)
        print(json.dumps({"run": run, "d_min": wm.cfg.objective.d_min, "windows": len(items), "seeds": args.seeds,
                          "pixel_std_across_seeds": round(float(outs.std(axis=0).mean()), 2)}))


if __name__ == "__main__":
    main()
