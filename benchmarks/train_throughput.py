"""Training throughput (samples/s) of the world model with each speed lever on and off, in one run.

    python benchmarks/train_throughput.py DATASET [--model unet3d-tiny] [--steps 8] [--batch-size 8]

Levers: the latent cache (frames encoded once into a memory map instead of decoding JPEGs and
encoding every step) and bf16 autocast (AMX / AVX512-BF16 on this CPU; attention stays fp32).
Rows are timed interleaved, so machine noise spreads over all of them; ratios are against the
baseline row (no cache, fp32) measured in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import torch

from navwm_cli.config import load_config
from navwm_cli.training.world import WorldModelTask


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--model", default="unet3d-tiny")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    torch.set_flush_denormal(True)
    base = [f"model.name={args.model}", f"train.batch_size={args.batch_size}"]
    tasks = {cache: WorldModelTask(load_config("cpu-tiny", [*base, f"train.latent_cache={str(cache).lower()}"]), [args.data])
             for cache in (False, True)}
    model = tasks[True].build_model()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    rows = [(c, b) for c in (False, True) for b in (False, True)]
    times: dict[tuple[bool, bool], list[float]] = {r: [] for r in rows}
    data_times: dict[bool, list[float]] = {False: [], True: []}
    step = 0
    for _round in range(args.rounds):
        for cache, bf16 in rows:
            task = tasks[cache]
            t0 = time.perf_counter()
            for _ in range(args.steps):
                td = time.perf_counter()
                batch = task.batch(step, 0, 1)
                data_times[cache].append(time.perf_counter() - td)
                g = torch.Generator().manual_seed(step)
                ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
                with ctx:
                    loss, _ = task.loss(model, model, batch, g)
                opt.zero_grad()
                loss.backward()
                opt.step()
                step += 1
            times[(cache, bf16)].append((time.perf_counter() - t0) / args.steps)
    baseline = min(times[(False, False)])
    print(f"{args.model}, batch {args.batch_size}, {args.steps} steps x {args.rounds} rounds, {torch.get_num_threads()} threads")
    print(f"{'latent cache':>12} {'bf16':>5} {'s/step':>8} {'samples/s':>10} {'speed-up':>9}")
    for cache, bf16 in rows:
        s = min(times[(cache, bf16)])
        print(f"{cache!s:>12} {bf16!s:>5} {s:8.3f} {args.batch_size / s:10.1f} {baseline / s:8.2f}x")
    for cache in (False, True):
        dt = sorted(data_times[cache])[len(data_times[cache]) // 2]
        print(f"batch assembly ({'cache' if cache else 'decode + encode'}): {dt * 1000:.1f} ms median")


if __name__ == "__main__":
    main()
