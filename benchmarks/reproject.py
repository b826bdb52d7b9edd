"""Milliseconds per call of ``reproject`` and ``warp_with_fill`` against their reference implementation
(in ``tests/test_geometry.py``), on the planner's batch, in one run (a script, not a test).

    python benchmarks/reproject.py [--threads 1] [--repeats 15] [--batch 33] [--poses 11]

The planner's batch: one current 64x64 RGB-D frame for each of 33 CEM candidates, 11 future poses each,
supersample 2, FOV 90. Calls of the two implementations alternate, so that a machine shared with other
work slows both alike; each row gives the median and the fastest of ``--repeats`` calls after one
warm-up, and the ratio of the medians. The outputs are compared bit for bit first.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's navwm_cli and tests

from navwm_cli.geometry import reproject, warp_with_fill
from tests.test_geometry import (
    differing,
    realistic_inputs,
    reference_reproject,
    reference_warp_with_fill,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--batch", type=int, default=33)
    parser.add_argument("--poses", type=int, default=11)
    parser.add_argument("--supersample", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rgb, depth, poses = realistic_inputs(1, args.poses, 64, seed=0)
    poses = realistic_inputs(args.batch, args.poses, 64, seed=1)[2]  # a different pose sequence per candidate
    rgb, depth = rgb.expand(args.batch, -1, -1, -1).contiguous(), depth.expand(args.batch, -1, -1).contiguous()
    call = (rgb, depth, poses, 90.0, args.supersample)
    print(f"B={args.batch}, L={args.poses}, 64x64, supersample {args.supersample}, "
          f"{torch.get_num_threads()} thread(s), torch {torch.__version__}\n")
    print("| function | reference ms (median / min) | new ms (median / min) | speed-up | differing pixels |")
    print("|---|---|---|---|---|")
    for name, new, ref in (("reproject", reproject, reference_reproject),
                           ("warp_with_fill", warp_with_fill, reference_warp_with_fill)):
        bad, total = differing(new(*call), ref(*call))
        times: dict[str, list[float]] = {"ref": [], "new": []}
        for _ in range(args.repeats):
            for key, fn in (("ref", ref), ("new", new)):
                start = time.perf_counter()
                fn(*call)
                times[key].append((time.perf_counter() - start) * 1e3)
        r, n = statistics.median(times["ref"]), statistics.median(times["new"])
        print(f"| {name} | {r:.1f} / {min(times['ref']):.1f} | {n:.1f} / {min(times['new']):.1f} | "
              f"{r / n:.2f}x | {bad} of {total} |")


if __name__ == "__main__":
    main()
