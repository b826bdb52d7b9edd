"""11-frame generation latency at batch 1: unet3d (one pass) against cdit (11 autoregressive passes).

A script, not a test. For each size it builds ``unet3d-<size>`` and the matched ``cdit-<size>``
(random weights: latency does not depend on their values), and times one-step generation of
the 11 future frames: one unet3d forward pass, against 11 cdit forward passes that each feed
their prediction back as the newest context frame. Both are measured in the same run. Peak
memory is ``torch.cuda.max_memory_allocated`` on a GPU; on a CPU each model runs in its own
spawned process and the figure is that process's peak resident set size (``ru_maxrss``),
which includes the Python interpreter and torch itself (shown as the ``baseline`` row).

    python benchmarks/gen_latency.py [--sizes tiny paper] [--bf16] [--device cpu|cuda] [--repeats 5]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import time

import torch

from navwm_cli.models import build_model, count_parameters

HORIZON = 11


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def generate_unet3d(model, context: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    B, C, _, H, W = context.shape
    noise = torch.randn(B, C, HORIZON, H, W, device=context.device)
    t = torch.zeros(B, device=context.device)
    d = torch.ones(B, device=context.device)  # one step of size 1
    return model(noise, t, d, context, actions)  # (B, C, 11, H, W)


def generate_cdit(model, context: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    B, C, Tc, H, W = context.shape
    t = torch.zeros(B, device=context.device)
    d = torch.ones(B, device=context.device)
    offsets = torch.ones(B, 1, dtype=torch.long, device=context.device)
    frames = []
    for k in range(HORIZON):
        noise = torch.randn(B, C, 1, H, W, device=context.device)
        frame = model(noise, t, d, context, actions[:, k : k + 1], offsets)  # (B, C, 1, H, W)
        frames.append(frame)
        context = torch.cat([context, frame.to(context.dtype)], dim=2)[:, :, -Tc:]
    return torch.cat(frames, dim=2)  # (B, C, 11, H, W)


def measure(name: str, args: argparse.Namespace) -> dict:
    device = torch.device(args.device)
    torch.manual_seed(0)
    overrides = {"in_channels": args.in_channels}
    if name.startswith("cdit"):
        overrides["input_size"] = args.size
    model = build_model(name, **overrides).to(device).eval()
    C, H = args.in_channels, args.size
    context = torch.randn(1, C, model.config.context_frames, H, H, device=device)
    actions = torch.randn(1, HORIZON, 4, device=device)
    generate = generate_unet3d if name.startswith("unet3d") else generate_cdit
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    with torch.no_grad(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16):
        for i in range(args.warmup + args.repeats):
            _sync(device)
            start = time.perf_counter()
            out = generate(model, context, actions)
            _sync(device)
            if i >= args.warmup:
                times.append(time.perf_counter() - start)
    assert out.shape == (1, C, HORIZON, H, H)
    if device.type == "cuda":
        peak_mb = torch.cuda.max_memory_allocated(device) / 2**20
    else:
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"name": name, "params": count_parameters(model), "median_s": statistics.median(times),
            "min_s": min(times), "peak_mb": peak_mb}


def _child(name: str, args: argparse.Namespace, queue) -> None:
    torch.set_num_threads(args.threads or torch.get_num_threads())
    queue.put(measure(name, args) if name != "baseline" else _baseline())


def _baseline() -> dict:
    x = torch.randn(8)  # torch imported and initialised, nothing else
    del x
    return {"name": "baseline", "params": 0, "median_s": 0.0, "min_s": 0.0,
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run(name: str, args: argparse.Namespace) -> dict:
    if args.device.startswith("cuda"):
        return measure(name, args)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(name, args, queue))
    proc.start()
    result = queue.get()
    proc.join()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny", "paper"], choices=["tiny", "small", "paper"])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--bf16", action="store_true", help="bf16 autocast")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--in-channels", type=int, default=4, help="latent channels (4: SD-VAE)")
    parser.add_argument("--size", type=int, default=16, help="latent height = width")
    parser.add_argument("--threads", type=int, default=0, help="CPU threads (0: torch's default)")
    args = parser.parse_args()

    dev = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else f"CPU, {torch.get_num_threads()} threads"
    print(f"device: {dev}; bf16 autocast: {args.bf16}; latents {args.in_channels}x{args.size}x{args.size}; "
          f"batch 1, {HORIZON} frames, one sampling step; median of {args.repeats}")
    rows = [] if args.device.startswith("cuda") else [run("baseline", args)]
    for size in args.sizes:
        unet, cdit = run(f"unet3d-{size}", args), run(f"cdit-{size}", args)
        rows += [unet, cdit]
        ratio = cdit["median_s"] / unet["median_s"]
        print(f"{size:>6}: unet3d {unet['median_s']:.4f} s ({unet['params'] / 1e6:.1f}M)   "
              f"cdit x{HORIZON} {cdit['median_s']:.4f} s ({cdit['params'] / 1e6:.1f}M)   cdit/unet3d = {ratio:.2f}x")
    mem = "peak CUDA allocated" if args.device.startswith("cuda") else "peak RSS of its process"
    print(f"\n{'model':<14}{'params':>10}{'median s':>11}{'min s':>10}{mem:>26}")
    for r in rows:
        print(f"{r['name']:<14}{r['params'] / 1e6:>9.1f}M{r['median_s']:>11.4f}{r['min_s']:>10.4f}{r['peak_mb']:>23.0f} MB")


if __name__ == "__main__":
    main()
