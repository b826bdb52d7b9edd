"""What ``navwm plan`` does, as a library function: load, plan one step, write the picture."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from navwm_cli.config import PlanningSection
from navwm_cli.data import format as fmt
from navwm_cli.errors import ConfigError
from navwm_cli.motion import PlanningError
from navwm_cli.planning.cem import CEM
from navwm_cli.planning.defaults import PLANNER, cem_config
from navwm_cli.planning.models import model_robot
from navwm_cli.planning.plot import plan_picture
from navwm_cli.scoring.base import GoalScorer, ScorerError, observe_scorer
from navwm_cli.scoring.spec import ScorerSpec, build_scorer

#: The image-goal recipe wherever no LPIPS weights exist (the default for image goals, ``navwm demo``,
#: the benchmarks): 8 x 8-pooled pixel distance + 0.4 x the floor-aware obstacle term + 0.05 per
#: revisit + 1 x the share of waypoints driven into obstacles the real depth has shown:
#: ``latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen`` (``planning.image_scorer``).
WEIGHT_FREE_IMAGE_SCORER = ScorerSpec.parse(PLANNER.image_scorer)
#: The language-goal recipe with no downloaded weights (the default for text goals): navwm's own
#: text-image encoder on the imagined frame closest to the instruction, with the image recipe's
#: episode terms: ``textimage:frames=min + 0.4*clearance + 0.05*revisit + avoid-seen``
#: (``planning.text_scorer``). Chosen on validation apartments 5, 6, 8, 9 over the last frame alone
#: (docs/results.md).
WEIGHT_FREE_TEXT_SCORER = ScorerSpec.parse(PLANNER.text_scorer)
#: The scorer of each goal kind when none is named (plan, evaluate navigation, serve): the defaults of
#: the configuration's planning section, weight-free, so every goal kind plans with what navwm ships
#: (``lpips`` needs weights it does not ship).
DEFAULT_SCORERS = PLANNER.scorers


def resolve_scorer(spec: str | ScorerSpec | None, goal_kind: str, planning: PlanningSection = PLANNER) -> GoalScorer:
    """The scorer a spec names (default: ``planning``'s for the goal kind), built; the one entry point for spec strings.

    ``spec``: ``"lpips"``, ``"latent-l2:pool=8"``, or a weighted sum of scorers and episode terms,
    ``"latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen"`` (:mod:`navwm_cli.scoring.spec`).
    Any bad part is a :class:`~navwm_cli.scoring.base.ScorerError` naming it; a bad default of
    ``planning`` is a :class:`~navwm_cli.errors.ConfigError` naming its key.
    """
    from navwm_cli.plugins import get_registry

    if spec:
        return build_scorer(spec, goal_kind, get_registry().scorers)
    default = planning.scorers[goal_kind]
    try:
        return build_scorer(default, goal_kind, get_registry().scorers)
    except ScorerError as e:
        raise ConfigError(f"planning.{goal_kind}_scorer {default!r}: {e}") from None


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
                    seed: int = 0, init: str | None = None, scene: str | None = None, pose: str | None = None,
                    samples: int | None = None, iterations: int | None = None,
                    depth_file: Path | None = None, elites: int | None = None,
                    mean: bool | None = None, planning: PlanningSection = PLANNER) -> dict[str, Any]:
    """One plan step from the command line's inputs; writes ``plan.png`` and ``plan.json`` in ``out_dir``.

    ``checkpoint`` is a model spec (:mod:`navwm_cli.planning.registry`; ``MODEL+policy=SPEC`` adds the goal
    network's proposal to the candidates, image goals only). Whatever is None comes from
    ``planning`` (the configuration's planning section): ``elites`` is then min(planning.elites,
    samples); ``mean`` plans on the world model's posterior mean.
    """
    from navwm_cli.planning.registry import ORACLES, PROPOSE, for_inputs, load_model, load_proposer, parse_model

    goals = {"image": goal_image, "text": goal_text, "point": goal_point}
    given = [k for k, v in goals.items() if v is not None]
    if len(given) != 1:
        raise PlanningError(f"give exactly one of --goal-image, --goal-text, --goal-point (got {len(given)})")
    kind = given[0]
    notes: list[str] = []
    spec = parse_model(checkpoint)
    if spec.kind not in ORACLES and depth_file is None:
        spec = for_inputs(spec, depth=False, notes=notes)
    if spec.propose is not None and kind != "image":
        raise PlanningError(f"--checkpoint {spec}: {PROPOSE}= proposals need --goal-image (the goal network reads "
                            f"goal images only; a {kind} goal gets no proposal)")
    init = planning.init if init is None else init
    samples = planning.samples if samples is None else samples
    iterations = planning.iterations if iterations is None else iterations
    mean = planning.wm_mean if mean is None else mean
    scorer = resolve_scorer(scorer_id, kind, planning)
    depth = env = None
    if spec.kind in ORACLES:
        from navwm_cli.plugins import make_env

        if scene is None or pose is None:
            raise PlanningError(f"--checkpoint {spec.kind} renders the true futures in a scene: give --scene and --pose x,y,yaw")
        if image is not None:
            raise PlanningError(f"--image is not used with --checkpoint {spec.kind} (the current frame is rendered at --pose)")
        if depth_file is not None:
            raise PlanningError(f"--depth is not used with --checkpoint {spec.kind} (the depth is rendered at --pose)")
        env = make_env(scene)
        env.set_pose(parse_numbers(pose, 3, "--pose"))
    model = load_model(spec, env=env, mean=mean)
    if env is not None:
        frame = env.render()
        current, seen = frame.rgb, frame.depth
    else:
        if image is None:
            raise PlanningError(f"give --image (the current frame) with --checkpoint {spec}")
        if depth_file is None and reads_depth(model):
            raise PlanningError(f"--checkpoint {spec}: this model reprojects the current frame through its "
                                "depth; pass --depth FILE (the frame's depth in metres, .npy or .npz), or plan "
                                "with an RGB-only model (--checkpoint shipped without --depth picks navwm's)")
        current = load_image(image, model.image_size, "--image")
        if depth_file is not None:
            depth = fmt.load_depth_file(depth_file, model.image_size, "--depth ")
        seen = depth
    goal: Any = {"image": lambda: load_image(goal_image, model.image_size, "--goal-image"),  # type: ignore[arg-type]
                 "text": lambda: goal_text,
                 "point": lambda: parse_numbers(goal_point or "", 2, "--goal-point")}[kind]()
    proposer = load_proposer(spec, model)
    proposals = None
    if proposer is not None:
        proposer.set_goal(goal)
        proposals = proposer.propose(current[None])
    # What an episode's first plan step observes: the current frame and its depth where there is one
    # (avoid-seen and clearance:depth=seen read it), at the origin of the plan's frame.
    observe_scorer(scorer, current, seen, np.zeros(3), model_robot(model, env))
    cem = CEM(cem_config(planning, samples, iterations, elites, init=init, seed=seed))
    result = cem.plan(model, current, scorer.encode_goal(goal), scorer, context_depth=depth, proposals=proposals)
    out_dir.mkdir(parents=True, exist_ok=True)
    picture = out_dir / "plan.png"
    Image.fromarray(plan_picture(result, goal if kind == "point" else None)).save(picture)
    info = {**result.to_dict(), "scorer": scorer.scorer_id, "goal_kind": kind, "init": init, "seed": seed,
            "samples": samples, "elites": cem.config.elites, "iterations": iterations, "mean": mean,
            "picture": str(picture), "checkpoint": str(spec), "notes": notes}
    if proposals is not None:
        info.update(proposal=proposals[0].round(4).tolist(), proposal_won=result.proposal_won)
    (out_dir / "plan.json").write_text(json.dumps(info, indent=2))
    return info


def reads_depth(model: Any) -> bool:
    """Whether ``model`` (a :class:`~navwm_cli.planning.models.WorldModelLike`) needs the current frame's depth:
    a world model with the geometric prior, or the warp control."""
    inner = getattr(model, "world_model", None)
    inner = getattr(inner, "world_model", inner)  # a blind control wraps its world model
    return bool(getattr(inner, "needs_depth", False)) or getattr(inner, "name", None) == "warp"
