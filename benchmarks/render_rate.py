"""Render throughput of the embedded simulator (a script, not a test).

Prints RGB + metric depth frames per second at 64x64 and 128x128 for a few scenes from
random free poses, and compares one ``NavEnv.render_at`` pass with ``mujoco.Renderer``
doing two passes (RGB, then depth) on the same model, measured in the same run.

    python benchmarks/render_rate.py [--frames 300] [--scenes 0 3 7]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from navwm_cli.sim.env import make_env


def _poses(env, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [env.sample_free_pose(rng) for _ in range(n)]


def bench_navenv(env, poses) -> float:
    env.render_at(poses[0])  # warm up
    start = time.perf_counter()
    for pose in poses:
        env.render_at(pose)
    return len(poses) / (time.perf_counter() - start)


def bench_two_pass(env, poses) -> float:
    import mujoco

    size = env.robot.image_size
    renderer = mujoco.Renderer(env._model, height=size, width=size)
    data = mujoco.MjData(env._model)
    cam = mujoco.mj_name2id(env._model, mujoco.mjtObj.mjOBJ_CAMERA, "eye")

    def frame(pose: np.ndarray) -> None:
        data.mocap_pos[0] = (pose[0], pose[1], 0.0)
        data.mocap_quat[0] = (math.cos(pose[2] / 2), 0, 0, math.sin(pose[2] / 2))
        mujoco.mj_kinematics(env._model, data)
        mujoco.mj_camlight(env._model, data)
        renderer.update_scene(data, camera=cam)
        renderer.render()
        renderer.enable_depth_rendering()
        renderer.render()
        renderer.disable_depth_rendering()

    frame(poses[0])
    start = time.perf_counter()
    for pose in poses:
        frame(pose)
    rate = len(poses) / (time.perf_counter() - start)
    renderer.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--scenes", type=int, nargs="+", default=[0, 3, 7])
    args = parser.parse_args()
    print(f"{'scene':<14}{'size':>6}{'navwm fps':>12}{'2-pass fps':>12}{'ratio':>8}")
    for size in (64, 128):
        rates, baselines = [], []
        for seed in args.scenes:
            env = make_env(f"apartment-{seed}", image_size=size)
            poses = _poses(env, args.frames, seed)
            rate = bench_navenv(env, poses)
            baseline = bench_two_pass(env, poses)
            env.close()
            rates.append(rate)
            baselines.append(baseline)
            print(f"{'apartment-' + str(seed):<14}{size:>6}{rate:>12.0f}{baseline:>12.0f}{rate / baseline:>8.2f}")
        print(f"{'mean':<14}{size:>6}{np.mean(rates):>12.0f}{np.mean(baselines):>12.0f}"
              f"{np.mean(rates) / np.mean(baselines):>8.2f}")


if __name__ == "__main__":
    main()
