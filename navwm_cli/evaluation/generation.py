"""Generation quality on held-out windows, for world models side by side with their controls.

The windows are the dataset's test split (or every trajectory, ``split="all"``, for scenes no
model saw) with uniform sampling (stride 1), taken at a fixed stride along each trajectory so
that every method sees exactly the same windows. Two controls sit beside every checkpoint:
copy-the-current-frame (a world model that does not beat it has learned nothing about motion)
and, where the data have depth, ``warp``: the current RGB-D frame reprojected into each future
pose with no weights (a learned RGB-D model that cannot beat it has not learned anything worth
its cost). Each method that reads actions is also run with the actions permuted across windows
(a fixed seeded derangement): its *action gain*, metric with true actions minus metric with
another window's, says whether it follows its commands at all. A model that predicts the
average future scores the same either way.

``benchmark`` (what ``navwm evaluate generation`` runs) computes every metric of ``navwm_cli.metrics`` per future-frame index, the parameter count and the
latency, and keeps a few samples for a comparison grid (``comparison_grid``). The protocols are
in ``docs/metrics.md``.
"""

from __future__ import annotations

import json
import statistics as stats
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.checkpoint import dataset_label
from navwm_cli.config import DataSection
from navwm_cli.data.windows import WindowDataset
from navwm_cli.errors import ConfigError, DataError, NavwmError
from navwm_cli.metrics import GENERATION_METRICS as METRICS
from navwm_cli.metrics import HIGHER_IS_BETTER, MetricError
from navwm_cli.metrics.image import psnr
from navwm_cli.sim.robot import image_size_value, normalize_image_size

__all__ = ["GenerationReport", "Method", "MetricWeights", "benchmark", "check_mean_samples",
           "comparison_grid",
           "copy_baseline", "derangement", "evaluate_generation", "floor_warp_method", "load_metrics", "psnr",
           "test_windows",
           "valid_pixels", "warp_fill_method", "warp_method", "world_model_method"]

#: context (N, Tc, H, W, 3) uint8, actions (N, L, 4), context depth (N, Tc, H, W) metres or None -> (N, L, H, W, 3)
Predict = Callable[[np.ndarray, np.ndarray, "np.ndarray | None"], np.ndarray]
LATE = slice(5, None)  # future frames 6-11: where following the actions matters most
SPLITS = ("test", "train", "all")


def _has_depth(root: Path) -> bool:
    from navwm_cli.data import format as fmt

    names = fmt.list_trajectories(root)
    return bool(names) and all((root / n / fmt.DEPTH_FILE).exists() for n in names[:3])


def test_windows(roots: list[str | Path], data: DataSection, image_size: int | str, every: int = 8,
                 limit: int | None = None, split: str = "test",
                 splits_root: str | Path | None = None) -> tuple[WindowDataset, list[int]]:
    """The fixed evaluation windows: ``split`` (test, train or all), uniform stride 1, one window every
    ``every`` frames. Windows carry the context depth when every dataset has depth.

    The split files are the datasets' own (``<dataset>/splits``) or those under ``splits_root``
    (visualnav-transformer's ``data_splits``), never the folder a checkpoint was trained with."""
    if split not in SPLITS:
        raise ConfigError(f"--split {split!r}: expected one of {', '.join(SPLITS)}")
    with_depth = all(_has_depth(Path(r)) for r in roots)
    windows = replace(data, sampling="uniform", stride=1, splits_dir=None if splits_root is None else str(splits_root))
    ds = WindowDataset(list(roots), None if split == "all" else split, windows, image_size=image_size,
                       with_depth=with_depth)
    idx = [i for i, (_k, t) in enumerate(ds.index) if (t - ds.index[0][1]) % every == 0]
    return ds, idx[:limit] if limit else idx


def _window_batches(ds: WindowDataset, idx: list[int],
                    batch: int) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """(frames (N, Tc + L, H, W, 3) uint8, actions (N, L, 4), context depth (N, Tc, H, W) or None)
    for consecutive chunks of ``idx``."""
    Tc = ds.cfg.context
    for start in range(0, len(idx), batch):
        items = [ds[i] for i in idx[start:start + batch]]
        depth = np.stack([it["depth"][:Tc] for it in items]).astype(np.float32) if ds.with_depth else None
        yield np.stack([it["frames"] for it in items]), np.stack([it["actions"] for it in items]), depth


def derangement(n: int, seed: int = 0) -> np.ndarray:
    """A fixed permutation of range(n) with no fixed point (n >= 2): window i gets window perm[i]'s actions."""
    if n < 2:
        raise DataError(f"permuting actions across windows needs at least 2 windows, got {n}")
    order = np.random.default_rng(seed).permutation(n)
    perm = np.empty(n, dtype=np.int64)
    perm[order] = np.roll(order, 1)
    return perm


def copy_baseline(context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
    """Every future frame equals the current frame."""
    return np.repeat(context[:, -1:], actions.shape[1], axis=1)


# ---------------------------------------------------------------------------------------------
# methods


@dataclass
class Method:
    name: str
    predict: Predict
    parameters: int = 0  # world-model network parameters (0 for the baseline)
    codec_parameters: int = 0  # image <-> latent codec parameters
    checkpoint: str | None = None
    reads_actions: bool = True  # also scored with permuted actions (the action gain); copy does not read them


def check_mean_samples(mean_samples: int, mean: bool) -> None:
    """``--mean-samples K`` averages K posterior means: K >= 1, and K > 1 only with ``--mean``."""
    if mean_samples < 1 or (mean_samples > 1 and not mean):
        raise ConfigError(f"--mean-samples {mean_samples}: averages posterior means, so needs --mean and a count >= 1")


def world_model_method(checkpoint: str | Path, name: str | None = None, device: str = "cpu", steps: int = 1,
                       mean: bool = False, seed: int = 0, composite: bool | None = None,
                       mean_samples: int = 1) -> tuple[Method, Any]:
    """A Method imagining with the world model at ``checkpoint``; also returns the WorldModel.
    ``composite`` overrides its ``model.prior_composite`` (True: the warp wherever the warp is valid);
    ``mean_samples`` averages the posterior mean over that many starting noises."""
    from navwm_cli.world.model import WorldModel

    wm = WorldModel.from_checkpoint(checkpoint, device=device, composite=composite)
    codec_params = sum(p.numel() for p in wm.codec.parameters()) if hasattr(wm.codec, "parameters") else 0

    def predict(context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        return wm.imagine(context, actions, steps=steps, seed=seed, mean=mean, context_depth=depth,
                          mean_samples=mean_samples)["rgb"]

    params = getattr(wm.model, "parameter_count", None) or sum(p.numel() for p in wm.model.parameters())
    return Method(name or checkpoint_name(checkpoint), predict, params, codec_params, str(checkpoint)), wm


def warp_method(cfg: Any, supersample: int = 2) -> Method:
    """The ``warp`` baseline for frames like ``cfg``'s (its robot's field of view): no weights."""
    from navwm_cli.world.controls import WarpWorldModel

    wm = WarpWorldModel(cfg, supersample=supersample)

    def predict(context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        return wm.imagine(context, actions, context_depth=depth)["rgb"]

    return Method(wm.name, predict)


def floor_warp_method(cfg: Any, supersample: int = 2) -> Method:
    """``warp-floor``: the current frame reprojected through a level floor at the robot's camera height
    instead of its depth (:func:`~navwm_cli.models.prior.floor_depth`), no weights and no depth: the start
    of a model with ``model.prior_depth=floor``, and the control such a model must beat."""
    from navwm_cli.models.prior import floor_depth
    from navwm_cli.world.controls import WarpWorldModel

    wm = WarpWorldModel(cfg, supersample=supersample)

    def predict(context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        N, Tc, h, w = context.shape[:4]
        floor = floor_depth(h, w, cfg.robot.fov_deg, cfg.robot.camera_height).numpy()
        return wm.imagine(context, actions, context_depth=np.broadcast_to(floor, (N, Tc, h, w)).copy())["rgb"]

    return Method("warp-floor", predict)


def warp_fill_method(cfg: Any, supersample: int = 2, fill: str = "nearest") -> Method:
    """``warp-fill``: the warp with its holes filled from the nearest valid pixel of the same row
    (``fill="background"``, ``warp-bg``: from the farther of the row's two nearest valid pixels)."""
    from navwm_cli.world.controls import WarpWorldModel

    wm = WarpWorldModel(cfg, supersample=supersample, fill=fill)

    def predict(context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        return wm.imagine(context, actions, context_depth=depth)["rgb"]

    return Method(wm.name, predict)


def valid_pixels(context: np.ndarray, depth: np.ndarray, actions: np.ndarray, fov_deg: float,
                 supersample: int = 2) -> np.ndarray:
    """(N, L, H, W) bool: the pixels of each future frame the current RGB-D frame reprojects onto (the
    warp's valid mask, as the ``warp`` control and the geometric prior compute it); the rest are its holes."""
    import torch

    from navwm_cli.codecs import images_from_uint8
    from navwm_cli.geometry import actions_to_poses, warp_with_fill

    rgb = images_from_uint8(np.ascontiguousarray(context[:, -1]))
    poses = actions_to_poses(torch.as_tensor(np.asarray(actions), dtype=torch.float32))
    _f, _d, valid = warp_with_fill(rgb, torch.tensor(np.asarray(depth[:, -1], dtype=np.float32)), poses, fov_deg,
                                   supersample)
    return valid.numpy()


def checkpoint_name(checkpoint: str | Path) -> str:
    """A method name for a checkpoint argument: the shipped model's name, else the path's last part."""
    from navwm_cli.checkpoint import find_checkpoint

    text = str(checkpoint)
    if text == "shipped" or text.startswith("shipped:"):
        found = find_checkpoint(text)
        return found.name if found is not None else text
    return Path(text).name or text


def window_config(wm: Any) -> dict[str, Any]:
    """The settings that define a checkpoint's evaluation windows and inputs."""
    d = wm.cfg.data
    return {"image_size": wm.image_size, "context": d.context, "horizon": d.horizon, "normalize": d.normalize}


def latency(predict: Predict, context: np.ndarray, actions: np.ndarray, depth: np.ndarray | None = None,
            runs: int = 5, warmup: int = 1) -> float:
    """Median seconds of ``predict`` on one window (batch 1) over ``runs`` timed calls after ``warmup``."""
    for _ in range(warmup):
        predict(context, actions, depth)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        predict(context, actions, depth)
        times.append(time.perf_counter() - t0)
    return float(stats.median(times))


# ---------------------------------------------------------------------------------------------
# metrics


@dataclass
class MetricWeights:
    """Where each metric's weights are; None: the default lookup (``<torch hub dir>/checkpoints``)."""

    lpips_alexnet: Path | None = None
    lpips_heads: Path | None = None
    inception: Path | None = None
    i3d: Path | None = None
    dreamsim_dir: Path | None = None


@dataclass
class FrameMetric:
    """One score per predicted frame: ``score(pred, truth)`` on (..., H, W, 3) uint8 -> (...)."""

    name: str
    score: Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class SetMetric:
    """A Fréchet distance between feature sets: of frames (``per="frame"``, FID) or clips (``"clip"``, FVD)."""

    name: str
    features: Callable[[np.ndarray], np.ndarray]  # (n, H, W, 3) or (n, T, H, W, 3) uint8 -> (n, D)
    per: str


def _load_metric(name: str, w: MetricWeights, device: str) -> FrameMetric | SetMetric:
    if name == "psnr":
        return FrameMetric(name, psnr)
    if name == "ssim":
        try:
            import torchmetrics  # noqa: F401
        except ImportError:
            raise MetricError("SSIM needs the torchmetrics package (pip install torchmetrics)") from None
        from navwm_cli.metrics.image import ssim

        return FrameMetric(name, ssim)
    if name == "lpips":
        from navwm_cli.metrics.image import lpips
        from navwm_cli.scoring.lpips import load_lpips

        try:
            net = load_lpips(w.lpips_alexnet, w.lpips_heads, device)
        except NavwmError as exc:
            raise MetricError(f"{exc} (options: --lpips-alexnet PATH, --lpips-heads PATH)") from None
        return FrameMetric(name, partial(lpips, net=net))
    if name == "dreamsim":
        from navwm_cli.metrics.dreamsim import DreamSim

        return FrameMetric(name, DreamSim(w.dreamsim_dir, device))
    if name == "fid":
        from navwm_cli.metrics.fid import inception_features
        from navwm_cli.metrics.inception import load_inception

        return SetMetric(name, partial(inception_features, net=load_inception(w.inception, device)), "frame")
    if name == "fvd":
        from navwm_cli.metrics.fvd import i3d_features
        from navwm_cli.metrics.i3d import load_i3d

        return SetMetric(name, partial(i3d_features, net=load_i3d(w.i3d, device)), "clip")
    raise ConfigError(f"unknown metric {name!r}; expected some of {', '.join(METRICS)}")


def parse_metrics(text: str) -> list[str]:
    """``"psnr,ssim"`` -> ["psnr", "ssim"], in table order; unknown names are a ConfigError naming them."""
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in METRICS]
    if bad or not names:
        raise ConfigError(f"--metrics {text!r}: {'unknown ' + ', '.join(bad) if bad else 'empty'}; "
                          f"expected a comma-separated list of {','.join(METRICS)}")
    return [m for m in METRICS if m in names]


def load_metrics(names: list[str], weights: MetricWeights | None = None,
                 device: str = "cpu") -> tuple[dict[str, FrameMetric | SetMetric], dict[str, str]]:
    """(loaded metrics, {name: why it was skipped}): missing weights or packages skip one metric only."""
    weights = weights or MetricWeights()
    loaded, skipped = {}, {}
    for name in names:
        try:
            loaded[name] = _load_metric(name, weights, device)
        except ConfigError:
            raise
        except NavwmError as exc:  # missing or unreadable weights, a package not installed
            skipped[name] = str(exc)
    return loaded, skipped


# ---------------------------------------------------------------------------------------------
# the benchmark


@dataclass
class MethodResult:
    method: str
    parameters: int
    codec_parameters: int
    latency_s: float | None  # median seconds to imagine L frames at batch 1
    checkpoint: str | None
    metrics: dict[str, dict[str, Any]]  # name -> {"per_index": [L values] or None, "overall": value}
    # frame metric -> {"per_index", "overall", "late" (frames 6-11)}: true actions minus permuted (higher-is-better
    # metrics) or permuted minus true (lower-is-better), so a positive gain always means "follows its actions"
    action_gain: dict[str, dict[str, Any]] | None = None
    # PSNR (dB) pooled over the pixels the warp reaches ("valid") and over its holes, and the holes' share
    # of the pixels (metrics.image.RegionError); None without depth
    regions: dict[str, float | None] | None = None


@dataclass
class GenerationReport:
    datasets: list[str]
    windows: int
    horizon: int
    image_size: int | str
    metrics: dict[str, dict[str, Any]]  # name -> {"higher_is_better", "skipped": reason or None}
    methods: list[MethodResult]
    settings: dict[str, Any] = field(default_factory=dict)
    grid: str | None = None
    skipped_methods: dict[str, str] = field(default_factory=dict)  # a checkpoint that could not run -> why
    notes: list[str] = field(default_factory=list)  # what was chosen for the data (e.g. `shipped` on RGB-only data)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class _Samples:
    """The windows kept for the comparison grid."""

    positions: list[int]  # indices into the evaluated windows
    context: list[np.ndarray] = field(default_factory=list)  # (H, W, 3) current frames
    truth: list[np.ndarray] = field(default_factory=list)  # (L, H, W, 3)
    pred: dict[str, list[np.ndarray]] = field(default_factory=dict)  # method -> [(L, H, W, 3)]


def _frechet_results(truth: np.ndarray, pred: np.ndarray, per: str) -> dict[str, Any]:
    from navwm_cli.metrics.fid import frechet_distance_features

    if per == "clip":  # (N, D)
        return {"per_index": None, "overall": frechet_distance_features(truth, pred)}
    per_index = [frechet_distance_features(truth[:, k], pred[:, k]) for k in range(truth.shape[1])]  # (N, L, D)
    overall = frechet_distance_features(truth.reshape(-1, truth.shape[-1]), pred.reshape(-1, pred.shape[-1]))
    return {"per_index": per_index, "overall": overall}


def _check_prediction(pred: np.ndarray, truth: np.ndarray, method: str) -> np.ndarray:
    pred = np.asarray(pred)
    if pred.shape != truth.shape or pred.dtype != np.uint8:
        raise MetricError(f"method {method!r} returned frames {pred.shape} {pred.dtype}; expected {truth.shape} uint8")
    return pred


def benchmark(methods: list[Method], ds: WindowDataset, idx: list[int], metrics: dict[str, FrameMetric | SetMetric],
              skipped: dict[str, str] | None = None, batch: int = 16, samples: int = 4, latency_runs: int = 5,
              progress: Callable[[int, int], None] | None = None,
              fov_deg: float | None = None) -> tuple[GenerationReport, _Samples]:
    """Every metric per future-frame index for every method on the windows ``idx`` of ``ds``.

    With depth in the windows and the camera's ``fov_deg``, also PSNR inside and outside the warp's
    holes for every method (:class:`~navwm_cli.metrics.image.RegionError`)."""
    from navwm_cli.metrics.image import RegionError

    roots = sorted({str(t.root) for t in ds.trajs})
    if not idx:
        raise DataError(f"no evaluation windows in {', '.join(roots)}")
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise ConfigError(f"two methods share a name: {names}")
    skipped = dict(skipped or {})
    if len(idx) < 2:  # a covariance needs two samples
        skipped.update({k: f"{k.upper()} needs at least 2 windows, got {len(idx)}"
                        for k, m in metrics.items() if isinstance(m, SetMetric)})
        metrics = {k: m for k, m in metrics.items() if k not in skipped}
    Tc, L = ds.cfg.context, ds.cfg.horizon
    frame_m = {k: m for k, m in metrics.items() if isinstance(m, FrameMetric)}
    set_m = {k: m for k, m in metrics.items() if isinstance(m, SetMetric)}
    scores: dict[str, dict[str, list[np.ndarray]]] = {m: {k: [] for k in frame_m} for m in names}
    feats: dict[str, dict[str, list[np.ndarray]]] = {m: {k: [] for k in set_m} for m in ["truth", *names]}
    keep = _Samples(sorted({int(round(p)) for p in np.linspace(0, len(idx) - 1, min(samples, len(idx)))}))
    keep.pred = {m: [] for m in names}
    first: tuple[np.ndarray, np.ndarray] | None = None
    done = 0
    if progress is not None:
        progress(0, len(idx))

    def features(metric: SetMetric, current: np.ndarray, future: np.ndarray) -> np.ndarray:
        n = len(future)
        if metric.per == "clip":  # the current frame + L future frames
            return metric.features(np.concatenate([current[:, None], future], axis=1))  # (n, D)
        return metric.features(future.reshape(n * L, *future.shape[2:])).reshape(n, L, -1)  # (n, L, D)

    regions = {m: RegionError() for m in names}
    gain_of = [m.name for m in methods if m.reads_actions]
    shuffled: dict[str, dict[str, list[np.ndarray]]] = {m: {k: [] for k in frame_m} for m in gain_of}
    actions_all = np.stack([ds.spec(i).actions for i in idx])  # (windows, L, 4)
    perm = derangement(len(idx)) if len(idx) >= 2 else np.arange(len(idx))
    for frames, actions, depth in _window_batches(ds, idx, batch):
        context, truth, n = frames[:, :Tc], frames[:, Tc:], len(frames)
        first = first or (context[:1], actions[:1], None if depth is None else depth[:1])
        other = actions_all[perm[done:done + n]]  # (n, L, 4) another window's actions
        rows = [p - done for p in keep.positions if done <= p < done + n]
        keep.context += [context[r, -1] for r in rows]
        keep.truth += [truth[r] for r in rows]
        for k, m in set_m.items():
            feats["truth"][k].append(features(m, context[:, -1], truth))
        valid = None if depth is None or fov_deg is None else valid_pixels(context, depth, actions, fov_deg)
        for method in methods:
            pred = _check_prediction(method.predict(context, actions, depth), truth, method.name)  # (n, L, H, W, 3)
            keep.pred[method.name] += [pred[r] for r in rows]
            if valid is not None:
                regions[method.name].add(pred, truth, valid)
            for k, m in frame_m.items():
                scores[method.name][k].append(np.asarray(m.score(pred, truth), dtype=np.float64))  # (n, L)
            if method.name in shuffled and len(idx) >= 2:
                wrong = _check_prediction(method.predict(context, other, depth), truth, method.name)
                for k, m in frame_m.items():
                    shuffled[method.name][k].append(np.asarray(m.score(wrong, truth), dtype=np.float64))
            for k, m in set_m.items():
                feats[method.name][k].append(features(m, context[:, -1], pred))
        done += n
        if progress is not None:
            progress(done, len(idx))

    results = []
    for method in methods:
        res: dict[str, dict[str, Any]] = {}
        for k in frame_m:
            s = np.concatenate(scores[method.name][k])  # (windows, L)
            res[k] = {"per_index": s.mean(0).tolist(), "overall": float(s.mean())}
        for k, m in set_m.items():
            res[k] = _frechet_results(np.concatenate(feats["truth"][k]), np.concatenate(feats[method.name][k]), m.per)
        gain = None
        if method.name in shuffled and len(idx) >= 2:
            gain = {}
            for k in frame_m:
                sign = 1.0 if HIGHER_IS_BETTER[k] else -1.0
                g = sign * (np.concatenate(scores[method.name][k]) - np.concatenate(shuffled[method.name][k]))
                gain[k] = {"per_index": g.mean(0).tolist(), "overall": float(g.mean()), "late": float(g[:, LATE].mean())}
        assert first is not None
        lat = latency(method.predict, *first, runs=latency_runs) if latency_runs > 0 else None
        split = regions[method.name].psnr() if regions[method.name].count["valid"] else None
        results.append(MethodResult(method.name, method.parameters, method.codec_parameters, lat, method.checkpoint,
                                    {k: res[k] for k in METRICS if k in res}, gain, split))
    info = {k: {"higher_is_better": HIGHER_IS_BETTER[k], "skipped": skipped.get(k)}
            for k in METRICS if k in metrics or k in skipped}
    size = ds.image_size if ds.image_size is not None else image_size_value(*frames.shape[-3:-1])
    # datasets as given below the working directory, else by name: no absolute path of this machine in a report
    report = GenerationReport([dataset_label(r) for r in roots], len(idx), L, normalize_image_size(size), info, results)
    return report, keep


# ---------------------------------------------------------------------------------------------
# the comparison grid


def grid_indices(horizon: int) -> list[int]:
    """The future-frame indices (1-based) shown per cell: first, middle, last."""
    return sorted({1, (horizon + 1) // 2, horizon})


def comparison_grid(samples: _Samples, gap: int = 4) -> np.ndarray:
    """Rows samples; columns: context, ground truth, each method (frames ``grid_indices``). -> (H, W, 3) uint8."""
    from PIL import Image, ImageDraw

    if not samples.context:
        raise DataError("no samples to draw")
    h, w = samples.context[0].shape[:2]
    ks = grid_indices(len(samples.truth[0]))
    cells = [("context", [0]), ("ground truth", ks), *[(m, ks) for m in samples.pred]]
    head = 28  # two text lines: the column title, then the frame index over each frame
    widths = [len(k) * w + (len(k) - 1) for _, k in cells]
    width = sum(widths) + gap * (len(cells) + 1)
    height = head + len(samples.context) * (h + gap) + gap
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    x = gap
    for (title, k), cw in zip(cells, widths, strict=True):
        while len(title) > 1 and draw.textlength(title) > cw:
            title = title[:-2] + "…"
        draw.text((x, 1), title, fill=(0, 0, 0))
        for j, kk in enumerate(k):
            draw.text((x + j * (w + 1), 14), "t" if title == "context" else f"t+{kk}", fill=(90, 90, 90))
        x += cw + gap
    for r in range(len(samples.context)):
        y, x = head + r * (h + gap), gap
        strips = [samples.context[r][None], samples.truth[r], *[p[r] for p in samples.pred.values()]]
        for (_, k), strip, cw in zip(cells, strips, widths, strict=True):
            for j, kk in enumerate(k):
                frame = strip[0] if len(strip) == 1 else strip[kk - 1]
                canvas.paste(Image.fromarray(frame), (x + j * (w + 1), y))
            x += cw + gap
    return np.asarray(canvas)


# ---------------------------------------------------------------------------------------------
# the whole command


def evaluate_generation(checkpoints: list[str | Path], data: list[str | Path], out_dir: str | Path,
                        metric_names: list[str] | None = None, weights: MetricWeights | None = None,
                        limit: int | None = None, every: int = 8, steps: int = 1, mean: bool = False,
                        seed: int = 0, device: str = "cpu", batch: int = 16, samples: int = 4,
                        latency_runs: int = 5, progress: Callable[[int, int], None] | None = None,
                        split: str = "test", splits_root: str | Path | None = None,
                        composite: bool = False, mean_samples: int = 1) -> GenerationReport:
    """``navwm evaluate generation``: copy-the-current-frame, warp and each checkpoint on the same windows.

    With depth, the ``warp`` and ``warp-fill`` controls join, and every method is also scored inside and
    outside the warp's holes. ``composite`` adds, beside each checkpoint with the geometric prior that
    does not already keep the warp, the same weights with ``model.prior_composite`` on (``NAME+composite``).
    ``mean_samples`` (with ``mean``): each model's posterior mean averaged over that many starting noises.

    Writes ``grid.png`` (rows samples; columns context, ground truth, each method) and
    ``generation.json`` (the report) to ``out_dir``.
    """
    if not checkpoints:
        raise ConfigError("give at least one --checkpoint")
    if limit is not None and limit < 1:
        raise ConfigError(f"--limit must be a positive number of windows, got {limit}")
    if steps < 1:
        raise ConfigError(f"--steps must be >= 1, got {steps}")
    check_mean_samples(mean_samples, mean)
    from navwm_cli.planning.registry import ModelSpec, for_inputs

    depth = all(_has_depth(Path(r)) for r in data)
    methods, models = [Method("copy-current-frame", copy_baseline, reads_actions=False)], []
    notes: list[str] = []
    skipped_methods: dict[str, str] = {}  # a checkpoint that cannot run on these data -> why
    for ck in checkpoints:
        label, sep, path = str(ck).partition("=")
        if not sep or not label or "/" in label:  # a plain path (which may itself contain "=" after a "/")
            label, path = None, str(ck)
        path = str(for_inputs(ModelSpec("world-model", path), depth, notes).checkpoint)
        method, wm = world_model_method(path, name=label, device=device, steps=steps, mean=mean, seed=seed,
                                        mean_samples=mean_samples)
        taken = {m.name for m in methods} | set(skipped_methods)
        base, k = method.name, 2
        while method.name in taken:
            method.name, k = f"{base}#{k}", k + 1
        why = None
        if wm.needs_depth and not depth:
            why = (f"reprojects the current frame through its depth (geometric prior), and {data[0]} has no "
                   f"depth.npz (`navwm data depth {data[0]}` estimates it)")
        elif models and window_config(wm) != window_config(models[0][1]):
            why = (f"sees other windows than {models[0][0]} ({window_config(wm)} against "
                   f"{window_config(models[0][1])}); compare checkpoints that see the same windows")
        if why is not None:
            skipped_methods[method.name] = why
            continue
        methods.append(method)
        models.append((ck, wm))
        if composite and wm.geometric_prior and not wm.composite:
            methods.append(world_model_method(path, name=f"{method.name}+composite", device=device, steps=steps,
                                              mean=mean, seed=seed, composite=True, mean_samples=mean_samples)[0])
    if not models:
        raise ConfigError("no --checkpoint can run on these data: " + "; ".join(
            f"{name} {why}" for name, why in skipped_methods.items()))
    ref = models[0][1]
    ds, idx = test_windows(list(data), ref.cfg.data, ref.image_size, every=every, limit=limit, split=split,
                           splits_root=splits_root)
    if ds.with_depth:
        methods[1:1] = [warp_method(ref.cfg), warp_fill_method(ref.cfg), warp_fill_method(ref.cfg, fill="background")]
    if any(wm.geometric_prior and not wm.needs_depth for _, wm in models):  # a floor prior: its own start, beside copy
        methods.insert(1, floor_warp_method(ref.cfg))
    loaded, skipped = load_metrics(metric_names or list(METRICS), weights, device)
    report, keep = benchmark(methods, ds, idx, loaded, skipped, batch=batch, samples=samples,
                             latency_runs=latency_runs, progress=progress, fov_deg=ref.cfg.robot.fov_deg)
    report.settings = {"steps": steps, "mean": mean, "seed": seed, "every": every, "limit": limit, "device": device,
                       "split": split, "splits": None if splits_root is None else str(splits_root), "depth": ds.with_depth,
                       "sampler": ("posterior mean" + (f" of {mean_samples} noises" if mean_samples > 1 else "")
                                   if mean else f"{steps}-step shortcut"),
                       "composite": composite, "mean_samples": mean_samples}
    report.skipped_methods, report.notes = skipped_methods, notes
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from PIL import Image

    grid = out / "grid.png"
    Image.fromarray(comparison_grid(keep)).save(grid)
    report.grid = grid.name  # beside generation.json
    (out / "generation.json").write_text(json.dumps(report.to_dict(), indent=1) + "\n")
    return report
