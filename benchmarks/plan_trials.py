"""Closed-loop CEM trials in a simulator apartment: anchor vs random initialisation.

Two fixed, seeded trial sets: (a) image goals about 2 m away, (b) point goals behind a corner
(no line of sight from the start, geodesic >= 1.2 x straight-line distance). Each trial runs with
anchor and with random initialisation on the same episodes, and a Markdown table of success
rate, SPL, collisions, steps and time per plan step is printed.

    python benchmarks/plan_trials.py                       # the oracle world model (upper bound)
    python benchmarks/plan_trials.py --checkpoint runs/unet3d-tiny-apt7

Scorers (printed in the output): by default the weight-free
``navwm_cli.planning.command.WEIGHT_FREE_IMAGE_SCORER`` for image goals and ``point`` (with its
occupancy memory) for point goals; any scorer spec with --image-scorer / --point-scorer. The
trial sets are ``navwm_cli.evaluation.trials``; the loop is ``planning.run_episode``, the
summary ``metrics.navigation.summarize``. The scorers of earlier tables in docs/results.md are
specs now (same costs up to rounding): ``pooled-l2`` is ``0.25*latent-l2:pool=8`` (pixels in
[0, 1] instead of [-1, 1]), ``pooled-l2+depth`` is ``0.25*latent-l2:pool=8 + 0.1*clearance``,
``endpoint-depth`` is ``point:memory=false,obstacle_weight=0 + 3*clearance``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navwm_cli.evaluation.trials import corner_trials, image_trials
from navwm_cli.metrics.navigation import summarize
from navwm_cli.planning import CEM, CEMConfig, MPCConfig, OracleModel, load_world_model, run_episode
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER, resolve_scorer
from navwm_cli.sim import make_env


def row(name: str, records: list[Any]) -> str:
    s = summarize(r.to_dict() for r in records)
    return (f"| {name} | {len(records)} | {s['success_rate']:.2f} | {s['spl']:.2f} | {s['collisions']:.2f} | "
            f"{s['steps']:.1f} | {s['seconds_per_plan']:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="apartment-7")
    ap.add_argument("--checkpoint", default=None, help="a trained world model (default: the oracle)")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--elites", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--execute", type=int, default=4, help="commands executed per plan step")
    ap.add_argument("--max-steps", type=int, default=60, help="step budget per episode (4 steps = 1 s)")
    ap.add_argument("--all-frames", action="store_true", help="oracle renders all L frames (default: final only)")
    ap.add_argument("--tasks", default="image,point")
    ap.add_argument("--inits", default="anchor,random")
    ap.add_argument("--image-scorer", default=str(WEIGHT_FREE_IMAGE_SCORER),
                    help=f"an image scorer spec (default {WEIGHT_FREE_IMAGE_SCORER})")
    ap.add_argument("--point-scorer", default="point", help="a point scorer spec (default point)")
    ap.add_argument("--mean", action="store_true", help="the world model imagines its posterior mean, not a sample")
    ap.add_argument("--verbose", action="store_true", help="print every trial's outcome to stderr")
    args = ap.parse_args()

    scorers = {"image": resolve_scorer(args.image_scorer, "image"), "point": resolve_scorer(args.point_scorer, "point")}
    if args.checkpoint:
        model: Any = load_world_model(args.checkpoint, mean=args.mean)
        env = make_env(args.scene, image_size=model.image_size)
        label = f"world model {args.checkpoint} ({'posterior mean' if args.mean else 'one-step sample'})"
    else:
        env = make_env(args.scene)
        model = OracleModel(env, final_frame_only=not args.all_frames)
        label = f"oracle ({'all frames' if args.all_frames else 'final frame only'})"
    trials = {"image": image_trials(env.spec, args.trials, args.seed),
              "point": corner_trials(env.spec, args.trials, args.seed)}
    mpc = MPCConfig(execute_steps=args.execute, max_steps=args.max_steps)
    print(f"# plan trials: {args.scene}, {label}")
    print(f"CEM samples={args.samples} elites={args.elites} iterations={args.iterations}; execute {args.execute} "
          f"commands per plan; budget {args.max_steps} steps; scorers: "
          f"image={args.image_scorer}, point={args.point_scorer}")
    print("| task / init | trials | success | SPL | collisions | steps | s / plan step |")
    print("|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for task in args.tasks.split(","):
        geo = np.mean([e.geodesic_distance for e in trials[task]])
        for init in args.inits.split(","):
            cem = CEM(CEMConfig(samples=args.samples, elites=min(args.elites, args.samples),
                                iterations=args.iterations, init=init, seed=args.seed))
            records = [run_episode(env, ep, model, scorers[task], cem, mpc, seed=args.seed + i)[0]
                       for i, ep in enumerate(trials[task])]
            if args.verbose:
                for r in records:
                    print(f"  {r.episode_id} {init}: {'ok' if r.success else 'FAIL'} final {r.final_distance:.2f} m "
                          f"of {r.geodesic_distance:.2f}, {r.steps} steps, {r.collisions} collisions", file=sys.stderr)
            print(row(f"{task} (geodesic {geo:.1f} m) / {init}", records), flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


if __name__ == "__main__":
    main()
