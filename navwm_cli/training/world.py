"""Training the world model: codec + network + objective over GNM datasets.

``WorldModelTask`` is what :func:`navwm_cli.training.loop.train` trains. The trained model is
used through :class:`navwm_cli.world.model.WorldModel`, which loads the checkpoints written here.

Two model kinds share this code. ``one-step-video`` models (unet3d) learn all L future frames at
once; ``autoregressive-frame`` models (cdit, NWM's baseline) learn one future frame at a random
offset from the real context (the runtime rolls them out frame by frame).

With ``model.predict_delta`` the model's data are the change of each future latent from the
current frame's latent (measured on 2026-12-14: this closes the gap to copy-the-current-frame at
early frames) or, with ``model.geometric_prior``, from the current frame reprojected into each future
pose (``models/prior.py``).

Every ``train.probe_every`` steps :meth:`WorldModelTask.probe` measures the EMA model on a fixed
batch of held-out windows with their own actions and with actions permuted across windows: the
*action gain* (PSNR with true minus with permuted actions) goes into ``metrics.jsonl``, so a run
that learns to ignore its actions shows it within minutes.

With ``objective.distill_from`` (a trained world model that reads the same inputs, :func:`load_teacher`)
the loss gains ``objective.distill_weight`` times the squared error between the model's one-step
posterior mean and the teacher's on the same batch: a narrower student learns the function the planner
uses from a wider model, beside the data it learns from as usual (``distill`` in ``metrics.jsonl``).
With ``objective.distill_noise=shared`` the teacher starts from the student's noise and the student
learns the teacher's answer to that noise, the dependence on it included; with ``independent`` the
teacher draws its own, so the best the student can do is the teacher's answer averaged over noises
(the network does not ignore its noise at t = 0, and that average ranks candidates the same way every
plan step). With ``objective.distill_candidates`` F > 0, a share F of the distilled samples is driven by
action sequences drawn as the planner's search draws its candidates instead of the data's (their prior
rebuilt): the data holds only what its drivers did, the planner asks about turns into walls too.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navwm_cli.checkpoint import CheckpointError, load_checkpoint
from navwm_cli.codecs import Codec, LatentCache, PixelCodec, images_from_uint8, images_to_uint8
from navwm_cli.config import Config, ModelSection, ObjectiveSection, check_config
from navwm_cli.data import format as fmt
from navwm_cli.data.check import validate_for_training
from navwm_cli.data.windows import WindowDataset
from navwm_cli.errors import ConfigError, DataError
from navwm_cli.models import build_model
from navwm_cli.models.prior import GeometricPrior, floor_depth, geometric_prior, holes_of, prior_channels
from navwm_cli.objectives import OBJECTIVES, ShortcutConfig, ShortcutObjective, sample


def build_codec(section: ModelSection) -> Codec:
    from navwm_cli.plugins import make_codec

    return make_codec(section.codec, **section.codec_options)


def model_config(cfg: Config, codec: Codec) -> dict[str, Any]:
    """The preset named by ``model.name`` fitted to the codec's latents, the data windows and the prior."""
    from navwm_cli.models import WORLD_MODELS

    if cfg.model.name not in WORLD_MODELS:
        raise ConfigError(f"model.name: got {cfg.model.name!r}, expected one of {sorted(WORLD_MODELS)}")
    c, h, w = codec.latent_shape(cfg.robot.image_size)
    base = WORLD_MODELS[cfg.model.name].to_dict()
    fit: dict[str, Any] = {"in_channels": c, "context_frames": cfg.data.context}
    if "horizon" in base:
        fit["horizon"] = cfg.data.horizon
    if "input_size" in base:
        fit["input_size"] = h if h == w else [h, w]
    if "zero_out" in base and cfg.model.predict_delta and cfg.objective.parameterization == "data":
        fit["zero_out"] = True  # a zero output is then copy-the-current-frame (or the warp): start from that baseline
    if cfg.model.geometric_prior:
        if "prior_channels" not in base:
            raise ConfigError(f"model.geometric_prior: {cfg.model.name} has no prior input; use a unet3d-* model")
        if cfg.data.normalize:
            raise ConfigError("model.geometric_prior reprojects in metres: it needs data.normalize=false")
        fit["prior_channels"] = prior_channels(codec, cfg.robot.image_size)
    return {**base, **fit, **cfg.model.overrides}


def has_depth(root: Path, splits_dir: str | None = None) -> bool:
    """Whether dataset ``root`` has depth: its first training trajectory has ``depth.npz`` (collections
    and ``navwm data depth`` write it for every trajectory, public datasets for none)."""
    try:
        names = fmt.read_split(root, "train", splits_dir)[:1]
    except DataError:
        names = fmt.list_trajectories(root)[:1]
    return bool(names) and (Path(root) / names[0] / fmt.DEPTH_FILE).exists()


def fit_to_data(cfg: Config, roots: list[Path], given: set[str]) -> list[str]:
    """Fit a pre-training config to its data: on RGB-only data (no ``depth.npz``) an RGB codec and no
    geometric prior. Settings the user gave (``given``, :func:`navwm_cli.config.given_keys`) are kept:
    one that needs depth the data lack is a :class:`DataError` naming what fixes it. Returns the notes
    (one line each) on what was chosen."""
    rgb_only = [r for r in roots if not has_depth(r, cfg.data.splits_dir)]
    if not rgb_only:
        return []
    which = (str(rgb_only[0]) if len(rgb_only) == 1 else
             f"{len(rgb_only)} of {len(roots)} datasets ({rgb_only[0]}, ...)")
    fix = f"`navwm data depth {rgb_only[0]}` estimates depth from the frames"
    m = cfg.model
    if m.geometric_prior and m.prior_depth == "data":
        raise DataError(f"{which}: RGB only (no {fmt.DEPTH_FILE}), and model.geometric_prior=true reprojects the "
                        f"current frame through its depth; set model.prior_depth=floor (a level floor instead of depth) or model.geometric_prior=false, or {fix}")
    codec = build_codec(m)
    if not codec.with_depth:
        return []
    if "model.codec_options.with_depth" in given or "with_depth" not in m.codec_options:
        raise DataError(f"{which}: RGB only (no {fmt.DEPTH_FILE}), and the {m.codec!r} codec reads depth "
                        f"(model.codec_options={m.codec_options}); set model.codec_options.with_depth=false, or {fix}")
    m.codec_options = {**m.codec_options, "with_depth": False}
    prior = ("the geometric prior through a level floor (model.prior_depth=floor)" if m.geometric_prior
             else "no geometric prior")
    return [f"{which}: RGB only (no {fmt.DEPTH_FILE}): training the {m.codec!r} codec without depth "
            f"(model.codec_options.with_depth=false) and {prior}"]


def build_objective(section: ObjectiveSection) -> ShortcutObjective:
    sc = ShortcutConfig(bootstrap_fraction=section.bootstrap_fraction, d_min=section.d_min, teacher=section.teacher,
                        clip=section.clip, parameterization=section.parameterization, loss_space=section.loss_space)
    return OBJECTIVES[section.name](sc)


def _to_tensor(x: Any, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device)


class WorldModelTask:
    """Train a world model on window batches from one or more GNM datasets."""

    def __init__(self, cfg: Config, data_dirs: list[str | Path], device: torch.device | None = None,
                 progress: Any = None) -> None:
        self.cfg = cfg
        self.device = device or torch.device("cpu")
        self.codec = build_codec(cfg.model)
        self.model_cfg = model_config(cfg, self.codec)
        self.objective = build_objective(cfg.objective)
        self.roots = [Path(r) for r in data_dirs]
        validate_for_training(self.roots, cfg.data.splits_dir)  # every trajectory, before the first step (seconds for 1,000)
        self.windows = WindowDataset(self.roots, "train", cfg.data, image_size=cfg.robot.image_size,
                                     seed=cfg.train.seed)
        if cfg.model.geometric_prior and cfg.model.prior_depth == "data":
            for root in self.roots:
                for name in fmt.read_split(root, "train", cfg.data.splits_dir)[:1]:
                    if not (root / name / fmt.DEPTH_FILE).exists():
                        raise DataError(f"{root / name}: model.geometric_prior needs depth ({fmt.DEPTH_FILE}) in "
                                        f"every trajectory, and this dataset is RGB only: `navwm data depth {root}` "
                                        "estimates it (or pre-train with model.geometric_prior=false; a fine-tune "
                                        "keeps its checkpoint's architecture)")
        self.caches: dict[Path, LatentCache] = {}
        if cfg.train.latent_cache:
            for root in self.roots:
                self.caches[root] = LatentCache.build_or_load(root, self.codec, cfg.robot.image_size, progress=progress,
                                                             cache_dir=cfg.train.cache_dir)
        self._probe: dict[str, Any] | None = None
        if cfg.objective.distill_from and self.autoregressive:
            raise ConfigError(f"objective.distill_from={cfg.objective.distill_from}: model.name="
                              f"{cfg.model.name} learns one future frame at a time, and distillation "
                              "teaches a model that imagines the whole horizon in one pass (e.g. unet3d)")
        self.teacher = load_teacher(cfg, self.device) if cfg.objective.distill_from else None
        self._distill_weights = _depth_weights(self.codec, cfg.objective.distill_depth_weight, self.device)

    def build_model(self) -> torch.nn.Module:
        return build_model(dict(self.model_cfg))

    @property
    def autoregressive(self) -> bool:
        return one_frame_at_a_time(self.model_cfg["arch"])

    def _latents(self, root: Path, name: str, idx: np.ndarray) -> torch.Tensor:
        """Latents (n, C, h, w) of frames ``idx``: from the cache, or encoded now."""
        if root in self.caches:
            return _to_tensor(self.caches[root].frames(name, idx), self.device)
        traj = root / name
        imgs = np.stack([fmt.load_frame(traj, int(j), self.cfg.robot.image_size) for j in idx])  # (n, H, W, 3)
        depth = None
        if self.codec.with_depth:
            full = fmt.read_depth(traj)
            depth = torch.as_tensor(fmt.resize_depth(full[idx], self.cfg.robot.image_size)) if full is not None else None
        with torch.no_grad():
            return self.codec.encode(images_from_uint8(imgs).to(self.device), depth)

    def _current_rgbd(self, root: Path, name: str, t: int, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The current frame as rgb (3, H, W) in [-1, 1] and depth (H, W) metres, for the prior.

        The pixel codec is exact, so its latent is unfolded; any other codec reads the JPEG and depth.npz.
        """
        if self.cfg.model.prior_depth == "floor":  # no depth read: the level floor (models/prior.py)
            h, w = self.cfg.robot.hw
            depth = floor_depth(h, w, self.cfg.robot.fov_deg, self.cfg.robot.camera_height).to(self.device)
            if isinstance(self.codec, PixelCodec):
                return self.codec.decode(latent[None].float())[0], depth
            img = fmt.load_frame(root / name, t, self.cfg.robot.image_size)
            return images_from_uint8(img[None])[0].to(self.device), depth
        if isinstance(self.codec, PixelCodec) and self.codec.with_depth:
            rgb, depth = self.codec.decode_rgbd(latent[None].float())
            return rgb[0], depth[0]
        traj = root / name
        img = fmt.load_frame(traj, t, self.cfg.robot.image_size)
        depth = fmt.read_depth(traj)
        if depth is None:
            raise DataError(f"{traj}: model.geometric_prior needs {fmt.DEPTH_FILE} (`navwm data depth {root}` estimates "
                            "it; model.prior_depth=floor needs none)")
        d = fmt.resize_depth(depth[t], self.cfg.robot.image_size)
        return images_from_uint8(img[None])[0].to(self.device), torch.as_tensor(d, device=self.device)

    def _prior(self, current: list[tuple[torch.Tensor, torch.Tensor]], actions: torch.Tensor) -> GeometricPrior:
        rgb = torch.stack([c[0] for c in current])  # (B, 3, H, W)
        depth = torch.stack([c[1] for c in current])  # (B, H, W)
        return geometric_prior(self.codec, rgb, depth, actions, self.cfg.robot.fov_deg, fill=self.cfg.model.prior_fill)

    def _assemble(self, specs: list[Any]) -> dict[str, Any]:
        """A batch from window specs: context, future (latents), actions, offsets, and the prior's inputs."""
        ctx, fut, acts, offs, current = [], [], [], [], []
        for w in specs:
            lat = self._latents(w.root, w.name, np.concatenate([w.context, w.future]))  # (Tc + L, C, h, w)
            ctx.append(lat[: len(w.context)])
            fut.append(lat[len(w.context):])
            acts.append(w.actions)
            offs.append(w.offsets)
            if self.cfg.model.geometric_prior:
                current.append(self._current_rgbd(w.root, w.name, int(w.t), lat[len(w.context) - 1]))
        batch: dict[str, Any] = {
            "context": torch.stack(ctx).transpose(1, 2).contiguous(),  # (B, C, Tc, h, w)
            "future": torch.stack(fut).transpose(1, 2).contiguous(),  # (B, C, L, h, w)
            "actions": _to_tensor(np.stack(acts), self.device),  # (B, L, 4)
            "offsets": torch.as_tensor(np.stack(offs), device=self.device),  # (B, L)
        }
        if current:
            batch["current"] = current  # the prior is built per call, from whatever actions it is given
            batch["prior"] = self._prior(current, batch["actions"])
        return batch

    def batch(self, step: int, rank: int, world: int) -> dict[str, Any]:
        """Rank ``rank``'s share of step ``step``'s global batch (a pure function of seed and step)."""
        total = self.cfg.train.batch_size
        rng = np.random.default_rng([self.cfg.train.seed, step])
        picks = rng.integers(len(self.windows), size=total)
        share = np.array_split(picks, world)[rank]
        return self._assemble([self.windows.spec(int(i), salt=step) for i in share])

    def loss(self, model: torch.nn.Module, teacher: torch.nn.Module, batch: dict[str, Any],
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        context, future, actions, offsets = batch["context"], batch["future"], batch["actions"], batch["offsets"]
        prior: GeometricPrior | None = batch.get("prior")
        if self.autoregressive:  # one random future frame per sample, from the real context
            B, L = actions.shape[:2]
            j = torch.randint(0, L, (B,), generator=generator, device=future.device)
            ar = torch.arange(B, device=future.device)
            future = future[ar, :, j][:, :, None]  # (B, C, 1, h, w)
            actions, offsets = actions[ar, j][:, None], offsets[ar, j][:, None]  # (B, 1, 4), (B, 1)
        base = prior.warp if prior is not None else context[:, :, -1:]
        x1 = future - base if self.cfg.model.predict_delta else future
        cond: dict[str, Any] = {"context": context, "actions": actions, "offsets": offsets}
        if prior is not None:
            cond["prior"] = prior.channels()
        use_ema = self.cfg.objective.teacher == "ema" and self.cfg.objective.name == "shortcut"
        teacher = teacher if use_ema else None
        if self.cfg.model.prior_composite and prior is not None:  # the loss of the warp's holes alone
            x1 = x1 * prior.holes()
            model, teacher = _masked(model), None if teacher is None else _masked(teacher)
        loss, logs = self.objective.loss(model, x1, cond, teacher=teacher, generator=generator)
        if self.teacher is not None:  # the teacher's one-step posterior mean, what the planner imagines with
            x0 = torch.randn(x1.shape, generator=generator, device=generator.device).to(x1.device)
            xt = x0 if self.cfg.objective.distill_noise == "shared" else \
                torch.randn(x1.shape, generator=generator, device=generator.device).to(x1.device)
            target_net = _masked(self.teacher) if self.cfg.model.prior_composite and prior is not None else self.teacher
            if self.cfg.objective.distill_candidates > 0 and not self.autoregressive:
                cond = self._with_candidates(batch, cond, generator)
            with torch.no_grad():
                target = self._mean(target_net, xt, cond)
            err = (self._mean(model, x0, cond) - target) ** 2
            w = self._distill_weights
            distill = err.mean() if w is None else (err * w[None, :, None, None, None]).mean() / w.mean()
            loss = loss + self.cfg.objective.distill_weight * distill
            logs = {**logs, "distill": distill.detach()}
        return loss, {k: float(v) for k, v in logs.items()}

    def _with_candidates(self, batch: dict[str, Any], cond: dict[str, Any], generator: torch.Generator) -> dict[str, Any]:
        """``cond`` with ``objective.distill_candidates`` of its samples driven by action sequences drawn as the
        planner's search draws its candidates (anchors, perturbed anchors, random sequences,
        :func:`~navwm_cli.motion.sample_candidates`), at offsets 1..L, their prior rebuilt: the
        teacher is asked what the planner will ask, not only what the data's drivers did."""
        from navwm_cli.motion import VelocityLimits, integrate_unicycle, sample_candidates, waypoints_to_actions

        actions, offsets = batch["actions"], batch["offsets"]
        B, L = actions.shape[:2]
        rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
        k = int(round(self.cfg.objective.distill_candidates * B))
        if k == 0:
            return cond
        rows = rng.choice(B, size=k, replace=False)
        r = self.cfg.robot
        stride = self.cfg.data.stride if self.cfg.data.sampling == "uniform" else 1
        commands, _ = sample_candidates(max(2 * k, 32), L, VelocityLimits.of_robot(r.max_v, r.max_w), rng,
                                        self.cfg.planning.samples)
        commands = commands[rng.choice(len(commands), size=k, replace=False)]
        drawn = _to_tensor(waypoints_to_actions(integrate_unicycle(commands, stride / float(r.fps))), actions.device)
        actions, offsets = actions.clone(), offsets.clone()
        index = torch.as_tensor(rows, device=actions.device)
        actions[index] = drawn.to(actions.dtype)
        offsets[index] = torch.arange(1, L + 1, device=offsets.device, dtype=offsets.dtype)
        out = {**cond, "actions": actions, "offsets": offsets}
        if "prior" in cond:
            out["prior"] = self._prior(batch["current"], actions).channels()
        return out

    def _mean(self, model: Any, x0: torch.Tensor, cond: dict[str, Any]) -> torch.Tensor:
        """The one-step posterior mean of a data-parameterised model from noise ``x0``: its output at t = 0
        with the smallest shortcut step, as the runtime and the probe imagine."""
        B = x0.shape[0]
        return model(x0, torch.zeros(B, device=x0.device), torch.full((B,), self.cfg.objective.d_min, device=x0.device),
                     **cond)

    # ------------------------------------------------------------------------------ the probe

    def _probe_batch(self) -> dict[str, Any] | None:
        """The fixed held-out windows of the probe: the datasets' test split, uniform, one every 8 frames."""
        if self._probe is None:
            from dataclasses import replace

            n = self.cfg.train.probe_windows
            try:
                ds = WindowDataset(self.roots, "test", replace(self.cfg.data, sampling="uniform", stride=1),
                                   image_size=self.cfg.robot.image_size)
            except DataError:
                self._probe = {}
                return None
            idx = [i for i, (_k, t) in enumerate(ds.index) if t % 8 == 0][:n]
            if len(idx) < 2:
                self._probe = {}
                return None
            specs = [ds.spec(i) for i in idx]
            batch = self._assemble(specs)
            if "current" not in batch and isinstance(self.codec, PixelCodec) and self.codec.with_depth:
                Tc = self.cfg.data.context  # RGB-D data without the prior: the current frames for the warp control
                batch["current"] = [self._current_rgbd(w.root, w.name, int(w.t), batch["context"][k, :, Tc - 1])
                                    for k, w in enumerate(specs)]
            rng = np.random.default_rng(0)
            order = rng.permutation(len(idx))
            perm = np.empty_like(order)
            perm[order] = np.roll(order, 1)  # a derangement: no window keeps its own actions
            batch["perm"] = torch.as_tensor(perm)
            self._probe = batch
        return self._probe or None

    @torch.no_grad()
    def _probe_predict(self, model: torch.nn.Module, batch: dict[str, Any], actions: torch.Tensor) -> torch.Tensor:
        """Future latents (B, C, L, h, w): the posterior mean (data parameterisation) or a fixed-noise 1-step sample."""
        context, offsets = batch["context"], batch["offsets"]
        prior = self._prior(batch["current"], actions) if self.cfg.model.geometric_prior else None
        B, C, _, h, w = context.shape
        shape = (B, C, actions.shape[1], h, w)
        x0 = torch.randn(shape, generator=torch.Generator().manual_seed(0)).to(context.device)
        cond: dict[str, Any] = {"context": context, "actions": actions, "offsets": offsets}
        if prior is not None:
            cond["prior"] = prior.channels()
        if self.cfg.objective.parameterization == "data":
            x = self._mean(model, x0, cond)
        else:
            x = sample(model, shape, cond, steps=1, x0=x0, parameterization="velocity", device=context.device)
        if self.cfg.model.prior_composite and prior is not None:
            return prior.composite(x)
        base = prior.warp if prior is not None else context[:, :, -1:]
        return x + base if self.cfg.model.predict_delta else x

    def _rgb(self, latents: torch.Tensor) -> np.ndarray:
        """(B, C, L, h, w) latents -> (B, L, H, W, 3) uint8."""
        B, C, L, h, w = latents.shape
        flat = latents.transpose(1, 2).reshape(B * L, C, h, w).float()
        rgb = images_to_uint8(self.codec.decode(flat))
        return rgb.reshape(B, L, *rgb.shape[1:])

    @torch.no_grad()
    def probe(self, model: torch.nn.Module) -> dict[str, float]:
        """Action gain of ``model`` on the fixed held-out windows: PSNR (dB, RGB) with each window's own
        actions, with another window's, their difference (mean over frames, and over frames 6-11), and
        copy's. PSNR here is of the MSE pooled over the windows, per future frame: the robot's stops make
        some frames exact copies, and their 148 dB would swamp a mean of per-window PSNRs."""
        from navwm_cli.metrics.image import pooled_psnr as psnr

        batch = self._probe_batch()
        if batch is None or self.autoregressive:
            return {}
        was_training = model.training
        model.eval()
        try:
            truth = self._rgb(batch["future"])
            predicted = self._rgb(self._probe_predict(model, batch, batch["actions"]))
            true = psnr(predicted, truth)  # (L,)
            shuffled = psnr(self._rgb(self._probe_predict(model, batch, batch["actions"][batch["perm"]])), truth)
        finally:
            model.train(was_training)
        copy = psnr(self._rgb(batch["context"][:, :, -1:].expand_as(batch["future"])), truth)
        gain = true - shuffled  # (L,)
        late = slice(5, None)  # frames 6-11 (of 11)
        out = {"probe_psnr": round(float(true.mean()), 3), "probe_psnr_shuffled": round(float(shuffled.mean()), 3),
               "probe_copy_psnr": round(float(copy.mean()), 3), "action_gain": round(float(gain.mean()), 3),
               "action_gain_late": round(float(gain[late].mean()), 3)}
        if "current" in batch:  # the weight-free control beside copy; the batch is fixed, so measured once
            if "warp_psnr" not in batch:
                prior = self._prior(batch["current"], batch["actions"])
                warped = self._rgb(prior.warp)
                batch["warp_psnr"] = round(float(psnr(warped, truth).mean()), 3)
                if self.cfg.model.geometric_prior:  # where the warp is right and where it has holes
                    batch["valid"] = prior.valid_pixels().cpu().numpy()
                    batch["warp_regions"] = _regions(warped, truth, batch["valid"])
            out["probe_warp_psnr"] = batch["warp_psnr"]
            if "valid" in batch:
                mine = _regions(predicted, truth, batch["valid"])
                out.update({"probe_psnr_valid": mine["valid"], "probe_psnr_holes": mine["holes"],
                            "probe_warp_psnr_valid": batch["warp_regions"]["valid"],
                            "probe_warp_psnr_holes": batch["warp_regions"]["holes"]})
        return out

    def action_scale(self) -> float | None:
        """Metres per action unit, for the planner: with ``data.normalize`` the training datasets'
        ``metric_waypoint_spacing`` (positions were divided by it), else None (metres). None too when
        the datasets disagree on it: then no one scale turns planned metres into the model's units."""
        if not self.cfg.data.normalize:
            return None
        spacings = {float(fmt.DatasetInfo.read(r).metric_waypoint_spacing) for r in self.roots}
        return spacings.pop() if len(spacings) == 1 else None

    def checkpoint_config(self) -> dict[str, Any]:
        return {"navwm": asdict(self.cfg), "model": self.model_cfg, "codec": self.codec.to_dict(),
                "datasets": [str(r) for r in self.roots], "action_scale": self.action_scale()}


def _regions(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> dict[str, float | None]:
    """PSNR (dB, 3 decimals) pooled over the warp's valid pixels and over its holes."""
    from navwm_cli.metrics.image import RegionError

    regions = RegionError()
    regions.add(pred, truth, valid)
    return {k: None if v is None else round(v, 3) for k, v in regions.psnr().items()}


def _depth_weights(codec: Codec, depth_weight: float, device: torch.device) -> torch.Tensor | None:
    """(C,) weights of the latent channels in the distillation term: ``depth_weight`` on the channels a
    pixel codec with depth folds its depth into, 1 elsewhere; None (plain mean) at weight 1."""
    if depth_weight == 1.0:
        return None
    if not (isinstance(codec, PixelCodec) and codec.with_depth):
        raise ConfigError(f"objective.distill_depth_weight={depth_weight}: needs the pixel codec with depth "
                          f"(model.codec=pixel, codec_options.with_depth=true); this run's codec is {codec.codec_id!r}")
    f2 = codec.config.factor ** 2
    weights = torch.ones(4 * f2, device=device)
    weights[3 * f2:] = depth_weight  # pixel_unshuffle keeps each input channel's f x f block together
    return weights


def _masked(model: Any) -> Any:
    """``model`` whose output is zero wherever the warp is valid (read from its own prior input, which
    the objective may slice): a change from the warp in the holes only."""

    def masked(x_t: torch.Tensor, t: torch.Tensor, d: torch.Tensor, **cond: Any) -> torch.Tensor:
        return model(x_t, t, d, **cond) * holes_of(cond["prior"], x_t.shape[1])

    return masked


def reads_depth(navwm: Config, codec: dict[str, Any] | None = None) -> bool:
    """Whether a checkpoint built from ``navwm`` (and its ``codec`` dict) needs depth: an RGB-D codec or the prior."""
    if navwm.model.geometric_prior and navwm.model.prior_depth == "data":
        return True
    if codec is not None:
        from navwm_cli.plugins import make_codec

        options = dict(codec)
        return bool(make_codec(options.pop("codec"), **options).with_depth)
    return bool(build_codec(navwm.model).with_depth)


#: What a distillation teacher must share with the model it teaches: the inputs it reads and what it outputs.
TEACHER_MATCH = ("robot.image_size", "robot.fov_deg", "model.codec", "model.codec_options", "model.predict_delta",
                 "model.geometric_prior", "model.prior_depth", "model.prior_fill", "data.context", "data.horizon",
                 "objective.parameterization", "objective.d_min")


def one_frame_at_a_time(arch: str | None) -> bool:
    """Whether the architecture ``arch`` imagines one future frame per pass (``autoregressive-frame``, cdit)."""
    from navwm_cli.models import MODEL_CLASSES

    return getattr(MODEL_CLASSES.get(arch), "kind", "") == "autoregressive-frame"


def load_teacher(cfg: Config, device: torch.device) -> torch.nn.Module:
    """The frozen EMA network of ``objective.distill_from``, refused where it reads other inputs or outputs
    something else than the model being trained (:data:`TEACHER_MATCH`)."""
    from navwm_cli.checkpoint import load_weights_into
    from navwm_cli.config import load_config_dict

    spec = str(cfg.objective.distill_from)
    ck = load_checkpoint(spec)
    if "navwm" not in ck.config or "model" not in ck.config:
        raise CheckpointError(f"objective.distill_from={spec}: {ck.path} is not a world-model checkpoint")
    if ck.config.get("graph"):
        raise CheckpointError(f"objective.distill_from={spec}: {ck.path} is an exported graph; give its weights")
    theirs = load_config_dict(ck.config["navwm"])
    for key in TEACHER_MATCH:
        sect, name = key.split(".")
        mine, other = getattr(getattr(cfg, sect), name), getattr(getattr(theirs, sect), name)
        if mine != other:
            raise ConfigError(f"objective.distill_from={spec}: the teacher has {key}={other!r}, this run {mine!r}; "
                              "a teacher must read the same inputs and predict the same thing")
    arch = ck.config["model"].get("arch")
    if one_frame_at_a_time(arch):
        raise ConfigError(f"objective.distill_from={spec}: {ck.path} is a {arch} model, which imagines one frame "
                          "at a time; a teacher imagines the whole horizon in one pass (e.g. unet3d)")
    teacher = build_model(ck.config["model"])
    load_weights_into(teacher, ck.weights(ema=True), ck.path)
    return teacher.to(device).eval().requires_grad_(False)


def finetune_setup(checkpoint: str | Path, model_name: str | None, config_path: str | Path | None,
                   overrides: list[str], roots: list[Path] | None = None,
                   notes: list[str] | None = None) -> tuple[Config, dict[str, torch.Tensor]]:
    """The config and initial weights for fine-tuning ``checkpoint`` on the datasets ``roots``.

    The checkpoint's own config is the base (so codec, image size and architecture match);
    ``config_path`` and ``overrides`` change training settings on top of it. Asking for another
    architecture, codec or image size than the checkpoint's is refused. With ``roots``: ``shipped`` on
    RGB-only data is the shipped RGB-only model (:data:`~navwm_cli.checkpoint.SHIPPED_RGB`), a checkpoint
    that reads depth the data lack is refused naming the fix, and the pre-training run's split folder
    (``data.splits_dir``, visualnav-transformer's layout) is kept where it holds every new dataset's
    splits. ``notes`` collects a line for each such choice.
    """
    from navwm_cli.checkpoint import SHIPPED_RGB
    from navwm_cli.config import given_keys, load_config, load_config_dict

    notes = notes if notes is not None else []
    rgb_only = [r for r in roots or [] if not has_depth(r)]
    if rgb_only and str(checkpoint) == "shipped":
        checkpoint = f"shipped:{SHIPPED_RGB}"
        notes.append(f"{rgb_only[0]}: RGB only (no {fmt.DEPTH_FILE}): fine-tuning the shipped RGB-only model "
                     f"{SHIPPED_RGB} (the default shipped model reads depth; `navwm data depth {rgb_only[0]}` "
                     "estimates it)")
    ck = load_checkpoint(checkpoint)
    if "navwm" not in ck.config or "model" not in ck.config:
        raise CheckpointError(f"{ck.path}: not a world-model checkpoint (config.json lacks navwm/model)")
    base = load_config_dict(ck.config["navwm"])
    if rgb_only and reads_depth(base, ck.config.get("codec")):
        what = "reprojects through depth (geometric prior)" if base.model.geometric_prior else "reads depth (RGB-D codec)"
        raise DataError(f"{rgb_only[0]}: RGB only (no {fmt.DEPTH_FILE}), and {checkpoint} {what}, which a fine-tune "
                        f"keeps; `navwm data depth {rgb_only[0]}` estimates depth, or fine-tune the RGB-only model "
                        f"(--from shipped:{SHIPPED_RGB}; plain --from shipped picks it on RGB-only data)")
    inherited = base.data.splits_dir
    base.data.splits_dir = None
    base.train.cache_dir = None  # where the pre-training run kept its latent caches is its machine's business
    if model_name is not None and model_name != base.model.name:
        raise CheckpointError(f"--model {model_name!r} does not match the checkpoint {ck.path}, a {base.model.name!r} model")
    cfg = load_config(config_path, overrides) if config_path else None
    merged = load_config_dict({**asdict(base), **({k: asdict(cfg)[k] for k in ("train", "data", "collect")} if cfg else {})})
    if not config_path:
        from navwm_cli.config import apply_overrides

        apply_overrides(merged, overrides)
    for key in ("robot.image_size", "model.name", "model.codec", "model.codec_options", "model.overrides",
                "model.predict_delta", "model.geometric_prior", "model.prior_depth", "data.context", "data.horizon"):
        sect, field_ = key.split(".")
        new, old = getattr(getattr(merged, sect), field_), getattr(getattr(base, sect), field_)
        if new != old:
            raise CheckpointError(f"{key}={new!r} does not match the checkpoint {ck.path} ({old!r}); "
                                  "the architecture must stay the same to fine-tune")
    if base.objective.distill_from and "objective.distill_from" not in given_keys(config_path, overrides):
        notes.append(f"{ck.path.name} was distilled from {base.objective.distill_from}; this fine-tune learns from the "
                     "data alone (--set objective.distill_from=SPEC distils again)")
        merged.objective.distill_from = None
    if inherited and "data.splits_dir" not in given_keys(config_path, overrides) and roots:
        if all(_has_splits(r, inherited) for r in roots):
            merged.data.splits_dir = inherited
            notes.append(f"splits from the pre-training run: {inherited} (--splits DIR chooses others)")
        else:
            notes.append(f"the pre-training run's split folder {inherited} has no splits of {roots[0].name}; "
                         "each dataset's own splits are used")
    # What the same weights can be trained on anew: how the prior fills the warp's holes, whether the warp is kept.
    base.model.prior_fill, base.model.prior_composite = merged.model.prior_fill, merged.model.prior_composite
    merged.model = base.model
    check_config(merged)
    return merged, ck.weights(ema=True)


def _has_splits(root: Path, splits_dir: str) -> bool:
    """Whether ``splits_dir`` (visualnav-transformer's layout) holds a train split of dataset ``root``."""
    try:
        return (fmt.split_folder(root, splits_dir) / "train" / "traj_names.txt").is_file()
    except DataError:
        return False
