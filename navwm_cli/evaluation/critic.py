"""How well a judge ranks imagined candidates: the measure behind ``navwm critic evaluate``.

The planner keeps the cheapest candidate of a plan step, so what matters of a cost is how it orders
the candidates of one state for one goal. For every group (a start state, a judged world model's
imagination of its candidates, one goal) of a critic data directory (:mod:`navwm_cli.planning.critic_data`:
apartments the critic never trained on), a judge's costs are compared with the true geodesic
distance from each candidate's true end to the goal:

- ``spearman``: the rank correlation of cost and true distance within the group, averaged over the
  groups (a group whose true distances are all equal is left out; a constant cost counts 0);
- ``regret``: metres between the true distance of the judge's cheapest candidate and the best
  candidate's, averaged over groups: what choosing by this judge costs;
- ``top1``: the share of groups where the cheapest candidate is within 0.25 m of the best.

Pooled over groups, a correlation would mostly say which goals are far (a judge that ignores the
candidates entirely would score well), so every figure is within a group. The judges beside the
critic: the weight-free recipes the planner uses today (on the final frame, the only frame stored),
the goal network's ``distance`` head, and two controls that read no imagination: ``straight`` (the
straight line from the commanded end to the goal: point goals, the only kind whose position the
planner knows) and ``random``; for image goals also ``true-position``, the straight line from the
commanded end to where the goal view really is, which no judge of one frame knows: how far locating
the goal alone would take a judge. Image goals are also split by whether the goal's place is in view
from the start state (:func:`goal_in_view`): a judge reading one frame can see where the goal is only
then. Contacts: the AUC of the critic's contact probability against whether the rollout touched an
obstacle.

Where the data holds the true rendered frames (the ``oracle`` imaginer), every judge's row on a
learned imagination also says how far its costs there order the candidates as its costs on the true
frames do (``true_agreement``: the within-group rank correlation of the two): what the imagination
gives the judge of what the true futures would, apart from how good the judge itself is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from navwm_cli.metrics.critic import auc, rank_quality
from navwm_cli.metrics.distance import rank_correlation
from navwm_cli.models.critic import KINDS

IN_VIEW_SLACK = 0.3  # metres: the depth in the goal's column may stop this much short of the goal
TRUE_FRAMES = "oracle"  # the imaginer whose frames are the simulator's own renders


def goal_in_view(depth: np.ndarray, xy: np.ndarray, fov_deg: float, slack: float = IN_VIEW_SLACK) -> bool:
    """Whether the place ``xy`` (robot frame, x forward, y left, metres) is in view in a depth frame (H, W) of
    metric z-depth: it projects inside the horizontal field of view, and the median depth of its image
    column over the middle half of the rows reaches it (within ``slack``), so no wall stands in between."""
    x, y = float(xy[0]), float(xy[1])
    if x <= 0.1:
        return False
    H, W = depth.shape
    f = (W / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    col = (W - 1) / 2.0 - f * y / x
    if not 0.0 <= col <= W - 1:
        return False
    column = np.asarray(depth[H // 4: H - H // 4, int(round(col))], dtype=np.float64)
    return bool(np.median(column) >= x - slack)


# ------------------------------------------------------------------------------------- judges


def recipe_judges(critics: dict[str, str]) -> dict[str, dict[str, str]]:
    """Scorer specs per goal kind of every judge ``navwm critic evaluate`` compares: each critic
    (NAME -> checkpoint spec), the weight-free recipes of the planning section without their episode
    memories (on the final frame: ``revisit`` and ``avoid-seen`` need a drive, ``frames=min`` every
    frame), and the goal network's distance head."""
    judges = {name: {kind: f"critic:checkpoint={spec}" for kind in KINDS} for name, spec in critics.items()}
    judges["recipe"] = {"image": "latent-l2:pool=8 + 0.4*clearance", "text": "textimage + 0.4*clearance",
                        "point": "point"}
    judges["distance-head"] = {"image": "distance"}
    return judges


def _raw_goal(z: dict[str, np.ndarray], s: int, kind: str, g: int) -> Any:
    if kind == "image":
        return z["image_goal"][s, g]
    if kind == "text":
        return str(z["text"][s, g])
    return z["point_goal"][s, g].astype(np.float64)  # the robot's frame at the state is the odometry frame here


def evaluate_judges(roots: list[Any], judges: dict[str, dict[str, str]], robot: Any,
                    progress: Callable[[int, int], None] | None = None, seed: int = 0) -> dict[str, Any]:
    """Every judge's costs for every group of the critic data under ``roots`` and their rank quality,
    per judge, goal kind and imagining model; also the controls ``straight`` (point goals) and
    ``random``, and each critic's contact AUC (module docstring)."""
    from pathlib import Path

    from navwm_cli.data.critic import critic_files, load_state_file, world_to_frame_batch
    from navwm_cli.planning.command import resolve_scorer
    from navwm_cli.scoring.base import Imagination, observe_scorer, reset_scorer

    files = [f for r in roots for f in critic_files(Path(r))]
    scorers = {(name, kind): resolve_scorer(spec, "text" if kind == "text" else kind)
               for name, specs in judges.items() for kind, spec in specs.items()}
    costs: dict[tuple[str, str, str], list[np.ndarray]] = {}
    labels: dict[tuple[str, str], list[np.ndarray]] = {}
    states: dict[tuple[str, str], list[int]] = {}  # each group's start state, for the intervals
    in_view: dict[tuple[str, str], list[bool]] = {}  # image groups: whether the goal's place is in view
    state_id = 0
    contact: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    rng = np.random.default_rng(seed)
    for done, path in enumerate(files):
        z = load_state_file(path)
        imaginers = [str(v) for v in z["imaginers"]]
        S, N = z["frames"].shape[0], z["frames"].shape[2]
        places = world_to_frame_batch(z["pose"].astype(np.float64), z["image_goal_pose"][..., :2])  # (S, G, 2)
        for s in range(S):
            state_id += 1
            touched = z["collided"][s].any(-1)  # (N,)
            depth_now = z["depth"][s].astype(np.float32)
            seen = [goal_in_view(depth_now, where, robot.fov_deg) for where in places[s]]  # per image goal
            for m, imaginer in enumerate(imaginers):
                depth = z["frame_depth"][s, m].astype(np.float32)
                imagination = Imagination(rgb=z["frames"][s, m][:, None], waypoints=z["waypoints"][s, m].astype(np.float64),
                                          pose=np.zeros(3), depth=None if (depth < 0).all() else depth[:, None],
                                          current=z["rgb"][s])
                for kind in KINDS:
                    G = z[f"label_{kind}"].shape[1]
                    for g in range(G):
                        truth = z[f"label_{kind}"][s, g].astype(np.float64)
                        labels.setdefault((kind, imaginer), []).append(truth)
                        states.setdefault((kind, imaginer), []).append(state_id)
                        for (name, k), scorer in scorers.items():
                            if k != kind:
                                continue
                            reset_scorer(scorer)
                            observe_scorer(scorer, z["rgb"][s], depth_now, np.zeros(3), robot)
                            c = scorer.score(imagination, scorer.encode_goal(_raw_goal(z, s, kind, g)))
                            costs.setdefault((name, kind, imaginer), []).append(np.asarray(c, np.float64))
                        end = z["waypoints"][s, m][:, -1, :2]
                        if kind == "point":
                            costs.setdefault(("straight", kind, imaginer), []).append(
                                np.linalg.norm(end - z["point_goal"][s, g], axis=1))
                        if kind == "image":
                            costs.setdefault(("true-position", kind, imaginer), []).append(
                                np.linalg.norm(end - places[s, g], axis=1))
                            in_view.setdefault((kind, imaginer), []).append(seen[g])
                        costs.setdefault(("random", kind, imaginer), []).append(rng.random(N))
                for (name, kind), scorer in scorers.items():
                    if kind == "point" and hasattr(scorer, "critic"):
                        observe_scorer(scorer, z["rgb"][s], depth_now, np.zeros(3), robot)
                        _, p = scorer.critic.judge(z["rgb"][s], depth_now, z["frames"][s, m],
                                                   None if (depth < 0).all() else depth, z["waypoints"][s, m],
                                                   scorer.encode_goal(_raw_goal(z, s, "point", 0)), np.zeros(3))
                        contact.setdefault((name, imaginer), []).append((p, touched))
        if progress is not None:
            progress(done + 1, len(files))
    rows, everywhere = [], {}
    for (name, kind, imaginer), parts in sorted(costs.items()):
        q = rank_quality(np.stack(parts), np.stack(labels[(kind, imaginer)]), np.array(states[(kind, imaginer)]), seed=seed)
        true = costs.get((name, kind, TRUE_FRAMES))
        if true is not None and imaginer != TRUE_FRAMES:  # the same groups in the same order
            q["true_agreement"] = float(np.mean([rank_correlation(a, b) for a, b in zip(parts, true, strict=True)]))
        rows.append({"judge": name, "kind": kind, "imaginer": imaginer, **q})
        pooled_costs, pooled_labels, pooled_states, pooled_view = everywhere.setdefault((name, kind), ([], [], [], []))
        pooled_costs.extend(parts)
        pooled_labels.extend(labels[(kind, imaginer)])
        pooled_states.extend(states[(kind, imaginer)])
        pooled_view.extend(in_view.get((kind, imaginer), []))
    # each judge and kind over every imagining model, resampling whole states (a state's models together);
    # image goals also split by whether the goal's place is in view from the start
    pooled = []
    for (name, kind), (c, t, ids, view) in sorted(everywhere.items()):
        c, t, ids = np.stack(c), np.stack(t), np.array(ids)
        pooled.append({"judge": name, "kind": kind, "imaginer": "all", **rank_quality(c, t, ids, seed=seed)})
        if view:
            v = np.array(view)
            for label, mask in (("all, goal in view", v), ("all, goal out of view", ~v)):
                if mask.any():
                    pooled.append({"judge": name, "kind": kind, "imaginer": label,
                                   **rank_quality(c[mask], t[mask], ids[mask], seed=seed)})
    aucs = [{"judge": name, "imaginer": imaginer,
             "auc": auc(np.concatenate([p for p, _ in v]), np.concatenate([t for _, t in v]))}
            for (name, imaginer), v in sorted(contact.items())]
    return {"rows": rows, "pooled": pooled, "contact_auc": aucs, "files": len(files), "states": state_id}
