"""What ``point:felt=true`` costs over the plain ``point`` scorer, per CEM iteration, in one run.

    OMP_NUM_THREADS=1 python benchmarks/point_felt.py --scene apartment-3 --repeats 21

Both scorers observe the same real depth frames (a turn in place, ``--frames`` of them, at a free
pose of ``--scene``) and then score the same candidates (``--samples`` of the CEM's 16-anchor grid
and perturbations, 11 steps) towards a goal 3 m ahead, in turn (A B A B ..., so a drifting machine
slows both alike). The felt scorer is also handed the points a stop in front of the robot would
give (``felt_obstacles``), so its pushing test has cells to read. Prints each scorer's median
seconds per ``score`` call and the median of the round-by-round ratios with their range.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    from navwm_cli.motion import VelocityLimits, anchor_grid, integrate_unicycle
    from navwm_cli.scoring.base import Imagination
    from navwm_cli.scoring.memory import felt_obstacles
    from navwm_cli.scoring.point import PointScorer
    from navwm_cli.sim import make_env

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="apartment-3")
    parser.add_argument("--frames", type=int, default=8, help="real depth frames observed before scoring")
    parser.add_argument("--samples", type=int, default=16, help="candidates per score call")
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()

    with make_env(args.scene) as env:
        robot = env.robot
        start = env.sample_free_pose(np.random.default_rng(0), clearance=0.4)
        frames = []
        for k in range(args.frames):
            env.set_pose([start[0], start[1], start[2] + 2 * np.pi * k / args.frames])
            frames.append(env.render())
    limits = VelocityLimits.of_robot(robot.max_v, robot.max_w)
    velocities = anchor_grid(args.samples, 11, limits)
    waypoints = integrate_unicycle(velocities, 1 / robot.fps)
    n = len(waypoints)
    imagination = Imagination(rgb=np.zeros((n, 11, 8, 8, 3), np.uint8), waypoints=waypoints, pose=np.zeros(3),
                              depth=np.full((n, 11, 8, 8), 3.0))
    goal = np.array([3.0, 0.0])
    scorers = {"point": PointScorer(), "point:felt=true": PointScorer(felt=True)}
    for scorer in scorers.values():
        for k, obs in enumerate(frames):
            scorer.observe(obs.rgb, obs.depth, np.array([0.0, 0.0, 2 * np.pi * k / args.frames]), robot)
        scorer.feel(felt_obstacles(np.zeros(3), waypoints[0], 4, np.zeros(3), robot.radius))
        scorer.score(imagination, goal)  # warm up: the cost-to-go field is built once per map
    seconds: dict[str, list[float]] = {name: [] for name in scorers}
    for _ in range(args.repeats):
        for name, scorer in scorers.items():
            tick = time.perf_counter()
            scorer.score(imagination, goal)
            seconds[name].append(time.perf_counter() - tick)
    ratios = np.array(seconds["point:felt=true"]) / np.array(seconds["point"])
    cells = int(scorers["point:felt=true"].map.occupied.sum())
    print(f"{args.scene}: {args.frames} frames observed, {cells} occupied cells, {n} candidates x 11 steps, "
          f"{args.repeats} rounds")
    for name, values in seconds.items():
        print(f"  {name:<16} {1000 * np.median(values):7.2f} ms per score call")
    print(f"  felt / plain     {np.median(ratios):.2f}x [{ratios.min():.2f}-{ratios.max():.2f}]")


if __name__ == "__main__":
    main()
