"""Soak test of `navwm serve`: one robot's WebSocket session for thousands of plans, the server's RSS every 100.

    python benchmarks/serve_soak.py --plans 2000                      # this checkout's navwm serve
    python benchmarks/serve_soak.py --plans 300 --repo PATH    # the navwm_cli of another source tree, for comparison

The server is the real command (`navwm serve --checkpoint warp`, a token file, loopback), run as
a subprocess of this script; its resident memory is read from /proc. The robot is an embedded
apartment driven by the plans that come back (the first `execute_steps` commands of each), with
an image goal, so the session's scorer memories (revisits, seen obstacles) fill as they would on
a robot; when it reaches the goal it drives on in the same session. The table has RSS after each
100 plans and the growth from the first row to the last; "flat" means that growth is within
`--bound-mb`. Nothing is timed against another machine: the plan rate is this run's.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.planning.mpc import Drive, odometry_pose
from navwm_cli.plugins import make_env
from navwm_cli.serve.client import NavwmClient
from navwm_cli.serve.robot import episode_goal_message
from navwm_cli.sim.tasks import make_episodes

TOKEN = "soak-test"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def start_server(args: argparse.Namespace, token_file: Path) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    if args.repo:
        env["PYTHONPATH"] = str(Path(args.repo).resolve())
    cmd = [sys.executable, "-m", "navwm_cli", "serve", "--checkpoint", args.checkpoint, "--token-file",
           str(token_file), "--port", str(args.port), "--samples", str(args.samples), "--iterations",
           str(args.iterations)]
    cwd = Path(args.repo).resolve() if args.repo else None  # `python -m` puts the working directory first
    server = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{args.port}"
    import httpx

    client = NavwmClient(url, token=TOKEN)
    deadline = time.monotonic() + 120
    while True:
        try:
            client.health()
            break
        except httpx.TransportError:
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"navwm serve did not start: {server.stderr.read().decode()[-2000:]}") from None
            time.sleep(0.2)
    client.close()
    return server, url


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plans", type=int, default=2000)
    ap.add_argument("--every", type=int, default=100, help="plans between RSS readings")
    ap.add_argument("--checkpoint", default="warp")
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--scene", default="apartment-3")
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the server")
    ap.add_argument("--repo", help="serve another checkout's navwm_cli (for a before/after comparison)")
    ap.add_argument("--bound-mb", type=float, default=50.0, help="growth counted as flat")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        token_file = Path(tmp) / "token"
        token_file.write_text(TOKEN)
        server, url = start_server(args, token_file)
        try:
            client = NavwmClient(url, token=TOKEN, timeout_s=120)
            info = client.info()
            env = make_env(args.scene, image_size=info["image_size"])
            episode = make_episodes(env.spec, "image", 1, seed=7, min_geodesic=2.0, max_geodesic=4.0)[0]
            env.set_pose(episode.start_pose)
            start = np.asarray(episode.start_pose, dtype=np.float64)
            rows = [(0, rss_mb(server.pid), 0.0)]
            print(f"# navwm serve soak: {args.checkpoint}, CEM {args.samples} x {args.iterations}, one image-goal "
                  f"session, {args.plans} plans, {args.scene}" + (f", repo {args.repo}" if args.repo else ""))
            print(f"plans 0: RSS {rows[0][1]:.0f} MB (after start-up)", flush=True)
            t0 = time.perf_counter()
            with client.session(episode_goal_message(env, episode), seed=0) as robot:
                drive = Drive(env, episode, 1, on_frame=lambda rgb, depth: None)
                for plan in range(1, args.plans + 1):
                    reply = robot.step(drive.observation.rgb, odometry_pose(start, env.pose), drive.observation.depth)
                    drive.execute(reply["commands"][: info["execute_steps"]], stop_on_collision=False)
                    drive.observe()
                    if plan % args.every == 0:
                        rows.append((plan, rss_mb(server.pid), time.perf_counter() - t0))
                        print(f"plans {plan}: RSS {rows[-1][1]:.0f} MB ({plan / rows[-1][2]:.1f} plans/s)", flush=True)
            env.close()
            client.close()
        finally:
            server.terminate()
            server.wait(timeout=30)
    print("\n| plans | server RSS (MB) |\n|---|---|")
    for plan, rss, _ in rows[1:]:
        print(f"| {plan} | {rss:.0f} |")
    growth = rows[-1][1] - rows[1][1]
    print(f"\ngrowth from plan {rows[1][0]} to plan {rows[-1][0]}: {growth:+.0f} MB "
          f"({growth * 1024 / max(1, rows[-1][0] - rows[1][0]):+.1f} kB a plan); "
          f"{'flat' if abs(growth) <= args.bound_mb else 'NOT flat'} within {args.bound_mb:g} MB")


if __name__ == "__main__":
    main()
