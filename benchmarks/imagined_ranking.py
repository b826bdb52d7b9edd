"""Does one imagination order the candidates as the true futures would? The image recipe's term on re-imagined candidates.

    python benchmarks/imagined_ranking.py --data data/critic-val [--data ...] \
        --model teacher=shipped:unet3d-cpu-apartments --model student=shipped:unet3d-cpu-distilled-apartments \
        [--seeds 1,2] [--states-per-scene 20] [--clearance 0.4 [--clearance-depth seen]] [--out FILE.json]

For every start state of critic data that holds the true rendered frames (``navwm critic collect``
with the ``oracle`` imaginer), each ``--model`` imagines the state's candidates again, once per seed of
``--seeds`` (the posterior mean the planner imagines, one pass, its starting noise drawn from that
seed), and the image recipe's goal term (``latent-l2:pool=8`` on the last frame; with ``--clearance W``
plus W times the ``clearance`` term on the last frame's depth, the recipe as ``navwm critic evaluate``
applies it; with ``--clearance-depth seen``, on the start state's real depth frame seen from the last
pose, ``clearance:depth=seen``, for the imagined candidates and not the true frames) scores them for
each image goal. Per model and seed, averaged over the (state, goal) groups:

- ``agreement with the true frames``: the within-group rank correlation of those costs with the same
  term on the true frames (what the imagination gives the term of what the true futures would);
- ``agreement with its first seed``: the same correlation against the model's own costs from the
  first seed (1.0 for that seed): how much of a ranking the starting noise decides;
- ``regret``: metres of true geodesic distance lost by taking the cheapest candidate.

Image goals are also split by whether the goal's place is in view from the start state. The
intervals are normal over groups: they treat the goals of one start state as independent, so they
are narrower than resampling whole states would give (``navwm critic evaluate`` resamples states).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from navwm_cli.config import RobotSection
from navwm_cli.data.critic import critic_files, load_state_file, world_to_frame_batch
from navwm_cli.evaluation.critic import TRUE_FRAMES, goal_in_view
from navwm_cli.metrics.distance import rank_correlation
from navwm_cli.motion import integrate_unicycle, waypoints_to_actions
from navwm_cli.planning.models import load_world_model
from navwm_cli.scoring.base import Imagination
from navwm_cli.scoring.latent_l2 import LatentL2Scorer
from navwm_cli.scoring.terms import inside_clearance, nearest_obstacle_penalty, seen_obstacle_distance


def _costs(scorer: LatentL2Scorer, rgb: np.ndarray, depth: np.ndarray, goals: np.ndarray, clearance: float,
           robot: RobotSection, seen: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(G, N) the cost of N last frames (N, H, W, 3) with their depth (N, H, W) for each of G goal images;
    with ``seen`` (the real depth frame (H, W), the last poses (N, 3)) the clearance reads that frame."""
    imagination = Imagination(rgb=rgb[:, None], waypoints=np.zeros((len(rgb), 1, 3)), pose=np.zeros(3))
    term = np.stack([scorer.score(imagination, scorer.encode_goal(g)) for g in goals])
    if clearance and seen is not None:
        nearest = seen_obstacle_distance(seen[0], seen[1][:, None], robot.camera_height, robot.fov_deg)
        term = term + clearance * inside_clearance(nearest, 0.5)[None]
    elif clearance:
        term = term + clearance * nearest_obstacle_penalty(depth[:, None], camera_height=robot.camera_height,
                                                           fov_deg=robot.fov_deg)[None]
    return term


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", action="append", required=True, help="critic data with the oracle imaginer")
    ap.add_argument("--model", action="append", required=True, help="NAME=SPEC, a world model (repeatable)")
    ap.add_argument("--seeds", default="1,2", help="seeds of the starting noise, comma-separated")
    ap.add_argument("--states-per-scene", type=int, default=None, help="the first N states of each scene")
    ap.add_argument("--clearance", type=float, default=0.0, help="weight of the clearance term (0: the goal term alone)")
    ap.add_argument("--clearance-depth", choices=("imagined", "seen"), default="imagined",
                    help="the depth the imagined candidates' clearance reads (the true frames read their own)")
    ap.add_argument("--out", type=Path, default=None, help="write the per-group figures here (JSON)")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    models = {name: load_world_model(spec, mean=True) for name, spec in (m.split("=", 1) for m in args.model)}
    robot = RobotSection()
    scorer = LatentL2Scorer(pool=8)
    groups: list[dict] = []
    for root in args.data:
        done: dict[str, int] = {}
        for path in critic_files(Path(root)):
            z = load_state_file(path)
            imaginers = [str(i) for i in z["imaginers"]]
            if TRUE_FRAMES not in imaginers:
                raise SystemExit(f"--data {root}: {path.name} has no {TRUE_FRAMES!r} imaginer (navwm critic collect "
                                 f"--set 'critic.imaginers=[..., {TRUE_FRAMES}]')")
            true_m = imaginers.index(TRUE_FRAMES)
            places = world_to_frame_batch(z["pose"].astype(np.float64), z["image_goal_pose"][..., :2])
            scene = path.parent.name
            for s in range(len(z["pose"])):
                if args.states_per_scene is not None and done.get(scene, 0) >= args.states_per_scene:
                    break
                done[scene] = done.get(scene, 0) + 1
                commands = z["commands"][s].astype(np.float64)  # (N, L, 2)
                N = len(commands)
                waypoints = integrate_unicycle(commands, robot.dt)  # (N, L, 3)
                actions = waypoints_to_actions(waypoints)
                context = np.broadcast_to(z["rgb"][s][None, None], (N, 1, *z["rgb"][s].shape))
                depth = np.broadcast_to(z["depth"][s].astype(np.float32)[None, None], (N, 1, *z["depth"][s].shape))
                goals = z["image_goal"][s]
                truth = _costs(scorer, z["frames"][s, true_m], z["frame_depth"][s, true_m].astype(np.float32), goals,
                               args.clearance, robot)  # (G, N)
                seen = (z["depth"][s].astype(np.float32), waypoints[:, -1]) if args.clearance_depth == "seen" else None
                costs = {}
                for name, m in models.items():
                    for seed in seeds:
                        out = m.imagine(context, actions, seed=seed, context_depth=depth)
                        costs[(name, seed)] = _costs(scorer, out["rgb"][:, -1], np.asarray(out["depth"])[:, -1],
                                                     goals, args.clearance, robot, seen)
                depth_now = z["depth"][s].astype(np.float32)
                for g in range(len(goals)):
                    labels = z["label_image"][s, g].astype(np.float64)
                    row = {"scene": scene, "state": s, "goal": g,
                           "in_view": goal_in_view(depth_now, places[s, g], robot.fov_deg)}
                    for (name, seed), c in costs.items():
                        row[f"{name}@{seed}"] = {
                            "true": rank_correlation(c[g], truth[g]),
                            "self": rank_correlation(c[g], costs[(name, seeds[0])][g]),
                            "regret": float(labels[np.argmin(c[g])] - labels.min())}
                    row["true frames"] = {"true": 1.0, "self": 1.0,
                                          "regret": float(labels[np.argmin(truth[g])] - labels.min())}
                    groups.append(row)
    keys = [k for k in groups[0] if isinstance(groups[0][k], dict)]
    depth_note = ":depth=seen (the true frames: their own depth)" if args.clearance_depth == "seen" else ""
    print("# cost: latent-l2:pool=8 on the last frame"
          + (f" + {args.clearance:g}*clearance{depth_note}" if args.clearance else ""))
    print(f"# {len(groups)} image-goal groups of {len({(r['scene'], r['state']) for r in groups})} start states; "
          "mean [95 % interval, normal] over groups")
    print("| imagined by | goals | agreement with the true frames | agreement with its first seed | regret (m) | groups |")
    print("|---|---|---|---|---|---|")
    for label, keep in (("all", lambda r: True), ("in view", lambda r: r["in_view"]),
                        ("out of view", lambda r: not r["in_view"])):
        rows = [r for r in groups if keep(r)]
        if not rows:
            continue
        for k in keys:
            cells = []
            for fig in ("true", "self", "regret"):
                v = np.array([r[k][fig] for r in rows], dtype=np.float64)
                half = 1.96 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else float("nan")
                cells.append(f"{v.mean():.3f} [{v.mean() - half:.2f}, {v.mean() + half:.2f}]")
            print(f"| {k} | {label} | {' | '.join(cells)} | {len(rows)} |")
    if args.out is not None:
        args.out.write_text(json.dumps({"models": args.model, "seeds": seeds, "groups": groups}, indent=1) + "\n")


if __name__ == "__main__":
    main()
