"""Seconds per plan step for several world models on the same frame, goal and CEM, in one run.

    python benchmarks/plan_step.py --checkpoint before=/tmp/before --checkpoint shipped --checkpoint warp
    python benchmarks/plan_step.py --checkpoint shipped --samples 32 --iterations 3 --repeats 5
    python benchmarks/plan_step.py --checkpoint shipped --cem 32x3 --cem 16x2:4   # one row per CEM setting
    python benchmarks/plan_step.py --checkpoint shipped --runtimes    # eager vs TorchScript vs ONNX Runtime
    python benchmarks/plan_step.py --checkpoint shipped --cem 16x2:4 --scorer critic --scorer "latent-l2:pool=8"
    python benchmarks/plan_step.py --checkpoint today=shipped@eager --checkpoint shipped --cem 32x3 --cem 16x2:4 \\
        --repeats 7 --matmul --latency --profile              # the default runtime against today's, everything

Every model plans from the same pose of ``--scene`` towards the same image goal with the same
scorer (the weight-free image recipe by default) and CEM; the real depth frame is passed as the
robot would. ``--cem SAMPLESxITERATIONS[:ELITES]`` may be given several times instead of
``--samples`` / ``--iterations``: each model is then timed with each setting. The rows are timed
in turn, one plan step each, ``--repeats`` rounds after one warm-up round (A B A B ..., so that a
machine whose speed drifts slows every row alike); each row gives the median of its plan steps,
split into time inside the world model and inside the scorer, and its ratio to the first row and
to the first model's row of the same CEM setting, each the median of the round-by-round ratios
with their smallest and largest (compare rows of one run only). ``oracle`` renders the true
futures, ``warp`` and ``copy`` are the weight-free models, anything else is a model spec (a
checkpoint, ``shipped[:NAME]``), optionally ``NAME=SPEC``; ``SPEC@eager`` / ``SPEC@fast`` runs a
learned model through that runtime (``navwm_cli/world/model.py``; ``SPEC`` alone: the default, as
``navwm plan`` runs it); ``SPEC+policy=NET`` adds that goal network's proposal to every iteration,
and its pass is timed inside the plan step (as ``evaluate navigation`` plans with it).
``--warm-start`` hands each plan step the previous one's unexecuted tail, as the closed loop does
(one candidate more in the first iteration). ``--matmul`` ends with the rate the network ran at
(its FLOPs per plan step over its seconds in the world model, and over its seconds alone) beside a
large fp32 matrix product's on the same threads, and the memory bandwidth of a large copy.
``--latency`` times one candidate's 11 frames (batch 1), the models in turn. ``--profile`` splits a
plan step of the first CEM setting into stages (encode the current frame, its geometric prior, the
network, decode, the scorer) and the network into its blocks, each with its FLOPs, the bytes its
operations read and write, and the time those would take at the matrix product's rate and at the
copy bandwidth: what bounds each block on these cores.
With ``--width C0,C1,C2`` (repeatable; ``C0,C1,C2/coarsest`` keeps the coarsest level's attention) adds a row for
the shipped model's architecture at those level widths with no attention at any down or up level (the mid block keeps its own, as in every preset), with
random weights written to a temporary checkpoint and loaded the way ``plan`` loads one: a plan step's
cost does not depend on the weights' values, so these rows say how narrow a student would have to be
before it is trained (``benchmarks/results/plan-step-width-frontier.txt``).
With ``--runtimes`` every checkpoint is also exported (``navwm export --format torchscript`` and
``onnx``, into a temporary directory) and planned with through each graph, right after its eager row.
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import tempfile
import time
from typing import Any

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.planning import CEM, CEMConfig
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER, resolve_scorer
from navwm_cli.planning.defaults import PLANNER, parse_search
from navwm_cli.planning.models import GEOMETRIC_MODELS
from navwm_cli.planning.registry import PROPOSE, load_model, load_proposer
from navwm_cli.sim import make_env
from navwm_cli.world.model import RUNTIMES, STAGES

EXECUTE = PLANNER.execute_steps  # commands driven per plan step: the warm start is the plan shifted by these
BLOCKS = ("conv_in", "conv_out")  # the network's labelled pieces besides its layers, down- and upsamplers


def build(spec: str, env: Any, mean: bool) -> tuple[str, Any, Any]:
    """(row name, world model, proposer or None) of ``NAME=SPEC`` or ``SPEC``, ``SPEC`` ending in ``@RUNTIME``
    for a learned model through that runtime."""
    name, sep, rest = spec.partition("=")
    if not sep or (name.endswith(PROPOSE) and PROPOSE not in rest):  # SPEC, or an unnamed SPEC+policy=NET
        name, rest = spec, spec
    base, at, runtime = rest.rpartition("@")
    if at and runtime in RUNTIMES:
        rest = base
    else:
        runtime = ""
    model = load_model(rest, env=env, mean=mean, final_frame_only=True)
    if runtime:
        wm = getattr(model, "world_model", None)
        if wm is None or not hasattr(wm, "with_runtime"):
            raise SystemExit(f"{spec}: @{runtime} names a runtime of a learned world model; {rest} is not one")
        model.world_model = wm.with_runtime(runtime)
    return name, model, load_proposer(rest, model)


def untrained_width(text: str, out: str) -> str:
    """``NAME=PATH`` of a random-weight copy of the full-width shipped model (``unet3d-cpu-apartments``) at the
    widths of ``C0,C1,...[/coarsest]``."""
    import json
    from pathlib import Path

    from safetensors.torch import save_file

    from navwm_cli.checkpoint import shipped
    from navwm_cli.world.model import build_model

    widths, _, attention = text.partition("/")
    try:
        channels = [int(c) for c in widths.split(",")]
    except ValueError:
        raise SystemExit(f"--width {text!r}: expected level widths such as 12,24,48 (optionally /coarsest)") from None
    if attention not in ("", "coarsest"):
        raise SystemExit(f"--width {text!r}: the only attention suffix is /coarsest, got /{attention}")
    src = shipped("unet3d-cpu-apartments")
    config = json.loads((src / "config.json").read_text())
    groups = next(g for g in (8, 4, 2, 1) if all(c % g == 0 for c in channels))
    heads = int(config["model"]["heads"])
    if channels[-1] % heads:
        raise SystemExit(f"--width {text!r}: the coarsest width must be a multiple of the {heads} attention heads")
    levels = [False] * len(channels)
    levels[-1] = attention == "coarsest"
    config["model"].update(channels=channels, attention_levels=levels, norm_groups=groups)
    net = build_model(config["model"])
    name = f"width {widths}" + (" + attention" if attention else "")
    path = Path(out) / name.replace(" ", "-").replace(",", "-")
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(config))
    save_file({k: v.detach().half().contiguous() for k, v in net.state_dict().items()}, path / "model.safetensors")
    return f"{name} ({sum(p.numel() for p in net.parameters()):,} parameters)={path}"


def matmul_gflops(size: int = 1024, repeats: int = 20) -> float:
    """GFLOP/s of a (size x size) @ (size x size) fp32 product on torch's current threads (median)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        runs.append(time.perf_counter() - t0)
    return 2 * size**3 / statistics.median(runs) / 1e9


def copy_gbps(mbytes: int = 64, repeats: int = 10) -> float:
    """GB/s of a large fp32 copy (bytes read plus bytes written) on torch's current threads (median)."""
    a = torch.randn(mbytes * 2**20 // 4)
    b = torch.empty_like(a)
    b.copy_(a)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        b.copy_(a)
        runs.append(time.perf_counter() - t0)
    return 2 * a.numel() * 4 / statistics.median(runs) / 1e9


def plan_flops(cem: CEM, model: Any, here: Any, state: Any, scorer: Any) -> float:
    """FLOPs of one plan step without proposals (torch's counter: matrix products, convolutions and
    attention, which is the world model's network; the goal network's one pass is not counted)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        cem.plan(model, here.rgb, state, scorer, context_depth=here.depth)
    return float(counter.get_total_flops())


def network(model: Any) -> torch.nn.Module | None:
    """The network module a learned model runs (eager or fast), or None."""
    return getattr(getattr(model, "world_model", None), "model", None)


def rounds(fns: dict[str, Any], repeats: int) -> dict[str, list[float]]:
    """Seconds of each function, called in turn ``repeats`` times after one warm-up round."""
    for fn in fns.values():
        fn()
    out: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            out[k].append(time.perf_counter() - t0)
    return out


def spread(ratios: list[float]) -> str:
    return f"{statistics.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}]"


# --------------------------------------------------------------------------------------------
# The profile: stages of a plan step, blocks of the network, what bounds each block
# --------------------------------------------------------------------------------------------

COMPUTE = ("aten::conv2d", "aten::mm", "aten::addmm", "aten::bmm", "aten::_scaled_dot_product_flash_attention_for_cpu")
VIEWS = {"aten::view", "aten::reshape", "aten::permute", "aten::transpose", "aten::t", "aten::expand", "aten::slice",
         "aten::select", "aten::unsqueeze", "aten::squeeze", "aten::as_strided", "aten::unflatten", "aten::flatten",
         "aten::alias", "aten::split", "aten::chunk", "aten::narrow", "aten::unbind", "aten::empty",
         "aten::empty_strided", "aten::empty_like", "aten::detach", "aten::lift_fresh", "aten::resolve_conj",
         "aten::resolve_neg", "aten::_unsafe_view", "aten::contiguous", "aten::movedim", "aten::view_as"}


def _numel(shape: Any) -> int:
    return int(np.prod(shape)) if shape else 0


def op_cost(e: Any) -> tuple[float, float]:
    """(FLOPs, bytes read and written) of one profiled matrix product, convolution or attention."""
    s = e.input_shapes
    if e.name == "aten::conv2d":
        (n, _cin, h, w), (cout, cin_g, kh, kw) = s[0], s[1]
        args = list(getattr(e, "concrete_inputs", None) or [])
        stride, pad, dil = (args[i] if len(args) > i and args[i] else [1, 1] for i in (3, 4, 5))
        ho = (h + 2 * pad[0] - dil[0] * (kh - 1) - 1) // stride[0] + 1
        wo = (w + 2 * pad[1] - dil[1] * (kw - 1) - 1) // stride[1] + 1
        flops, out = 2.0 * n * cout * ho * wo * cin_g * kh * kw, n * cout * ho * wo
        return flops, 4.0 * (_numel(s[0]) + _numel(s[1]) + out)
    if e.name in ("aten::mm", "aten::addmm"):
        a, b = (s[0], s[1]) if e.name == "aten::mm" else (s[1], s[2])
        m, k, n = a[0], a[1], b[1]
        return 2.0 * m * k * n, 4.0 * (m * k + k * n + m * n)
    if e.name == "aten::bmm":
        (bt, m, k), (_, _, n) = s[0], s[1]
        return 2.0 * bt * m * k * n, 4.0 * bt * (m * k + k * n + m * n)
    (b, h, nq, d), (_, _, nk, _) = s[0], s[1]  # scaled dot-product attention
    return 4.0 * b * h * nq * nk * d, 4.0 * b * h * (2 * nq * d + 2 * nk * d)


def attribute(events: Any, labels: set[str]) -> dict[str, list[float]]:
    """label -> [self CPU ms, FLOPs, bytes] of the profiled ops under it (the innermost label).

    FLOPs and bytes of matrix products, convolutions and attention from their shapes; bytes of every
    other operation that reads or writes memory: its inputs read and what it allocates (or, in place,
    its first input) written. Views and allocations without a write move nothing."""
    out: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0.0])
    for e in events:
        if e.name in labels:
            continue
        label, covered, p = None, False, e.cpu_parent
        while p is not None:
            covered = covered or p.name in COMPUTE
            if label is None and p.name in labels:
                label = p.name
            p = p.cpu_parent
        if label is None:
            continue
        row = out[label]
        row[0] += e.self_cpu_time_total / 1e3
        if covered:
            continue
        if e.name in COMPUTE:
            flops, moved = op_cost(e)
            row[1] += flops
            row[2] += moved
        elif not e.cpu_children and e.name not in VIEWS:
            read = 4.0 * sum(_numel(x) for x in e.input_shapes if isinstance(x, list) and x)
            written = max(float(e.self_cpu_memory_usage), 0.0)
            if not written and e.name.endswith("_") and e.input_shapes and e.input_shapes[0]:
                written = 4.0 * _numel(e.input_shapes[0])  # in place
            row[2] += read + written
    return out


class BlockLabels:
    """Profiler labels on the eager network's blocks (the fast runtime labels its own)."""

    def __init__(self, net: torch.nn.Module) -> None:
        from torch.autograd.profiler import record_function

        from navwm_cli.models.unet3d import Downsample, Layer, Upsample

        self.names: list[str] = []
        self.handles: list[Any] = []
        inner = getattr(net, "net", net)
        for name, m in inner.named_modules():
            if not isinstance(m, Layer | Downsample | Upsample):
                continue
            self.names.append(name)
            if inner is not net:
                continue  # the fast runtime labels its blocks itself

            def pre(mod: Any, _args: Any, name: str = name) -> None:
                mod._profile_label = record_function(name)
                mod._profile_label.__enter__()

            def post(mod: Any, _args: Any, _out: Any) -> None:
                mod._profile_label.__exit__(None, None, None)

            self.handles += [m.register_forward_pre_hook(pre), m.register_forward_hook(post)]
        self.names += list(BLOCKS)

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def profile_rows(rows: list[dict[str, Any]], here: Any, state_of: Any, repeats: int) -> None:
    """Print the stage and block tables of one plan step of each row (``repeats`` profiled steps, in turn)."""
    from torch.profiler import ProfilerActivity, profile

    results = []
    for row in rows:
        net = network(row["model"])
        labels = BlockLabels(net) if net is not None else None
        results.append((row, labels, collections.defaultdict(lambda: [0.0, 0.0, 0.0]), [0.0, 0.0]))
    for _ in range(repeats):
        for row, labels, acc, seconds in results:
            scorer, state = state_of(row)
            with profile(activities=[ProfilerActivity.CPU], record_shapes=True, profile_memory=True) as prof:
                r = row["cem"].plan(row["model"], here.rgb, state, scorer, context_depth=here.depth)
            seconds[0] += r.seconds / repeats
            seconds[1] += r.scorer_seconds / repeats
            names = set(STAGES) | (set(labels.names) if labels is not None else set())
            for key, (ms, flops, moved) in attribute(prof.events(), names).items():
                a = acc[key]
                a[0] += ms / repeats
                a[1] += flops / repeats
                a[2] += moved / repeats
            stage_ms = collections.Counter()
            for e in prof.events():
                if e.name in STAGES:
                    stage_ms[e.name] += e.cpu_time_total / 1e3 / repeats
            for k, v in stage_ms.items():
                acc[f"stage:{k}"][0] += v
    peak, bandwidth = matmul_gflops(), copy_gbps()
    print(f"\n# profile of one plan step at CEM {rows[0]['cem'].config.samples} x {rows[0]['cem'].config.iterations} "
          f"(mean of {repeats} profiled steps, CPU ms under torch's profiler, which adds its own overhead) on "
          f"{torch.get_num_threads()} threads: matrix product {peak:.0f} GFLOP/s, copy {bandwidth:.1f} GB/s")
    print("| model | plan step s | " + " | ".join(f"{s} ms" for s in STAGES) + " | scorer ms | rest ms |")
    print("|---|---|" + "---|" * (len(STAGES) + 2))
    for row, _labels, acc, (total, scorer_s) in results:
        st = [acc[f"stage:{s}"][0] for s in STAGES]
        print(f"| {row['name']} | {total:.3f} | " + " | ".join(f"{v:.0f}" for v in st) +
              f" | {scorer_s * 1e3:.0f} | {max(total * 1e3 - sum(st) - scorer_s * 1e3, 0):.0f} |")
    for row, labels, acc, _ in results:
        if labels is None:
            continue
        labels.remove()
        print(f"\n## {row['name']}: the network's blocks (ms: self CPU time of its operations; bound: the larger of "
              "FLOPs at the matrix product's rate and bytes at the copy bandwidth; share: bound / ms)")
        print("| block | ms | GFLOP | GFLOP/s | of the matrix product | MB moved | GB/s | of the copy bandwidth "
              "| bound ms | share |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        tot = [0.0, 0.0, 0.0, 0.0]
        for name in [*labels.names, "network"]:
            ms, flops, moved = acc.get(name, [0.0, 0.0, 0.0])
            if name == "network":
                name = "other (conditioning, layout)"
            if ms <= 0:
                continue
            bound = max(flops / peak / 1e6, moved / bandwidth / 1e6)
            tot = [tot[0] + ms, tot[1] + flops, tot[2] + moved, tot[3] + bound]
            print(f"| {name} | {ms:.1f} | {flops / 1e9:.2f} | {flops / ms / 1e6:.0f} | {flops / ms / 1e6 / peak:.2f} | "
                  f"{moved / 1e6:.0f} | {moved / ms / 1e6:.1f} | {moved / ms / 1e6 / bandwidth:.2f} | {bound:.1f} | "
                  f"{bound / ms:.2f} |")
        ms, flops, moved, bound = tot
        print(f"| all | {ms:.1f} | {flops / 1e9:.2f} | {flops / ms / 1e6:.0f} | {flops / ms / 1e6 / peak:.2f} | "
              f"{moved / 1e6:.0f} | {moved / ms / 1e6:.1f} | {moved / ms / 1e6 / bandwidth:.2f} | {bound:.1f} | "
              f"{bound / ms:.2f} |")


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", required=True,
                    help="oracle, warp, copy, a model spec (SPEC+policy=NET, SPEC@eager too) or NAME=SPEC")
    ap.add_argument("--scene", default="apartment-7")
    ap.add_argument("--scorer", action="append",
                    help=f"image scorer spec; repeatable: each model is timed with each (default {WEIGHT_FREE_IMAGE_SCORER})")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--cem", action="append", metavar="NxI[:E]",
                    help="samples x iterations (: elites, default min(5, samples)); repeatable, replaces the two above")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sample", action="store_true", help="one-step samples instead of the posterior mean")
    ap.add_argument("--runtimes", action="store_true", help="add each checkpoint's TorchScript and ONNX Runtime rows")
    ap.add_argument("--warm-start", action="store_true", help="each plan step starts from the previous one's tail")
    ap.add_argument("--matmul", action="store_true", help="end with the network's GFLOP/s beside a matrix product's")
    ap.add_argument("--latency", action="store_true", help="end with each model's 11 frames for one candidate")
    ap.add_argument("--profile", action="store_true", help="end with each model's stages and network blocks")
    ap.add_argument("--search-study", type=int, default=0, metavar="STEPS",
                    help="drive STEPS warm-started plan steps with the first model and the last CEM setting and say "
                         "after which iteration each step's plan was found")
    ap.add_argument("--seen-frames", type=int, default=1, metavar="K",
                    help="the scorer observes K real frames before each plan step: the robot turning in place "
                         "through K headings, ending on the current one (the depth map of clearance:depth=map and "
                         "avoid-seen grows with them; default 1, the current frame)")
    ap.add_argument("--width", action="append", default=[], metavar="C0,C1,C2[/coarsest]",
                    help="add the shipped architecture at these level widths, random weights, timing only")
    args = ap.parse_args()
    settings = [parse_search(text) for text in args.cem] if args.cem else [(args.samples, args.iterations, None)]
    scorer_specs = args.scorer or [str(WEIGHT_FREE_IMAGE_SCORER)]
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
                    out = export_graph((path or name).partition("@")[0], f"{tmp}/{name}-{fmt}", fmt)["out"]
                    specs.append(f"{name} ({label})={out}")

    if args.width:
        tmp_widths = tempfile.mkdtemp(prefix="navwm-plan-step-widths-")
        specs += [untrained_width(text, tmp_widths) for text in args.width]

    env = make_env(args.scene)  # the robot's frames (RobotConfig.image_size)
    rng = np.random.default_rng(0)
    env.set_pose(env.sample_free_pose(rng, clearance=0.4))
    here = env.render()
    goal = env.render_at(env.sample_free_pose(rng)).rgb
    if args.seen_frames < 1:
        raise SystemExit(f"--seen-frames {args.seen_frames}: expected at least 1 (the current frame)")
    start = np.asarray(env.pose, dtype=np.float64)
    turns = [2 * np.pi * (k + 1) / args.seen_frames for k in range(args.seen_frames)]  # the last is a full turn
    seen = [(env.render_at(start + np.array([0.0, 0.0, a])), np.array([0.0, 0.0, a - 2 * np.pi])) for a in turns[:-1]]
    seen.append((here, np.zeros(3)))
    cems = [CEM(CEMConfig(samples=n, elites=e, iterations=k)) for n, k, e in settings]
    models = [build(spec, env, mean=not args.sample) for spec in specs]
    rows: list[dict[str, Any]] = []
    for cem in cems:
        for scorer_spec in scorer_specs:
            for name, model, proposer in models:
                rows.append({"name": name, "model": model, "proposer": proposer, "cem": cem, "scorer": scorer_spec,
                             "warm": None, "runs": []})

    def state_of(row: dict[str, Any]) -> tuple[Any, Any]:
        scorer = resolve_scorer(row["scorer"], "image")
        scorer.reset()
        for obs, pose in seen:
            scorer.observe(obs.rgb, obs.depth, pose, env.robot)
        return scorer, scorer.encode_goal(goal)

    def step(row: dict[str, Any]) -> tuple[float, float, float]:
        scorer, state = state_of(row)
        proposer = row["proposer"]
        t0 = time.perf_counter()
        proposals = None
        if proposer is not None:
            proposer = proposer.fresh()
            proposer.set_goal(goal)
            proposals = proposer.propose(here.rgb[None])
        r = row["cem"].plan(row["model"], here.rgb, state, scorer, context_depth=here.depth, proposals=proposals,
                            warm_start=row["warm"])
        row["warm"] = r.shifted(EXECUTE) if args.warm_start else None
        return time.perf_counter() - t0, r.model_seconds, r.scorer_seconds

    for row in rows:  # warm-up round
        step(row)
    for _ in range(args.repeats):
        for row in rows:
            row["runs"].append(step(row))

    print(f"# plan step on {args.scene}, {'one-step samples' if args.sample else 'posterior means'}, "
          f"{torch.get_num_threads()} threads, rows timed in turn ({args.repeats} rounds after a warm-up)")
    print(f"| model | CEM samples x iterations | scorer | s / plan step (median of {args.repeats}) | model s | scorer s "
          "| scorer share | ratio to the first row | ratio to the first model, same CEM |")
    print("|---|---|---|---|---|---|---|---|---|")
    first = rows[0]["runs"]
    rates = []
    for row in rows:
        total, model_s, scorer_s = (statistics.median(v) for v in zip(*row["runs"], strict=True))
        same = next(r for r in rows if r["cem"] is row["cem"] and r["scorer"] == row["scorer"])["runs"]
        c = row["cem"].config
        print(f"| {row['name']} | {c.samples} x {c.iterations} ({c.elites} elites) | {row['scorer']} | {total:.3f} | "
              f"{model_s:.3f} | {scorer_s:.3f} | {scorer_s / total:.2f} | "
              f"{spread([a[0] / b[0] for a, b in zip(row['runs'], first, strict=True)])} | "
              f"{spread([a[0] / b[0] for a, b in zip(row['runs'], same, strict=True)])} |", flush=True)
        if args.matmul and network(row["model"]) is not None:
            scorer, state = state_of(row)
            rates.append((row, plan_flops(row["cem"], row["model"], here, state, scorer) / 1e9, model_s))
    if args.matmul:
        peak, bandwidth = matmul_gflops(), copy_gbps()
        print(f"\n# the network's rate against a 1024^3 fp32 matrix product on {torch.get_num_threads()} threads: "
              f"{peak:.0f} GFLOP/s (a 64 MB copy: {bandwidth:.1f} GB/s)")
        print("| model | CEM | GFLOP / plan step | GFLOP/s in the world model | fraction of the matrix product "
              "| GFLOP/s in the network alone | fraction |")
        print("|---|---|---|---|---|---|---|")
        alone = network_rates([r for r, _, _ in rates], here, args.repeats)
        for row, gflop, model_s in rates:
            c = row["cem"].config
            net_rate = alone.get(id(row))
            print(f"| {row['name']} | {c.samples} x {c.iterations} | {gflop:.1f} | {gflop / model_s:.0f} | "
                  f"{gflop / model_s / peak:.2f} | {net_rate:.0f} | {net_rate / peak:.2f} |")
    if args.latency:
        print_latency([m for m in models if network(m[1]) is not None], here, args.repeats)
    if args.search_study:
        search_study(models[0], cems[-1], env, goal, scorer_specs[0], args.search_study)
    if args.profile:
        profile_rows([r for r in rows if r["cem"] is cems[0] and r["scorer"] == scorer_specs[0]], here, state_of,
                     max(1, min(args.repeats, 3)))
    env.close()


def search_study(model: tuple[str, Any, Any], cem: CEM, env: Any, goal: np.ndarray, scorer_spec: str,
                 steps: int) -> None:
    """Drive ``steps`` plan steps (each seeded by the previous plan's tail, ``EXECUTE`` commands driven) and
    print, per iteration k, the share of steps whose final plan was already the best after k iterations
    and how much cost the later iterations removed (relative to the spread of the first iteration's costs)."""
    name, wm, _ = model
    scorer = resolve_scorer(scorer_spec, "image")
    scorer.reset()
    rng = np.random.default_rng(1)
    env.set_pose(env.sample_free_pose(rng, clearance=0.4))
    warm, found, gains = None, collections.Counter(), collections.defaultdict(list)
    K = cem.config.iterations
    for _ in range(steps):
        here = env.render()
        scorer.observe(here.rgb, here.depth, env.pose, env.robot)
        state = scorer.encode_goal(goal)
        r = cem.plan(wm, here.rgb, state, scorer, context_depth=here.depth, warm_start=warm)
        best = np.minimum.accumulate([float(it.costs.min()) for it in r.iterations])  # (K,) best cost so far
        scale = float(np.std(r.iterations[0].costs)) or 1.0
        found[int(np.argmax(best <= best[-1] + 1e-12)) + 1] += 1
        for k in range(K):
            gains[k + 1].append((best[k] - best[-1]) / scale)
        warm = r.shifted(EXECUTE)
        for v, w in r.velocities[:EXECUTE]:
            env.step(float(v), float(w))
    c = cem.config
    print(f"\n# where the warm-started search finds its plan: {name}, CEM {c.samples} x {c.iterations}, {steps} plan "
          f"steps driven from a free pose of the scene ({EXECUTE} commands each)")
    print("| after iteration | share of steps whose final plan was already found | cost above the final, in "
          "first-iteration standard deviations (median) | (mean) |")
    print("|---|---|---|---|")
    done = 0
    for k in range(1, K + 1):
        done += found[k]
        print(f"| {k} | {done / steps:.2f} | {statistics.median(gains[k]):.3f} | {statistics.mean(gains[k]):.3f} |")


def network_inputs(model: Any, here: Any, n: int) -> tuple[Any, dict[str, Any]]:
    """The network of a learned model and its inputs for ``n`` candidates from the current frame, as
    :meth:`~navwm_cli.world.model.WorldModel.imagine` builds them."""
    wm = model.world_model
    L = wm.horizon
    rng = np.random.default_rng(0)
    velocities = np.stack([rng.uniform(0, model.max_v, (n, L)), rng.uniform(-model.max_w, model.max_w, (n, L))], -1)
    from navwm_cli.motion import integrate_unicycle, waypoints_to_actions

    actions = torch.as_tensor(waypoints_to_actions(integrate_unicycle(velocities, model.dt)), dtype=torch.float32)
    context = wm.encode(here.rgb[None], here.depth[None])[:, :, None]  # (1, C, 1, h, w)
    prior = wm.prior(here.rgb[None], here.depth[None], actions) if wm.geometric_prior else None
    fast = wm.runtime == "fast"
    x = wm.seeded_noise(0, (n, context.shape[1], L, *context.shape[-2:]))
    cond = {"context": context if fast else context.expand(n, *context.shape[1:]), "actions": actions}
    if prior is not None:
        cond["prior"] = prior.channels(torch.channels_last_3d if fast else torch.contiguous_format)
    return wm.model, {"x_t": x, "t": torch.zeros(n), "d": torch.full((n,), wm.cfg.objective.d_min), **cond}


def network_rates(rows: list[dict[str, Any]], here: Any, repeats: int) -> dict[int, float]:
    """id(row) -> GFLOP/s of its network alone on one CEM iteration's batch, the rows in turn."""
    from torch.utils.flop_counter import FlopCounterMode

    fns, flops = {}, {}
    with torch.no_grad():
        for row in rows:
            net, inputs = network_inputs(row["model"], here, row["cem"].config.samples + 1)
            with FlopCounterMode(display=False) as counter:
                net(**inputs)
            flops[id(row)] = counter.get_total_flops()
            fns[id(row)] = lambda net=net, inputs=inputs: net(**inputs)
        runs = rounds(fns, repeats)
    return {k: flops[k] / statistics.median(v) / 1e9 for k, v in runs.items()}


def print_latency(models: list[tuple[str, Any, Any]], here: Any, repeats: int) -> None:
    """11 frames of one candidate (batch 1) through the whole world model, the models in turn."""
    L = models[0][1].horizon
    actions = np.zeros((1, L, 4), np.float32)
    actions[..., 0] = np.linspace(0.1, 1.1, L)
    actions[..., 2] = 1.0
    fns = {name: (lambda m=m: m.imagine(here.rgb[None, None], actions, seed=0, context_depth=here.depth[None, None]))
           for name, m, _ in models}
    runs = rounds(fns, max(repeats, 5))
    first = runs[models[0][0]]
    print(f"\n# batch-1 latency: one candidate's {L} frames through the world model (median of {max(repeats, 5)}, "
          "in turn)")
    print("| model | s | ratio to the first |")
    print("|---|---|---|")
    for name, v in runs.items():
        print(f"| {name} | {statistics.median(v):.4f} | {spread([a / b for a, b in zip(v, first, strict=True)])} |")


if __name__ == "__main__":
    main()
