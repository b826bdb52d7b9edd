"""Time per plan step (CEM 32 x 5, image goal): batched imagination vs a per-candidate loop, same run.

    python benchmarks/plan_step.py --checkpoint runs/unet3d-tiny-apt7 [--device cuda] [--repeats 3]
    python benchmarks/plan_step.py --checkpoint oracle          # the simulator as the model

The per-candidate loop calls the same model once per candidate (batch 1) inside each iteration;
everything else (the scorer, CEM) is identical, so the difference is the batching alone.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from plan_trials import PooledL2

from navwm_cli.planning import CEM, CEMConfig, OracleModel
from navwm_cli.planning.models import WorldModelAdapter
from navwm_cli.sim import make_env


class PerCandidate:
    """The same model, imagining one candidate per call."""

    def __init__(self, model: Any) -> None:
        self.model = model
        for name in ("horizon", "context_frames", "image_size", "dt", "max_v", "max_w"):
            setattr(self, name, getattr(model, name))

    def imagine(self, context: np.ndarray, actions: np.ndarray, velocities: np.ndarray, seed: int = 0) -> dict[str, Any]:
        outs = [self.model.imagine(context[n:n + 1], actions[n:n + 1], velocities=velocities[n:n + 1], seed=seed)
                for n in range(len(actions))]
        depth = None if outs[0]["depth"] is None else np.concatenate([o["depth"] for o in outs])
        return {"rgb": np.concatenate([o["rgb"] for o in outs]), "depth": depth, "latents": None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="runs/unet3d-tiny-apt7", help="a checkpoint, or 'oracle'")
    ap.add_argument("--scene", default="apartment-7")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=5)
    args = ap.parse_args()

    if args.checkpoint == "oracle":
        env = make_env(args.scene)
        model: Any = OracleModel(env)
    else:
        from navwm_cli.world.model import WorldModel

        model = WorldModelAdapter(WorldModel.from_checkpoint(args.checkpoint, device=args.device))
        env = make_env(args.scene, image_size=model.image_size)
    rng = np.random.default_rng(0)
    start = env.sample_free_pose(rng)
    env.set_pose(start)
    current = env.render().rgb
    goal = env.render_at(env.sample_free_pose(rng)).rgb
    scorer = PooledL2()
    state = scorer.encode_goal(goal)
    cem = CEM(CEMConfig(samples=args.samples, iterations=args.iterations))
    print(f"# plan step: {args.checkpoint} on {args.device}, CEM {args.samples} x {args.iterations}, image goal")
    print(f"| imagination | s / plan step (median of {args.repeats}) | model s | scorer s |")
    print("|---|---|---|---|")
    for label, m in (("batched (1 call / iteration)", model), ("per-candidate loop", PerCandidate(model))):
        cem.plan(m, current, state, scorer)  # warm-up
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = cem.plan(m, current, state, scorer)
            runs.append((time.perf_counter() - t0, r.model_seconds, r.scorer_seconds))
        total, model_s, scorer_s = np.median(np.array(runs), axis=0)
        print(f"| {label} | {total:.3f} | {model_s:.3f} | {scorer_s:.4f} |", flush=True)


if __name__ == "__main__":
    main()
