"""A robot's loop against `navwm serve`, in an embedded apartment: frame in, command out, 4 Hz.

    navwm serve --checkpoint shipped --token-file token.txt &          # the server
    python examples/robot_loop.py --token-file token.txt --scene apartment-3 --task point

The simulator stands in for the robot: it renders the camera (RGB and depth), this script sends
each frame with the odometry pose to the server's WebSocket session, drives the first commands
of the plan that comes back at the robot's control rate, and repeats until the goal is reached.
Swap `env.render()` and `env.step(v, w)` for your camera and your base, and this is the robot.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.plugins import make_env
from navwm_cli.serve.client import NavwmClient
from navwm_cli.serve.robot import drive_episode
from navwm_cli.sim.tasks import make_episodes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--token-file", type=Path, help="the server's bearer token (else NAVWM_TOKEN)")
    ap.add_argument("--scene", default="apartment-3")
    ap.add_argument("--task", default="point", choices=["point", "image"])
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=60)
    ap.add_argument("--no-realtime", action="store_true", help="do not pace commands at 4 Hz")
    args = ap.parse_args()

    token = args.token_file.read_text().strip() if args.token_file else os.environ.get("NAVWM_TOKEN")
    client = NavwmClient(args.url, token=token)
    info = client.info()
    env = make_env(args.scene, image_size=info["image_size"])
    print(f"server: {info['model']} ({info['runtime']}), {info['image_size']} px, scorers {info['scorers']}")
    episodes = make_episodes(env.spec, args.task, args.episodes, seed=args.seed, min_geodesic=1.0, max_geodesic=4.0)
    for k, episode in enumerate(episodes):
        out = drive_episode(client, env, episode, seed=args.seed * 7919 + k, execute_steps=info["execute_steps"],
                            max_steps=args.max_steps, realtime=not args.no_realtime,
                            send_world_pose=info["model"] == "oracle")
        lat = sorted(out["latency_s"])
        print(f"{episode.episode_id}: {'success' if out['success'] else 'failure'} in {out['steps']} steps, "
              f"{out['plan_steps']} plans, {out['collisions']} collisions, final distance "
              f"{out['final_distance']:.2f} m; plan round trip median {lat[len(lat) // 2]:.2f} s")
    env.close()
    client.close()


if __name__ == "__main__":
    main()
