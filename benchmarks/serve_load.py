"""Load test of `navwm serve` over loopback: N simulated robots at once, with and without micro-batching.

    python benchmarks/serve_load.py --checkpoint shipped --robots 1,4,16 --plans 3

Each robot is an embedded apartment with its own episode, driven through its own WebSocket
session exactly as examples/robot_loop.py drives one (frame in, commands out; not paced at 4 Hz,
so the server is kept saturated). A plan refused with 429 is retried 0.25 s later and counted as
rejected; a robot whose session fails counts its remaining plans as lost. For every N the table
has the server as `navwm serve` runs it by default (one worker, queue 8) and with
`--workers N --micro-batch`, in the same run: plan round-trip latency p50 / p99, plans per
second, rejected and lost requests, and the mean number of plans per world-model batch. The
robots are threads of this process, beside the server (each renders its own scene).
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.config import PlanningSection
from navwm_cli.plugins import make_env
from navwm_cli.serve.app import Planner, ServeConfig, running_server
from navwm_cli.serve.client import NavwmClient, ServerError
from navwm_cli.serve.robot import drive_episode
from navwm_cli.sim.tasks import make_episodes

TOKEN = "load-test"


def run(config: ServeConfig, robots: int, plans: int, scenes: list[str]) -> dict[str, float]:
    results: list[dict] = []
    lost = [0]
    planner = Planner(config)
    with running_server(config, planner) as url:
        info = NavwmClient(url, token=TOKEN).info()
        clients = [NavwmClient(url, token=TOKEN, busy_retries=1000, timeout_s=600) for _ in range(robots)]

        def robot(i: int) -> None:
            env = make_env(scenes[i % len(scenes)], image_size=info["image_size"])  # EGL: one context per thread
            episode = make_episodes(env.spec, "point", 1, seed=100 + i, min_geodesic=2.0, max_geodesic=5.0)[0]
            try:
                results.append(drive_episode(clients[i], env, episode, seed=i, execute_steps=info["execute_steps"],
                                             max_steps=plans * info["execute_steps"]))
            except (ServerError, OSError, TimeoutError):
                lost[0] += plans
            finally:
                env.close()

        t0 = time.perf_counter()
        threads = [threading.Thread(target=robot, args=(i,)) for i in range(robots)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
    latencies = np.concatenate([r["latency_s"] for r in results]) if results else np.zeros(1)
    batches = planner.batcher.batches if planner.batcher is not None else []
    return {"p50": float(np.percentile(latencies, 50)), "p99": float(np.percentile(latencies, 99)),
            "plans": int(sum(r["plan_steps"] for r in results)), "throughput": float(len(latencies) / wall),
            "rejected": int(sum(c.rejected for c in clients)), "lost": lost[0],
            "per_batch": float(np.mean(batches)) if batches else 1.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="shipped")
    ap.add_argument("--robots", default="1,4,16")
    ap.add_argument("--plans", type=int, default=3, help="plan steps per robot")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--scenes", default="apartment-0,apartment-1,apartment-2,apartment-3")
    args = ap.parse_args()
    scenes = args.scenes.split(",")
    print(f"# navwm serve load test: {args.checkpoint}, CEM {args.samples} x {args.iterations}, {args.plans} plans "
          f"per robot, loopback, torch threads {os.environ.get('OMP_NUM_THREADS', 'default')}")
    print("| robots | server | p50 s | p99 s | plans/s | plans | rejected (429) | lost | plans per model batch |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in (int(v) for v in args.robots.split(",")):
        for label, extra in (("1 worker, queue 8", {}), (f"{n} workers, micro-batch", {"workers": n, "micro_batch": True})):
            if n == 1 and extra:
                continue
            config = ServeConfig(checkpoint=args.checkpoint, token=TOKEN, timeout_s=600, queue=8,
                                 planning=PlanningSection(samples=args.samples, iterations=args.iterations),
                                 max_sessions=max(64, n), **extra)
            r = run(config, n, args.plans, scenes)
            print(f"| {n} | {label} | {r['p50']:.2f} | {r['p99']:.2f} | {r['throughput']:.2f} | {r['plans']} | "
                  f"{r['rejected']} | {r['lost']} | {r['per_batch']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
