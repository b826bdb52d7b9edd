"""The "paper-like at CPU scale" navigation protocol, with the paper's ablations.

Every stage is a plain navwm command, printed before it runs, and each is resumable, so the
protocol can be stopped and restarted at will (hours on 2 CPU cores; minutes on a GPU):

1. data: ``--train-scenes`` apartments for pre-training and 5 evaluation scenes, collected once;
2. models: pre-train `--model` (unet3d-cpu with the geometric prior) on the training scenes with random-trajectory sampling (the
   paper's) and, for the ablation, with uniform sampling; fine-tune both on each evaluation scene;
   train one model from scratch per evaluation scene (the "without pre-training" ablation);
3. evaluation on each evaluation scene, ``--episodes`` per scene and task (6 x 5 = 30 per task by
   default), image and point goals, same seeded episodes for every row:
   NOW (fine-tuned, anchor init), its blind control, the warp model, oracle, no-model baseline, then the ablations
   w/o random sampling, w/o pre-training, random CEM init;
4. language goals with the BLIP / CLIP / SigLIP scorers where their weights are present
   (``--language-scorers siglip=DIR,clip=DIR,blip=DIR``; skipped otherwise);
5. one report per evaluation over the 5 scenes (``navwm evaluate report DIR... --out``), in
   ``OUT/eval/<evaluation>/all/report.md``, with per-scene rows.

    python benchmarks/nav_protocol.py --out runs/protocol            # run it
    python benchmarks/nav_protocol.py --out runs/protocol --print    # only print the commands
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER

EVAL_SCENES = ["apartment-101", "apartment-102", "apartment-103", "apartment-104", "apartment-105"]


def commands(args: argparse.Namespace) -> list[list[str]]:
    out = Path(args.out)
    data, runs, ev = out / "data", out / "runs", out / "eval"
    train_scenes = [f"apartment-{i}" for i in range(args.train_scenes)]
    cmds: list[list[str]] = []
    for scene in train_scenes + EVAL_SCENES:
        cmds.append(["navwm", "collect", "--scene", scene, "--trajectories", str(args.trajectories),
                     "--out", str(data / scene)])
    pre_data = [x for s in train_scenes for x in ("--data", str(data / s))]

    def train(verb: str, data_flags: list[str], steps: int, sampling: str, out_dir: Path, *extra: str) -> list[str]:
        return ["navwm", verb, *data_flags, *extra, "--steps", str(steps), "--batch-size", "8",
                "--set", "objective.loss_space=data", "--sampling", sampling, "--out", str(out_dir)]

    model = ["--model", args.model, "--set", f"model.geometric_prior={str(args.prior).lower()}"]
    for sampling in ("random", "uniform"):
        cmds.append(train("pretrain", pre_data, args.pretrain_steps, sampling, runs / f"pre-{sampling}", *model))
    for scene in EVAL_SCENES:
        scene_data = ["--data", str(data / scene)]
        for sampling in ("random", "uniform"):
            cmds.append(train("finetune", scene_data, args.finetune_steps, sampling, runs / f"ft-{sampling}-{scene}",
                              "--from", str(runs / f"pre-{sampling}")))
        cmds.append(train("pretrain", scene_data, args.finetune_steps, "random", runs / f"scratch-{scene}", *model))
    nav = ["navwm", "evaluate", "navigation", "--episodes", str(args.episodes), "--image-scorer",
           args.image_scorer, "--wm-mean", "--gifs", "1", "--samples", str(args.samples),
           "--iterations", str(args.iterations), "--max-steps", str(args.max_steps)]
    for scene in EVAL_SCENES:
        methods = [f"NOW=runs/ft-random-{scene}", f"blind=runs/ft-random-{scene}", "warp", "oracle", "baseline",
                   f"no-random-sampling=runs/ft-uniform-{scene}", f"no-pretraining=runs/scratch-{scene}"]
        methods = [m.replace("runs/", f"{runs}/") for m in methods]
        flags = [x for m in methods for x in ("--method", m)]
        cmds.append([*nav, *flags, "--task", "image", "--task", "point", "--scenes", scene,
                     "--out", str(ev / "main" / scene)])
        cmds.append([*nav, "--method", f"NOW-random-init={runs}/ft-random-{scene}", "--planner", "random",
                     "--task", "image", "--task", "point", "--scenes", scene, "--out", str(ev / "random-init" / scene)])
        for item in filter(None, args.language_scorers.split(",")):
            name, _, path = item.partition("=")
            scorer = f"{name}:model_path={path}" if path else name
            cmds.append([*nav, "--method", f"NOW-{name}={runs}/ft-random-{scene}", "--method", "baseline",
                         "--task", "language", "--language-scorer", scorer, "--scenes", scene,
                         "--out", str(ev / f"language-{name}" / scene)])
    return cmds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/protocol")
    ap.add_argument("--train-scenes", type=int, default=20)
    ap.add_argument("--trajectories", type=int, default=100, help="per scene")
    ap.add_argument("--pretrain-steps", type=int, default=20000)
    ap.add_argument("--model", default="unet3d-cpu", help="world-model preset")
    ap.add_argument("--no-prior", dest="prior", action="store_false", help="train without the geometric prior")
    ap.add_argument("--finetune-steps", type=int, default=1000)
    ap.add_argument("--episodes", type=int, default=6, help="per evaluation scene and task")
    ap.add_argument("--samples", type=int, default=32, help="CEM candidates")
    ap.add_argument("--iterations", type=int, default=5, help="CEM iterations")
    ap.add_argument("--max-steps", type=int, default=60, help="step budget per episode")
    ap.add_argument("--image-scorer", default="lpips",
                    help=f"{WEIGHT_FREE_IMAGE_SCORER} where no LPIPS weights exist")
    ap.add_argument("--language-scorers", default="", help="e.g. siglip=DIR,clip=DIR,blip=DIR (local weights)")
    ap.add_argument("--print", action="store_true", help="print the commands and exit")
    args = ap.parse_args()
    for cmd in commands(args):
        print("$", shlex.join(cmd), flush=True)
        if not args.print:
            subprocess.run(cmd, check=True)
    if not args.print:  # one table per evaluation over all 5 scenes (per-scene rows inside)
        for kind in sorted(p for p in (Path(args.out) / "eval").iterdir() if p.is_dir()):
            scenes = [str(p) for p in sorted(kind.iterdir()) if p.is_dir() and p.name != "all"]
            subprocess.run(["navwm", "evaluate", "report", *scenes, "--out", str(kind / "all")], check=True,
                           stdout=sys.stdout)


if __name__ == "__main__":
    main()
