"""``navwm plan``: one CEM plan step from the current frame toward a goal."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from navwm_cli.cli.options import (
    ConfigOpt,
    ElitesOpt,
    IterationsOpt,
    JsonOpt,
    OutOpt,
    SamplesOpt,
    SetOpt,
    WmMeanOpt,
    load_planning,
)
from navwm_cli.cli.render import err, out, print_json
from navwm_cli.planning.defaults import PLANNER


def plan(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="A model spec: shipped[:NAME], a run or exported directory, a checkpoint file, oracle (true futures from --scene), warp, copy, or blind=SPEC; any of them +policy=SPEC adds that goal network's proposal to the candidates (image goals).")],
    out_dir: OutOpt = Path("out/plan"),
    image: Annotated[Optional[Path], typer.Option("--image", help="The current frame (any image; resized).", show_default=False)] = None,
    depth: Annotated[Optional[Path], typer.Option("--depth", help="With --image: its depth in metres (.npy of (H, W), or .npz with 'depth'); RGB-D models need it.", show_default=False)] = None,
    goal_image: Annotated[Optional[Path], typer.Option("--goal-image", help="Goal frame.", show_default=False)] = None,
    goal_text: Annotated[Optional[str], typer.Option("--goal-text", help="Goal instruction, e.g. 'go to the red sofa'.", show_default=False)] = None,
    goal_point: Annotated[Optional[str], typer.Option("--goal-point", help="Goal 'x,y' metres from the robot (x forward, y left).", show_default=False)] = None,
    scorer: Annotated[Optional[str], typer.Option("--scorer", help="Scorer spec: ID, ID:key=value,..., or a weighted sum such as 'latent-l2:pool=8 + 0.4*clearance' (default by goal kind: planning.image_scorer, the weight-free recipe 'latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen'; planning.text_scorer, the weight-free textimage recipe; planning.point_scorer, point:felt=true; navwm plugins lists the options).", show_default=False)] = None,
    init: Annotated[Optional[str], typer.Option("--init", help=f"CEM initialisation: anchor or random (default: planning.init, {PLANNER.init}).", show_default=False)] = None,
    samples: SamplesOpt = None,
    iterations: IterationsOpt = None,
    elites: ElitesOpt = None,
    wm_mean: WmMeanOpt = None,
    scene: Annotated[Optional[str], typer.Option("--scene", help="With --checkpoint oracle: the scene, e.g. apartment-7.", show_default=False)] = None,
    pose: Annotated[Optional[str], typer.Option("--pose", help="With --checkpoint oracle: the robot's pose 'x,y,yaw'.", show_default=False)] = None,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Plan one step: print the best (v, w) sequence and its waypoints; write plan.png (candidates by cost, imagined frames)."""
    from navwm_cli.planning.command import plan_from_files

    planning = load_planning(config, set_)
    with err.status(f"navwm plan: loading {checkpoint} and planning (CEM {samples or planning.samples} x "
                    f"{iterations or planning.iterations})..."):
        result = plan_from_files(checkpoint, out_dir, image=image, goal_image=goal_image, goal_text=goal_text,
                                 goal_point=goal_point, scorer_id=scorer, seed=seed, init=init, scene=scene, pose=pose,
                                 samples=samples, iterations=iterations, elites=elites, depth_file=depth, mean=wm_mean,
                                 planning=planning)
    for note in result["notes"]:
        err.print(escape(note))
    if json_:
        print_json(result)
        return
    out.print(f"best cost {result['cost']:.4g} ({result['scorer']}, {result['init']} init, {result['seconds']:.2f} s); "
              f"picture: {result['picture']}")
    out.print("step      v      w      x      y    yaw")
    for k, ((v, w), (x, y, yaw)) in enumerate(zip(result["velocities"], result["waypoints"], strict=True), start=1):
        out.print(f"{k:4d} {v:6.3f} {w:6.3f} {x:6.3f} {y:6.3f} {yaw:6.3f}")
