"""The one interface the planner needs from a world model, and the adapter for trained ones.

Anything with these attributes and this ``imagine`` can be planned with: a trained
:class:`~navwm_cli.world.model.WorldModel` through :class:`WorldModelAdapter`, the
simulator's :class:`~navwm_cli.planning.oracle.OracleModel` (the true futures), or a test fake.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from navwm_cli.motion import PlanningError


@runtime_checkable
class WorldModelLike(Protocol):
    """What the planner calls: one batched ``imagine`` per CEM iteration."""

    @property
    def horizon(self) -> int:
        """L, future frames imagined per candidate."""

    @property
    def context_frames(self) -> int:
        """Tc, observed frames the model conditions on (the last one is the current frame)."""

    @property
    def image_size(self) -> int | str:
        """The frames in and out: an int (square, pixels per side) or "HEIGHTxWIDTH" (``robot.image_size``)."""

    @property
    def dt(self) -> float:
        """Seconds between consecutive future frames (one (v, w) command each)."""

    @property
    def max_v(self) -> float:
        """The robot's speed limit, m/s."""

    @property
    def max_w(self) -> float:
        """The robot's turn-rate limit, rad/s."""

    def imagine(self, context: np.ndarray, actions: np.ndarray, velocities: np.ndarray,
                seed: int = 0) -> dict[str, Any]:
        """context (N, Tc, H, W, 3) uint8, actions (N, L, 4), velocities (N, L, 2) ->
        {"rgb": (N, L, H, W, 3) uint8, "depth": (N, L, H, W) metres or None, "latents": any or None}.

        When the planner has the observations' depth it also passes ``context_depth=(N, Tc, H, W)``
        metres; a model that uses depth accepts that keyword (the others are never given it unasked:
        the planner passes it only when it has depth, so depth-free models may omit it)."""


class WorldModelAdapter:
    """A trained ``WorldModel`` behind :class:`WorldModelLike`; it conditions on actions only.

    ``action_scale`` must be the dataset's ``metric_waypoint_spacing`` when the model was trained
    with ``data.normalize`` (positions divided by it); otherwise positions are in metres.
    """

    def __init__(self, world_model: Any, steps: int = 1, action_scale: float | None = None, mean: bool = False) -> None:
        cfg = world_model.cfg
        if cfg.data.normalize and action_scale is None:
            raise PlanningError("this world model was trained with data.normalize=true and records no action_scale "
                                "(its datasets' metric_waypoint_spacing differ, or it predates recording it); "
                                "give action_scale, the metres per action unit, so planned waypoints match")
        if action_scale is not None and not action_scale > 0:
            raise PlanningError(f"action_scale must be > 0 metres per action unit, got {action_scale}")
        # Random-offset models are queried at offsets 1..L, i.e. one frame per control step.
        stride = cfg.data.stride if cfg.data.sampling == "uniform" else 1
        self.world_model = world_model
        self.steps = int(steps)
        self.mean = bool(mean)  # imagine the posterior mean (WorldModel.imagine(mean=True)) instead of a sample
        self.mean_samples = 1  # with mean: averaged over this many starting noises (WorldModel.imagine)
        self.action_scale = float(action_scale) if action_scale is not None else 1.0
        self._dt = stride / float(cfg.robot.fps)

    @property
    def horizon(self) -> int:
        return int(self.world_model.cfg.data.horizon)

    @property
    def context_frames(self) -> int:
        return int(self.world_model.cfg.data.context)

    @property
    def image_size(self) -> int | str:
        return self.world_model.image_size

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def max_v(self) -> float:
        return float(self.world_model.cfg.robot.max_v)

    @property
    def max_w(self) -> float:
        return float(self.world_model.cfg.robot.max_w)

    def imagine(self, context: np.ndarray, actions: np.ndarray, velocities: np.ndarray | None = None,
                seed: int = 0, context_depth: np.ndarray | None = None) -> dict[str, Any]:
        """The trained model's imagination; ``velocities`` are ignored (actions carry the motion)."""
        actions = np.asarray(actions, dtype=np.float32).copy()  # (N, L, 4)
        actions[..., :2] /= self.action_scale
        extra = {} if context_depth is None else {"context_depth": np.ascontiguousarray(context_depth)}
        if self.mean_samples != 1:
            extra["mean_samples"] = self.mean_samples
        return self.world_model.imagine(np.ascontiguousarray(context), actions, steps=self.steps, seed=seed,
                                        mean=self.mean, **extra)


def load_world_model(checkpoint: Any, device: str = "cpu", steps: int = 1,
                     action_scale: float | None = None, mean: bool = False, blind: bool = False) -> WorldModelAdapter:
    """A checkpoint (or run directory, or ``shipped``) loaded and wrapped for planning.

    ``action_scale`` defaults to the one the checkpoint records (a model trained with
    ``data.normalize``: its data's ``metric_waypoint_spacing``). ``blind`` gives its blind control
    (:class:`~navwm_cli.world.controls.BlindWorldModel`).
    """
    from navwm_cli.world.controls import BlindWorldModel
    from navwm_cli.world.model import WorldModel

    wm: Any = WorldModel.from_checkpoint(checkpoint, device=device)
    if action_scale is None:
        action_scale = wm.action_scale
    if blind:
        wm = BlindWorldModel(wm)
    return WorldModelAdapter(wm, steps=steps, action_scale=action_scale, mean=mean)


def model_robot(model: Any, env: Any = None) -> Any:
    """The robot a plan's camera geometry comes from: ``env``'s, else the world model's configuration's
    (``model`` a :class:`WorldModelAdapter` or a control wrapping one), else the default robot."""
    from navwm_cli.sim.robot import RobotConfig

    if env is not None:
        return env.robot
    cfg = getattr(getattr(model, "world_model", None), "cfg", None)
    return cfg.robot if cfg is not None else RobotConfig()


GEOMETRIC_MODELS = ("warp", "copy")


def geometric_model(kind: str, robot: Any, horizon: int = 11) -> WorldModelAdapter:
    """A weight-free world model for ``robot`` (a RobotConfig): ``warp`` (the current RGB-D frame
    reprojected) or ``copy`` (the current frame), one frame per control step."""
    from dataclasses import replace

    from navwm_cli.config import Config
    from navwm_cli.world.controls import CopyWorldModel, WarpWorldModel

    if kind not in GEOMETRIC_MODELS:
        raise PlanningError(f"geometric model {kind!r}: expected one of {', '.join(GEOMETRIC_MODELS)}")
    cfg = Config(robot=replace(robot))
    cfg.data.horizon = int(horizon)
    wm = WarpWorldModel(cfg) if kind == "warp" else CopyWorldModel(cfg)
    return WorldModelAdapter(wm)
