"""What ``navwm plan`` does, as a library function: load, plan one step, write the picture."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from navwm_cli.data import format as fmt
from navwm_cli.planning.actions import PlanningError
from navwm_cli.planning.cem import CEM
from navwm_cli.planning.defaults import PLANNER
from navwm_cli.planning.plot import plan_picture
from navwm_cli.scoring.base import GoalScorer
from navwm_cli.scoring.spec import ScorerSpec, TermSpec, build_scorer

#: The image-goal recipe wherever no LPIPS weights exist (``navwm demo``, the benchmarks): 8 x 8-pooled
#: pixel distance + 0.4 x the floor-aware obstacle term + 0.05 per revisit + 1 x the share of waypoints
#: driven into obstacles the real depth has shown. ``str()`` of it is the command line's form:
#: ``latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen``.
WEIGHT_FREE_IMAGE_SCORER = ScorerSpec((TermSpec("latent-l2", options={"pool": 8}), TermSpec("clearance", 0.4),
                                       TermSpec("revisit", 0.05), TermSpec("avoid-seen")))
#: The language-goal recipe with no downloaded weights (the default for text goals): navwm's own
#: text-image encoder on the imagined frame closest to the instruction, with the image recipe's
#: episode terms: ``textimage:frames=min + 0.4*clearance + 0.05*revisit + avoid-seen``. Chosen on
#: validation apartments 5, 6, 8, 9 over the last frame alone (docs/results.md).
WEIGHT_FREE_TEXT_SCORER = ScorerSpec((TermSpec("textimage", options={"frames": "min"}), TermSpec("clearance", 0.4),
                                      TermSpec("revisit", 0.05), TermSpec("avoid-seen")))
#: The scorer of each goal kind when none is named (plan, evaluate navigation, serve): the weight-free
#: recipes, so every goal kind plans with what navwm ships (``lpips`` needs weights it does not ship).
DEFAULT_SCORERS = {"image": str(WEIGHT_FREE_IMAGE_SCORER), "text": str(WEIGHT_FREE_TEXT_SCORER), "point": "point"}


def resolve_scorer(spec: str | ScorerSpec | None, goal_kind: str) -> GoalScorer:
    """The scorer a spec names (default: the goal kind's), built; the one entry point for spec strings.

    ``spec``: ``"lpips"``, ``"latent-l2:pool=8"``, or a weighted sum of scorers and episode terms,
    ``"latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen"`` (:mod:`navwm_cli.scoring.spec`).
    Any bad part is a :class:`~navwm_cli.scoring.base.ScorerError` naming it.
    """
    from navwm_cli.plugins import get_registry

    return build_scorer(spec or DEFAULT_SCORERS[goal_kind], goal_kind, get_registry().scorers)


def parse_numbers(text: str, count: int, option: str) -> np.ndarray:
    """``"1.5,-0.2"`` -> array of ``count`` floats, or a PlanningError naming ``option``."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise PlanningError(f"{option} {text!r}: expected {count} comma-separated numbers")
    return np.array(values)


def load_image(path: Path, size: int, option: str) -> np.ndarray:
    return fmt.load_image(path, size, f"{option} ")


def plan_from_files(checkpoint: str, out_dir: Path, image: Path | None = None, goal_image: Path | None = None,
                    goal_text: str | None = None, goal_point: str | None = None, scorer_id: str | None = None,
                    seed: int = 0, init: str = "anchor", scene: str | None = None, pose: str | None = None,
                    samples: int = PLANNER.samples, iterations: int = PLANNER.iterations,
                    depth_file: Path | None = None, elites: int | None = None,
                    mean: bool = PLANNER.wm_mean) -> dict[str, Any]:
    """One plan step from the command line's inputs; writes ``plan.png`` and ``plan.json`` in ``out_dir``.

    ``elites`` defaults to min(4, samples) (:data:`~navwm_cli.planning.defaults.PLANNER`); ``mean``
    plans on the world model's posterior mean.
    """
    goals = {"image": goal_image, "text": goal_text, "point": goal_point}
    given = [k for k, v in goals.items() if v is not None]
    if len(given) != 1:
        raise PlanningError(f"give exactly one of --goal-image, --goal-text, --goal-point (got {len(given)})")
    kind = given[0]
    scorer = resolve_scorer(scorer_id, kind)
    model: Any
    depth = None
    if checkpoint == "oracle":
        from navwm_cli.planning.oracle import OracleModel
        from navwm_cli.plugins import make_env

        if scene is None or pose is None:
            raise PlanningError("--checkpoint oracle renders the true futures in a scene: give --scene and --pose x,y,yaw")
        if image is not None:
            raise PlanningError("--image is not used with --checkpoint oracle (the current frame is rendered at --pose)")
        env = make_env(scene)
        env.set_pose(parse_numbers(pose, 3, "--pose"))
        model = OracleModel(env)
        current = env.render().rgb
        if depth_file is not None:
            raise PlanningError("--depth is not used with --checkpoint oracle (the depth is rendered at --pose)")
    else:
        from navwm_cli.planning.models import load_world_model

        if image is None:
            raise PlanningError("give --image (the current frame) with a world-model --checkpoint")
        model = load_world_model(checkpoint, mean=mean)
        if depth_file is None and getattr(model.world_model, "geometric_prior", False):
            raise PlanningError(f"--checkpoint {checkpoint}: this model reprojects the current frame through its "
                                "depth; pass --depth FILE (the frame's depth in metres, .npy or .npz)")
        current = load_image(image, model.image_size, "--image")
        if depth_file is not None:
            depth = fmt.load_depth_file(depth_file, model.image_size, "--depth ")
    goal: Any = {"image": lambda: load_image(goal_image, model.image_size, "--goal-image"),  # type: ignore[arg-type]
                 "text": lambda: goal_text,
                 "point": lambda: parse_numbers(goal_point or "", 2, "--goal-point")}[kind]()
    cem = CEM(PLANNER.cem(samples, iterations, elites, init=init, seed=seed))
    result = cem.plan(model, current, scorer.encode_goal(goal), scorer, context_depth=depth)
    out_dir.mkdir(parents=True, exist_ok=True)
    picture = out_dir / "plan.png"
    Image.fromarray(plan_picture(result, goal if kind == "point" else None)).save(picture)
    info = {**result.to_dict(), "scorer": scorer.scorer_id, "goal_kind": kind, "init": init, "seed": seed,
            "samples": samples, "elites": cem.config.elites, "iterations": iterations, "mean": mean,
            "picture": str(picture)}
    (out_dir / "plan.json").write_text(json.dumps(info, indent=2))
    return info
