"""One-step PSNR per future-frame index of a checkpoint against copy-the-current-frame.

    python benchmarks/quick_eval.py RUN_DIR DATASET [--steps 1] [--limit 128]
"""

from __future__ import annotations

import argparse
import json

from navwm_cli.evaluation.generation import copy_baseline, evaluate, test_windows
from navwm_cli.world.model import WorldModel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("data", nargs="+")
    ap.add_argument("--steps", type=int, nargs="+", default=[1])
    ap.add_argument("--limit", type=int, default=128)
    ap.add_argument("--mean", action="store_true", help="also the one-pass posterior mean (t = 0, d = d_min)")
    ap.add_argument("--temperature", type=float, nargs="+", default=[1.0], help="scales of the starting noise")
    ap.add_argument("--flow", action="store_true", help="also plain flow-matching integration (d = d_min) per --steps")
    ap.add_argument("--online", action="store_true", help="the online weights instead of the EMA")
    args = ap.parse_args()
    wm = WorldModel.from_checkpoint(args.run, ema=not args.online)
    ds, idx = test_windows(args.data, wm.cfg.data, wm.image_size, limit=args.limit)
    rows = [evaluate(copy_baseline, ds, idx, "copy")]
    for s in args.steps:
        for tau in args.temperature:
            name = f"model-{s}step" + (f"-T{tau:g}" if tau != 1.0 else "")
            rows.append(evaluate(lambda c, a, s=s, tau=tau: wm.imagine(c, a, steps=s, temperature=tau)["rgb"],
                                 ds, idx, name))
    if args.flow:
        for s in args.steps:
            rows.append(evaluate(lambda c, a, s=s: wm.imagine(c, a, steps=s, flow=True)["rgb"], ds, idx, f"flow-{s}step"))
    if args.mean:
        rows.append(evaluate(lambda c, a: wm.imagine(c, a, mean=True)["rgb"], ds, idx, "model-mean"))
    for r in rows:
        print(json.dumps({"method": r.method, "mean_psnr": round(r.mean_psnr, 3), "windows": r.windows,
                          "per_index": r.psnr_per_index}))


if __name__ == "__main__":
    main()
