"""PSNR per future-frame index of a checkpoint beside copy-the-current-frame and the warp, with its action gain.

    python benchmarks/quick_eval.py RUN_DIR DATASET [DATASET ...] [--steps 1] [--mean] [--limit 128] [--split all]

Every row is also scored with the actions permuted across windows (``--no-shuffle`` skips it):
``action_gain`` is PSNR with true minus with permuted actions, over all frames and frames 6-11.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from navwm_cli.evaluation.generation import LATE, copy_baseline, evaluate, test_windows, warp_method
from navwm_cli.world.model import WorldModel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("data", nargs="+")
    ap.add_argument("--steps", type=int, nargs="+", default=[1])
    ap.add_argument("--limit", type=int, default=128)
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--split", default="test", help="test, train or all (a scene the model never saw)")
    ap.add_argument("--mean", action="store_true", help="also the one-pass posterior mean (t = 0, d = d_min)")
    ap.add_argument("--temperature", type=float, nargs="+", default=[1.0], help="scales of the starting noise")
    ap.add_argument("--flow", action="store_true", help="also plain flow-matching integration (d = d_min) per --steps")
    ap.add_argument("--online", action="store_true", help="the online weights instead of the EMA")
    ap.add_argument("--no-shuffle", action="store_true", help="skip the permuted-actions runs")
    args = ap.parse_args()
    wm = WorldModel.from_checkpoint(args.run, ema=not args.online)
    ds, idx = test_windows(args.data, wm.cfg.data, wm.image_size, every=args.every, limit=args.limit, split=args.split)
    rows = [(evaluate(copy_baseline, ds, idx, "copy"), None)]
    predictors = []
    if ds.with_depth:
        predictors.append(("warp", warp_method(wm.cfg).predict))
    for s in args.steps:
        for tau in args.temperature:
            name = f"model-{s}step" + (f"-T{tau:g}" if tau != 1.0 else "")
            predictors.append((name, lambda c, a, d, s=s, tau=tau: wm.imagine(c, a, steps=s, temperature=tau,
                                                                              context_depth=d)["rgb"]))
    if args.flow:
        for s in args.steps:
            predictors.append((f"flow-{s}step", lambda c, a, d, s=s: wm.imagine(c, a, steps=s, flow=True,
                                                                                context_depth=d)["rgb"]))
    if args.mean:
        predictors.append(("model-mean", lambda c, a, d: wm.imagine(c, a, mean=True, context_depth=d)["rgb"]))
    for name, predict in predictors:
        true = evaluate(predict, ds, idx, name)
        rows.append((true, None if args.no_shuffle else evaluate(predict, ds, idx, name, shuffle_actions=True)))
    for r, shuffled in rows:
        line = {"method": r.method, "mean_psnr": round(r.mean_psnr, 3), "windows": r.windows, "per_index": r.psnr_per_index}
        if shuffled is not None:
            gain = np.subtract(r.psnr_per_index, shuffled.psnr_per_index)
            line.update(action_gain=round(float(gain.mean()), 3), action_gain_late=round(float(gain[LATE].mean()), 3))
        print(json.dumps(line))


if __name__ == "__main__":
    main()
