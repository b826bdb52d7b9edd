"""Closed-loop CEM trials in a simulator apartment: anchor vs random initialisation.

Two fixed, seeded trial sets: (a) image goals about 2 m away, (b) point goals behind a corner
(no line of sight from the start, geodesic >= 1.2 x straight-line distance). Each trial runs with
anchor and with random initialisation on the same episodes, and a Markdown table of success
rate, SPL, collisions, steps and time per plan step is printed.

    python benchmarks/plan_trials.py                       # the oracle world model (upper bound)
    python benchmarks/plan_trials.py --checkpoint runs/unet3d-tiny-apt7

Scorers (printed in the output): by default the registered, weight-free
``navwm_cli.planning.command.WEIGHT_FREE_IMAGE_SCORER`` for image goals and ``point`` (with its
occupancy memory) for point goals; any registered scorer spec with --image-scorer /
--point-scorer. This file's own scorers reproduce earlier tables of docs/results.md:
``pooled-l2`` = mean squared error of 8x8-average-pooled final frames (pixels in [0, 1]) against
the goal frame, + 0.1 x the obstacle term (``pooled-l2+depth``); ``endpoint-depth`` = distance from
the trajectory's end to the goal point + 3 x the obstacle term. The obstacle term is
``scoring.point.nearest_obstacle_penalty``: how far the nearest non-floor depth straight ahead in
each imagined frame falls inside 0.5 m (0 in the open, 1 at 0 m).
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

from navwm_cli.planning import CEM, CEMConfig, MPCConfig, OracleModel, load_world_model, run_episode
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER
from navwm_cli.scoring.base import GoalScorer, Imagination
from navwm_cli.scoring.terms import nearest_obstacle_penalty
from navwm_cli.sim import make_env
from navwm_cli.sim.expert import line_of_sight, plan_path, planning_grid
from navwm_cli.sim.tasks import Episode, align_to_path, make_episodes


def pool(frames: np.ndarray, cell: int) -> np.ndarray:
    """(..., H, W, 3) uint8 -> (..., H / cell, W / cell, 3) float means in [0, 1]."""
    *lead, H, W, C = frames.shape
    x = frames.reshape(*lead, H // cell, cell, W // cell, cell, C).astype(np.float32) / 255.0
    return x.mean(axis=(-4, -2))


class PooledL2(GoalScorer):
    """Image goal: MSE of 8 x 8-pooled final frames to the goal frame (no weights)."""

    scorer_id = "pooled-l2"
    goal_kind = "image"

    def encode_goal(self, goal: Any) -> np.ndarray:
        self.check_goal(goal)
        return pool(np.asarray(goal), 8)  # (h, w, 3)

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        last = pool(imagination.rgb[:, -1], 8)  # (N, h, w, 3)
        return ((last - goal_state) ** 2).mean(axis=(1, 2, 3))


def obstacle(imagination: Imagination) -> np.ndarray | float:
    """``scoring.point.nearest_obstacle_penalty`` of the imagined depth (0 without depth)."""
    return 0.0 if imagination.depth is None else nearest_obstacle_penalty(imagination.depth)


class PooledL2Depth(PooledL2):
    """Image goal: ``pooled-l2`` + 0.1 x the depth obstacle term (keeps it off the walls)."""

    scorer_id = "pooled-l2+depth"

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        return super().score(imagination, goal_state) + 0.1 * obstacle(imagination)


class EndpointDepth(GoalScorer):
    """Point goal: end-point distance + an obstacle term from the imagined central depth."""

    scorer_id = "endpoint-depth"
    goal_kind = "point"

    def encode_goal(self, goal: Any) -> np.ndarray:
        self.check_goal(goal)
        return np.asarray(goal, dtype=np.float64)

    def score(self, imagination: Imagination, goal_state: np.ndarray) -> np.ndarray:
        distance = np.linalg.norm(imagination.endpoints_odom() - goal_state, axis=1)  # (N,)
        return distance + 3.0 * obstacle(imagination)


#: The registered scorers the trials use by default (weight-free: no LPIPS weights on a bare machine).
#: In latent-l2's units (pixels in [-1, 1]), 0.4 x the obstacle term and 0.05 per revisit are
#: ``pooled-l2+depth``'s 0.1 and 0.0125 in its [0, 1] units: the same costs, times 4.
IMAGE_SCORER = str(WEIGHT_FREE_IMAGE_SCORER)
POINT_SCORER = "point"
#: This file's own scorers, as the earlier tables of docs/results.md used them.
LEGACY: dict[str, type[GoalScorer]] = {}


def image_trials(spec: Any, n: int, seed: int) -> list[Episode]:
    """Image goals 1.6-2.4 m away along the shortest path, posed as on a recorded traversal
    (``sim.tasks.align_to_path``)."""
    return align_to_path(spec, make_episodes(spec, "image", n, seed, min_geodesic=1.6, max_geodesic=2.4), seed)


def detour(path: np.ndarray) -> float:
    """How far (m) the shortest path strays from the straight start-goal segment."""
    a, b = path[0], path[-1]
    d = (b - a) / max(np.linalg.norm(b - a), 1e-9)
    rel = path - a
    return float(np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])))


def corner_trials(spec: Any, n: int, seed: int) -> list[Episode]:
    """Point goals 2-3.5 m away along the shortest path, hidden behind a corner from the start.

    Behind a corner: no line of sight start -> goal on the inflated grid, geodesic >= 1.15 x the
    straight-line distance, and the shortest path bends round a corner within 1.2 m of the straight
    line (a goal across a wall with the door far away is a search problem, not a corner).
    """
    grid = planning_grid(spec)
    picked: list[Episode] = []
    for ep in make_episodes(spec, "point", 40 * n, seed, min_geodesic=2.0, max_geodesic=3.5):
        straight = float(np.hypot(*(np.subtract(ep.goal_pose[:2], ep.start_pose[:2]))))
        path = plan_path(spec, ep.start_pose[:2], ep.goal_pose[:2])
        if (ep.geodesic_distance >= 1.15 * straight and detour(path) <= 1.2
                and not line_of_sight(grid, ep.start_pose[:2], ep.goal_pose[:2])):
            picked.append(ep)
        if len(picked) == n:
            return picked
    raise SystemExit(f"only {len(picked)} corner trials found in {spec.name}; lower --trials")


LEGACY.update({"pooled-l2": PooledL2, "pooled-l2+depth": PooledL2Depth, "endpoint-depth": EndpointDepth})


def summarise(name: str, records: list[Any]) -> str:
    sr = np.mean([r.success for r in records])
    spl = np.mean([r.spl for r in records])
    col = np.mean([r.collisions for r in records])
    steps = np.mean([r.steps for r in records])
    tps = np.mean([r.seconds_per_plan for r in records])
    return f"| {name} | {len(records)} | {sr:.2f} | {spl:.2f} | {col:.2f} | {steps:.1f} | {tps:.2f} |"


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
    ap.add_argument("--image-scorer", default=IMAGE_SCORER,
                    help=f"a registered image scorer, ID or ID:key=value,... (default {IMAGE_SCORER}), or {LEGACY}")
    ap.add_argument("--point-scorer", default=POINT_SCORER,
                    help=f"a registered point scorer (default {POINT_SCORER}), or endpoint-depth")
    ap.add_argument("--mean", action="store_true", help="the world model imagines its posterior mean, not a sample")
    ap.add_argument("--verbose", action="store_true", help="print every trial's outcome to stderr")
    args = ap.parse_args()

    from navwm_cli.planning.command import resolve_scorer

    scorers: dict[str, GoalScorer] = {
        kind: LEGACY[spec]() if spec in LEGACY else resolve_scorer(spec, kind)
        for kind, spec in (("image", args.image_scorer), ("point", args.point_scorer))
    }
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
            print(summarise(f"{task} (geodesic {geo:.1f} m) / {init}", records), flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s in all", file=sys.stderr)


if __name__ == "__main__":
    main()
