"""Seconds per plan step for several world models on the same frame, goal and CEM, in one run.

    python benchmarks/plan_step.py --checkpoint before=/tmp/before --checkpoint shipped --checkpoint warp
    python benchmarks/plan_step.py --checkpoint shipped --samples 32 --iterations 3 --repeats 5
    python benchmarks/plan_step.py --checkpoint shipped --cem 32x3 --cem 16x2:4   # one row per CEM setting
    python benchmarks/plan_step.py --checkpoint shipped --runtimes    # eager vs TorchScript vs ONNX Runtime

Every model plans from the same pose of ``--scene`` towards the same image goal with the same
scorer (the weight-free image recipe by default) and CEM; the real depth frame is passed as the
robot would. ``--cem SAMPLESxITERATIONS[:ELITES]`` may be given several times instead of
``--samples`` / ``--iterations``: each model is then timed with each setting, in the order given.
Each row is the median of ``--repeats`` plan steps after one warm-up, split into
time inside the world model and inside the scorer, and its ratio to the first row (these
machines are noisy: compare rows of one run only). ``oracle`` renders the true futures, ``warp``
and ``copy`` are the weight-free models, anything else is a checkpoint, optionally ``NAME=PATH``.
With ``--runtimes`` every checkpoint is also exported (``navwm export --format torchscript`` and
``onnx``, into a temporary directory) and planned with through each graph, right after its eager row.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.planning import CEM, CEMConfig, OracleModel
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER, resolve_scorer
from navwm_cli.planning.models import GEOMETRIC_MODELS, geometric_model, load_world_model
from navwm_cli.sim import make_env


def build(spec: str, env: Any, mean: bool) -> tuple[str, Any]:
    name, _, path = spec.partition("=")
    if not path:
        name, path = spec, spec
    if path == "oracle":
        return name, OracleModel(env, final_frame_only=True)
    if path in GEOMETRIC_MODELS:
        return name, geometric_model(path, env.robot)
    return name, load_world_model(path, mean=mean)


def cem_setting(text: str) -> tuple[int, int, int | None]:
    """``"16x2:4"`` -> (samples 16, iterations 2, elites 4); elites default to min(5, samples)."""
    head, _, elites = text.partition(":")
    samples, _, iterations = head.partition("x")
    try:
        n, k = int(samples), int(iterations)
        return n, k, int(elites) if elites else None
    except ValueError:
        raise SystemExit(f"--cem {text!r}: expected SAMPLESxITERATIONS[:ELITES], e.g. 32x3 or 16x2:4") from None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", required=True, help="oracle, warp, copy, PATH or NAME=PATH")
    ap.add_argument("--scene", default="apartment-7")
    ap.add_argument("--scorer", default=str(WEIGHT_FREE_IMAGE_SCORER))
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--cem", action="append", metavar="NxI[:E]",
                    help="samples x iterations (: elites, default min(5, samples)); repeatable, replaces the two above")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sample", action="store_true", help="one-step samples instead of the posterior mean")
    ap.add_argument("--runtimes", action="store_true", help="add each checkpoint's TorchScript and ONNX Runtime rows")
    args = ap.parse_args()
    settings = [cem_setting(text) for text in args.cem] if args.cem else [(args.samples, args.iterations, None)]
    specs = list(args.checkpoint)
    if args.runtimes:
        from navwm_cli.world.graph import export_graph

        tmp = tempfile.mkdtemp(prefix="navwm-plan-step-")
        specs = []
        for spec in args.checkpoint:
            specs.append(spec)
            name, _, path = spec.partition("=")
            if (path or name) not in ("oracle", *GEOMETRIC_MODELS):
                for fmt, label in (("torchscript", "torchscript"), ("onnx", "onnxruntime")):
                    out = export_graph(path or name, f"{tmp}/{name}-{fmt}", fmt)["out"]
                    specs.append(f"{name} ({label})={out}")

    env = make_env(args.scene, image_size=64)
    rng = np.random.default_rng(0)
    env.set_pose(env.sample_free_pose(rng, clearance=0.4))
    here = env.render()
    goal = env.render_at(env.sample_free_pose(rng)).rgb
    cems = [CEM(CEMConfig(samples=n, elites=e, iterations=k)) for n, k, e in settings]
    print(f"# plan step on {args.scene}, scorer {args.scorer}, {'one-step samples' if args.sample else 'posterior means'}")
    print(f"| model | CEM samples x iterations | s / plan step (median of {args.repeats}) | model s | scorer s "
          "| ratio to the first row |")
    print("|---|---|---|---|---|---|")
    first = None
    for spec in specs:
        name, model = build(spec, env, mean=not args.sample)
        for cem in cems:
            scorer = resolve_scorer(args.scorer, "image")
            scorer.reset()
            scorer.observe(here.rgb, here.depth, np.zeros(3), env.robot)
            state = scorer.encode_goal(goal)
            runs = []
            for k in range(args.repeats + 1):
                t0 = time.perf_counter()
                r = cem.plan(model, here.rgb, state, scorer, context_depth=here.depth)
                if k:  # the first is a warm-up
                    runs.append((time.perf_counter() - t0, r.model_seconds, r.scorer_seconds))
            total, model_s, scorer_s = (statistics.median(v) for v in zip(*runs, strict=True))
            first = first or total
            c = cem.config
            print(f"| {name} | {c.samples} x {c.iterations} ({c.elites} elites) | {total:.3f} | {model_s:.3f} | "
                  f"{scorer_s:.3f} | {total / first:.2f} |", flush=True)
    env.close()


if __name__ == "__main__":
    main()
