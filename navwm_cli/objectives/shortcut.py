"""The shortcut (one-step flow) objective, its plain flow-matching ablation, and the sampler.

Frans, Hafner, Levine, Abbeel 2024, "One Step Diffusion via Shortcut Models" (official code:
kvfrans/shortcut-models). Conventions, shared with every model in navwm:

- The path is ``x_t = (1 - t) * x0 + t * x1`` with ``x0 ~ N(0, I)`` noise at t = 0 and ``x1`` data
  at t = 1; the flow velocity is ``v = x1 - x0``. (The official code uses ``1 - (1 - 1e-5) t``;
  navwm keeps the exact path since t never reaches 1 during training.)
- A model is any callable ``model(x_t, t, d, **cond) -> out`` with ``x_t`` of shape (B, ...) and
  ``t``, ``d`` float tensors of shape (B,): flow time and step size. ``cond`` holds the model's
  other inputs (context frames, actions, ...); tensors in it are sliced along the batch axis
  together with ``x_t``.
- ``parameterization="velocity"``: ``out`` is the shortcut velocity ``s(x_t, t, d)``;
  ``parameterization="data"``: ``out`` is a data estimate ``x1_hat`` and the velocity is
  ``(x1_hat - x_t) / max(1 - t, eps)`` (the x-prediction of Li & He 2025, "Back to Basics").
  A step of size d moves ``x_t -> x_t + d * s(x_t, t, d)``.

The training batch of B samples is split in two:

- the first ``floor(B * bootstrap_fraction)`` samples get self-consistency targets: a level k is
  stratified over 0 .. K-1 with ``d_min = 1 / 2**K``, ``d = 1 / 2**k``, t is drawn on the d grid
  {0, d, 2d, ...} < 1, and the target is the mean of two half steps of the teacher,
  ``(s(x_t, t, d/2) + s(x_t', t + d/2, d/2)) / 2`` with ``x_t' = x_t + d/2 * s(x_t, t, d/2)``;
  ``x_t'`` and the target are clipped to ``[-clip, clip]`` as in the official code;
- the rest get the flow-matching target ``x1 - x0`` with t ~ U[0, 1), conditioned on
  ``d = d_min``. The paper writes this term as ``s(x_t, t, 0)``, but the official code passes the
  level ``log2(128)``, i.e. ``d = d_min``, to the network; navwm follows the code, so 128-step
  sampling uses exactly the flow-matching conditioning. ``flow_d=0.0`` gives the paper's form.

Where the loss is computed (``loss_space``): ``"velocity"`` (default, the official loss) compares
the model's velocity (converted from ``x1_hat`` for the data parameterisation) with the target
velocity; ``"data"`` compares ``x1_hat`` (converted from the velocity for the velocity
parameterisation) with ``x_t + max(1 - t, eps) * v_target``, which is the velocity loss weighted by
``max(1 - t, eps)**2``. Either way the loss is the mean squared error over every element of the
whole batch: each sample, bootstrap or flow, weighs the same.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from navwm_cli.errors import NavwmError

Model = Callable[..., torch.Tensor]

PARAMETERIZATIONS = ("velocity", "data")
TEACHERS = ("ema", "online")
LOSS_SPACES = ("velocity", "data")
MAX_SAMPLE_STEPS = 128


class ObjectiveError(NavwmError):
    """An objective or sampler was configured or called with impossible values."""


@dataclass
class ShortcutConfig:
    """Settings of the shortcut objective; ``bootstrap_fraction=0`` is plain flow matching."""

    bootstrap_fraction: float = 0.25  # share of the batch with self-consistency targets (NOW 1/4, official 1/8)
    d_min: float = 1.0 / 128  # smallest step size, 1 / 2**K; flow-matching samples are told this d
    teacher: str = "ema"  # "ema": a teacher callable is passed to loss(); "online": the model itself, no grad
    clip: float | None = 4.0  # clip bootstrap targets and the teacher's midpoint to [-clip, clip]; None: off
    parameterization: str = "velocity"  # model output: "velocity" (s) or "data" (x1_hat)
    loss_space: str = "velocity"  # compare velocities or data estimates; see the module docstring
    eps: float = 0.05  # floor on 1 - t when converting between data and velocity
    flow_d: float | None = None  # d given to flow-matching samples; None means d_min (the official code)

    def __post_init__(self) -> None:
        if not 0.0 <= self.bootstrap_fraction <= 1.0:
            raise ObjectiveError(f"bootstrap_fraction must be in [0, 1], got {self.bootstrap_fraction}")
        levels = math.log2(1.0 / self.d_min) if self.d_min > 0 else float("nan")
        if not (levels >= 1 and abs(levels - round(levels)) < 1e-9):
            raise ObjectiveError(f"d_min must be 1 / 2**K with K >= 1 (1/2, 1/4, ..., 1/128), got {self.d_min}")
        if self.teacher not in TEACHERS:
            raise ObjectiveError(f"teacher must be one of {TEACHERS}, got {self.teacher!r}")
        if self.parameterization not in PARAMETERIZATIONS:
            raise ObjectiveError(f"parameterization must be one of {PARAMETERIZATIONS}, got {self.parameterization!r}")
        if self.loss_space not in LOSS_SPACES:
            raise ObjectiveError(f"loss_space must be one of {LOSS_SPACES}, got {self.loss_space!r}")
        if self.clip is not None and self.clip <= 0:
            raise ObjectiveError(f"clip must be positive or None, got {self.clip}")
        if not 0.0 < self.eps <= 1.0:
            raise ObjectiveError(f"eps must be in (0, 1], got {self.eps}")
        if self.flow_d is not None and not 0.0 <= self.flow_d <= 1.0:
            raise ObjectiveError(f"flow_d must be in [0, 1] or None, got {self.flow_d}")

    @property
    def num_levels(self) -> int:
        """K = log2(1 / d_min): bootstrap levels k = 0 .. K-1, i.e. d = 1 .. 2 * d_min."""
        return round(math.log2(1.0 / self.d_min))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---- conversions between the two parameterisations -------------------------------------------


def _bcast(v: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(B,) -> (B, 1, ..., 1) to broadcast against ``like`` (B, ...)."""
    return v.reshape(v.shape[0], *([1] * (like.ndim - 1)))


def to_velocity(
    out: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor, parameterization: str, eps: float
) -> torch.Tensor:
    """The velocity a model output stands for."""
    if parameterization == "velocity":
        return out
    return (out - x_t) / _bcast((1.0 - t).clamp_min(eps), x_t)


def to_data(v: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor, eps: float) -> torch.Tensor:
    """The data estimate a velocity stands for (the inverse of ``to_velocity`` for "data")."""
    return x_t + _bcast((1.0 - t).clamp_min(eps), x_t) * v


def _slice_cond(cond: dict[str, Any], index: slice, batch: int) -> dict[str, Any]:
    """Slice every tensor in ``cond`` with a leading batch axis; leave the rest as it is."""
    return {
        k: (v[index] if isinstance(v, torch.Tensor) and v.ndim > 0 and v.shape[0] == batch else v)
        for k, v in cond.items()
    }


def _check_batch(x1: torch.Tensor) -> None:
    if x1.ndim < 1 or x1.shape[0] < 1:
        raise ObjectiveError(f"x1 must have a non-empty batch axis, got shape {tuple(x1.shape)}")


# ---- the objectives --------------------------------------------------------------------------


class ShortcutObjective:
    """Flow matching at d_min plus bootstrap self-consistency targets for d = 1 .. 2 d_min."""

    def __init__(self, config: ShortcutConfig | None = None) -> None:
        self.config = config if config is not None else ShortcutConfig()

    def num_bootstrap(self, batch: int) -> int:
        """How many of ``batch`` samples get bootstrap targets."""
        return int(math.floor(batch * self.config.bootstrap_fraction + 1e-9))

    def levels(self, n: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """Stratified levels k for n bootstrap samples: 0, 1, ..., K-1, 0, 1, ... (long, (n,))."""
        return torch.arange(n, device=device) % self.config.num_levels

    def flow_d(self) -> float:
        return self.config.d_min if self.config.flow_d is None else self.config.flow_d

    @torch.no_grad()
    def bootstrap_targets(
        self,
        teacher: Model,
        x_t: torch.Tensor,
        t: torch.Tensor,
        d: torch.Tensor,
        cond: dict[str, Any],
    ) -> torch.Tensor:
        """Two teacher half steps of d/2 from (x_t, t); the mean velocity, clipped."""
        cfg = self.config
        half = d / 2  # (n,)
        v1 = to_velocity(teacher(x_t, t, half, **cond), x_t, t, cfg.parameterization, cfg.eps)
        x_mid = x_t + _bcast(half, x_t) * v1
        if cfg.clip is not None:
            x_mid = x_mid.clamp(-cfg.clip, cfg.clip)
        t_mid = t + half
        v2 = to_velocity(teacher(x_mid, t_mid, half, **cond), x_mid, t_mid, cfg.parameterization, cfg.eps)
        target = (v1 + v2) / 2
        if cfg.clip is not None:
            target = target.clamp(-cfg.clip, cfg.clip)
        return target

    def targets(
        self,
        x1: torch.Tensor,
        cond: dict[str, Any] | None = None,
        teacher: Model | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """Inputs and target velocities for one batch: x_t, t, d, v_target, bootstrap mask, x0."""
        _check_batch(x1)
        cond = cond or {}
        B, device, dtype = x1.shape[0], x1.device, x1.dtype
        n_b = self.num_bootstrap(B)
        if n_b > 0 and teacher is None:
            raise ObjectiveError(
                "the bootstrap targets need a teacher: pass teacher= (an EMA model) or use teacher='online'"
            )
        x0 = torch.randn(x1.shape, generator=generator, device=device, dtype=dtype)

        # bootstrap part: d on the 1/2**k ladder, t on the d grid
        k = self.levels(n_b, device)  # (n_b,)
        sections = (2**k).to(dtype)  # (n_b,) = 1 / d
        j = torch.floor(torch.rand(n_b, generator=generator, device=device, dtype=dtype) * sections)
        t_b = j / sections
        d_b = 1.0 / sections
        # flow-matching part: t uniform, d = d_min
        t_f = torch.rand(B - n_b, generator=generator, device=device, dtype=dtype)
        d_f = torch.full((B - n_b,), self.flow_d(), device=device, dtype=dtype)

        t = torch.cat([t_b, t_f])  # (B,)
        d = torch.cat([d_b, d_f])  # (B,)
        x_t = (1 - _bcast(t, x1)) * x0 + _bcast(t, x1) * x1
        v_target = x1 - x0
        if n_b > 0:
            part = slice(0, n_b)
            assert teacher is not None
            v_boot = self.bootstrap_targets(teacher, x_t[part], t_b, d_b, _slice_cond(cond, part, B))
            v_target = torch.cat([v_boot, v_target[n_b:]])
        bootstrap = torch.arange(B, device=device) < n_b
        return {"x_t": x_t, "t": t, "d": d, "v_target": v_target, "bootstrap": bootstrap, "x0": x0}

    def _teacher(self, model: Model, teacher: Model | None) -> Model | None:
        if self.config.teacher == "ema":
            return teacher
        if teacher is not None:
            raise ObjectiveError("teacher='online' uses the model itself; do not pass teacher= as well")
        return _OnlineTeacher(model)

    def loss(
        self,
        model: Model,
        x1: torch.Tensor,
        cond: dict[str, Any] | None = None,
        teacher: Model | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The mean squared error of one batch (a scalar with grad) and floats to log."""
        cfg = self.config
        cond = cond or {}
        batch = self.targets(x1, cond, self._teacher(model, teacher), generator)
        x_t, t, d, v_target, mask = batch["x_t"], batch["t"], batch["d"], batch["v_target"], batch["bootstrap"]
        out = model(x_t, t, d, **cond)
        if out.shape != x_t.shape:
            raise ObjectiveError(f"model output has shape {tuple(out.shape)}, expected {tuple(x_t.shape)} like x_t")
        if cfg.loss_space == "velocity":
            pred, target = to_velocity(out, x_t, t, cfg.parameterization, cfg.eps), v_target
        else:
            pred = out if cfg.parameterization == "data" else to_data(out, x_t, t, cfg.eps)
            target = to_data(v_target, x_t, t, cfg.eps)
        per_sample = (pred - target).pow(2).flatten(1).mean(1)  # (B,)
        loss = per_sample.mean()
        logs = {"loss": float(loss.detach())}
        n_b = int(mask.sum())
        if n_b > 0:
            logs["loss_bootstrap"] = float(per_sample[mask].mean().detach())
            logs["v_magnitude_bootstrap"] = float(v_target[mask].pow(2).mean().sqrt())
        if n_b < len(mask):
            logs["loss_flow"] = float(per_sample[~mask].mean().detach())
        logs["bootstrap_ratio"] = n_b / len(mask)
        return loss, logs


class FlowMatchingObjective(ShortcutObjective):
    """Plain flow matching, the ablation: every sample at d = d_min, no teacher."""

    def __init__(self, config: ShortcutConfig | None = None) -> None:
        base = config if config is not None else ShortcutConfig()
        super().__init__(ShortcutConfig(**{**base.to_dict(), "bootstrap_fraction": 0.0}))

    def _teacher(self, model: Model, teacher: Model | None) -> Model | None:
        return None


class _OnlineTeacher:
    """The model under ``no_grad`` and in eval mode (the stop-gradient teacher)."""

    def __init__(self, model: Model) -> None:
        self.model = model

    def __call__(self, x_t: torch.Tensor, t: torch.Tensor, d: torch.Tensor, **cond: Any) -> torch.Tensor:
        module = self.model if isinstance(self.model, nn.Module) else None
        was_training = module.training if module is not None else False
        if module is not None:
            module.eval()
        try:
            with torch.no_grad():
                return self.model(x_t, t, d, **cond)
        finally:
            if module is not None and was_training:
                module.train()


# ---- sampling --------------------------------------------------------------------------------


def check_steps(steps: int) -> int:
    """``steps`` itself when it is a power of two in [1, 128], else an error naming it."""
    if (
        isinstance(steps, bool)
        or not isinstance(steps, int)
        or not 1 <= steps <= MAX_SAMPLE_STEPS
        or steps & (steps - 1)
    ):
        raise ObjectiveError(
            f"steps must be a power of two in [1, {MAX_SAMPLE_STEPS}] (1, 2, 4, ..., 128), got {steps!r}"
        )
    return steps


@torch.no_grad()
def sample(
    model: Model,
    shape: tuple[int, ...] | torch.Size,
    cond: dict[str, Any] | None = None,
    steps: int = 1,
    generator: torch.Generator | None = None,
    x0: torch.Tensor | None = None,
    parameterization: str = "velocity",
    eps: float = 0.05,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Euler-integrate from noise ``x0`` (drawn when not given) to data in ``steps`` steps of d = 1/steps."""
    check_steps(steps)
    if parameterization not in PARAMETERIZATIONS:
        raise ObjectiveError(f"parameterization must be one of {PARAMETERIZATIONS}, got {parameterization!r}")
    cond = cond or {}
    if x0 is None:
        x = torch.randn(tuple(shape), generator=generator, device=device, dtype=dtype)
    else:
        if tuple(x0.shape) != tuple(shape):
            raise ObjectiveError(f"x0 has shape {tuple(x0.shape)}, expected {tuple(shape)}")
        x = x0.clone()
    B = x.shape[0]
    d = torch.full((B,), 1.0 / steps, device=x.device, dtype=x.dtype)
    for i in range(steps):
        t = torch.full((B,), i / steps, device=x.device, dtype=x.dtype)
        v = to_velocity(model(x, t, d, **cond), x, t, parameterization, eps)
        x = x + _bcast(d, x) * v
    return x
