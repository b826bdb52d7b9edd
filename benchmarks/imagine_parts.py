"""Where one imagination of a plan step's candidates goes: encode, prior, noise, network, decode.

    python benchmarks/imagine_parts.py --checkpoint shipped --checkpoint fast=shipped:unet3d-cpu-fast-apartments

One CEM iteration imagines every candidate from the same RGB-D frame (``WorldModel.imagine``
with the posterior mean, as the planner calls it). This times each part of that call on a real
frame of ``--scene`` with ``--batch`` candidates of the anchor grid: the context encoding, the
geometric prior (reprojecting the frame into all candidates' poses and encoding the warps), the
starting noise, the prior's input channels, the network's one pass and the decode of the
future latents. Each figure is the median of ``--repeats`` calls after one warm-up; the last
column is its share of the whole call, measured in the same run (these machines are noisy).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.motion import VelocityLimits, anchor_grid, integrate_unicycle, waypoints_to_actions
from navwm_cli.sim import make_env
from navwm_cli.world.model import WorldModel


def timed(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """The median seconds of ``repeats`` calls of ``fn`` after one warm-up, and its result."""
    result, times = fn(), []
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


@torch.no_grad()
def parts(wm: WorldModel, rgb: np.ndarray, depth: np.ndarray, actions: np.ndarray, repeats: int) -> dict[str, float]:
    N, L = actions.shape[:2]
    ctx_rgb, ctx_depth = np.repeat(rgb[None, None], N, 0), np.repeat(depth[None, None], N, 0)
    acts = torch.as_tensor(actions, dtype=torch.float32)
    out: dict[str, float] = {}
    out["encode"], lat = timed(lambda: wm.encode(ctx_rgb[:, 0], ctx_depth[:, 0]), repeats)
    context = lat[:, :, None]  # (N, C, 1, h, w)
    prior = None
    if wm.geometric_prior:
        out["prior"], prior = timed(lambda: wm.prior(ctx_rgb[:, 0], ctx_depth[:, 0], acts), repeats)
    shape = (N, context.shape[1], L, *context.shape[-2:])
    # what WorldModel draws for a plan call's noise (one seeded generator)
    out["noise"], x0 = timed(lambda: torch.randn(shape, generator=torch.Generator().manual_seed(0)), repeats)
    cond: dict[str, Any] = {"context": context, "actions": acts, "offsets": torch.arange(1, L + 1).expand(N, L)}
    if prior is not None:
        out["prior channels"], cond["prior"] = timed(prior.channels, repeats)
    t, d = torch.zeros(N), torch.full((N,), wm.cfg.objective.d_min)
    out["network"], fut = timed(lambda: wm.model(x0, t, d, **cond), repeats)
    flat = fut.transpose(1, 2).reshape(N * L, fut.shape[1], *fut.shape[-2:])
    out["decode"], _ = timed(lambda: wm.decode(flat), repeats)
    out["whole call"], _ = timed(lambda: wm.imagine(ctx_rgb, actions, context_depth=ctx_depth, mean=True), repeats)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", required=True, help="PATH or NAME=PATH (shipped[:NAME] too)")
    ap.add_argument("--scene", default="apartment-7")
    ap.add_argument("--batch", type=int, default=33, help="candidates per imagination (CEM samples + the warm start)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    env = make_env(args.scene)  # the robot's default frames
    env.set_pose(env.sample_free_pose(np.random.default_rng(0), clearance=0.4))
    frame = env.render()
    rows: dict[str, dict[str, float]] = {}
    for spec in args.checkpoint:
        name, _, path = spec.partition("=")
        wm = WorldModel.from_checkpoint(path or name)
        horizon = wm.cfg.data.horizon
        limits = VelocityLimits.of_robot(env.robot.max_v, env.robot.max_w)
        velocities = anchor_grid(args.batch, horizon, limits)  # (N, L, 2)
        actions = waypoints_to_actions(integrate_unicycle(velocities, 1.0 / env.robot.fps))  # (N, L, 4)
        rows[name] = parts(wm, frame.rgb, frame.depth, actions, args.repeats)
    names = list(next(iter(rows.values())))
    print(f"# one imagination of {args.batch} candidates on {args.scene}, posterior mean, "
          f"{torch.get_num_threads()} threads; seconds (median of {args.repeats}), share of the whole call")
    print("| part | " + " | ".join(rows) + " |")
    print("|---|" + "---|" * len(rows))
    for part in names:
        cells = [f"{r[part]:.3f} ({r[part] / r['whole call']:.0%})" if part in r else "-" for r in rows.values()]
        print(f"| {part} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
