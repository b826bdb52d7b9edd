"""Typed configuration: YAML files plus ``--set a.b=c`` overrides.

Every section is a dataclass with a comment per field. ``load_config`` starts
from the defaults, applies a YAML file, then each override in order, and checks
every value against the field's type. An unknown key names its full path and
the closest valid key; a wrong type names the key, the value and the type.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from navwm_cli.errors import ConfigError
from navwm_cli.sim.robot import RobotConfig as RobotSection  # the robot section is the simulator's own

# configs/ ships inside the wheel as navwm_cli/configs; a source checkout has it at the top.
_HERE = Path(__file__).resolve().parent
CONFIG_DIR = _HERE / "configs" if (_HERE / "configs").is_dir() else _HERE.parent / "configs"


@dataclass
class CollectSection:
    scene: str = "apartment-7"  # scene to collect when --scene/--scenes is not given
    trajectories: int = 40  # trajectories per scene
    min_steps: int = 24  # shortest trajectory kept, in frames
    max_steps: int = 80  # the expert is cut off after this many steps (at most max_steps + 1 frames)
    min_goal_distance: float = 2.0  # geodesic start-goal distance range, metres
    max_goal_distance: float = 9.0
    noise_v: float = 0.08  # std of Gaussian noise on the expert's v (m/s), for action diversity
    noise_w: float = 0.35  # std of Gaussian noise on the expert's w (rad/s)
    explore: float = 0.1  # per-step chance of a 2-8 step detour: stop, turn in place or a random arc (sim.expert.Excursions)
    test_fraction: float = 0.1  # share of trajectories in the test split
    jpeg_quality: int = 95  # JPEG quality of the saved frames
    workers: int = 2  # worker processes (0 = in this process)
    seed: int = 0  # collection seed; trajectory i of a scene is a pure function of (scene, seed, i)


@dataclass
class DataSection:
    context: int = 1  # context frames before (and including) the current frame
    horizon: int = 11  # future frames predicted per window
    sampling: Literal["uniform", "random"] = "uniform"  # window sampling (random = the paper's)
    stride: int = 1  # frame stride between future frames for uniform sampling
    max_offset: int = 20  # random sampling: largest offset of the final frame
    normalize: bool = False  # divide positions by the dataset's metric_waypoint_spacing
    splits_dir: str | None = None  # visualnav-transformer's data_splits folder (<dir>/<dataset>/{train,test}/traj_names.txt); None: <dataset>/splits


@dataclass
class ModelSection:
    name: str = "unet3d-tiny"  # a preset of navwm_cli.models.WORLD_MODELS (unet3d-*, cdit-*)
    overrides: dict[str, Any] = field(default_factory=dict)  # preset fields to change, e.g. {heads: 2}
    codec: str = "pixel"  # image <-> latent codec id (pixel, sd-vae, taesd, or a plugin's)
    codec_options: dict[str, Any] = field(default_factory=lambda: {"factor": 4, "with_depth": True})
    predict_delta: bool = True  # the model's data are the change from the current frame's latent (or its warp)
    geometric_prior: bool = False  # unet3d reads the current RGB-D frame reprojected into each future pose (models/prior.py)
    prior_fill: str = "current"  # the geometric prior's holes: "current" (the current frame's pixel), "nearest" (nearest valid pixel of the row) or "background" (the farther of the row's two nearest)
    prior_composite: bool = False  # with geometric_prior and predict_delta: the output is the warp wherever it is valid, the network only fills its holes (pixel codec)
    prior_depth: Literal["data", "floor"] = "data"  # the depth the prior reprojects through: the data's (depth.npz, or the robot's depth camera), or "floor", no depth at all: a level floor at robot.camera_height below the horizon, 3 m beyond (RGB-only data; models/prior.py)


@dataclass
class ObjectiveSection:
    name: Literal["shortcut", "flow"] = "shortcut"  # shortcut (one-step) or plain flow matching (ablation)
    bootstrap_fraction: float = 0.25  # share of the batch with self-consistency targets (NOW 1/4, official 1/8)
    d_min: float = 0.5  # smallest shortcut step, 1 / 2**K; CPU scale: 1/2 (docs/results.md), the paper: 1/128
    teacher: Literal["ema", "online"] = "online"  # bootstrap targets from the EMA or a stop-gradient copy
    parameterization: Literal["velocity", "data"] = "data"  # what the network outputs
    loss_space: Literal["velocity", "data"] = "data"  # where the squared error is taken (the paper's code: velocity)
    clip: float = 4.0  # clip of bootstrap targets
    distill_from: str | None = None  # a trained world model (checkpoint, run, shipped[:NAME]) whose posterior mean the model also learns
    distill_weight: float = 1.0  # weight of that term: the squared error to the teacher's one-step posterior mean
    distill_noise: Literal["shared", "independent"] = "shared"  # the teacher's starting noise: the student's, or its own draw
    distill_candidates: float = 0.0  # share of the distilled samples driven by candidates drawn as the planner's search draws them
    distill_depth_weight: float = 1.0  # weight of the depth channel's squared error in that term (pixel codec with depth)


@dataclass
class TrainSection:
    steps: int = 2000  # optimiser steps in total (a resumed run stops here too)
    batch_size: int = 16  # global batch, split across DDP ranks
    lr: float = 3e-4  # peak learning rate (AdamW)
    weight_decay: float = 0.01
    warmup: int = 100  # linear warm-up steps, then cosine decay
    min_lr_ratio: float = 0.1  # the cosine ends at lr * min_lr_ratio
    grad_clip: float = 1.0  # max global gradient norm (0 = off)
    ema_decay: float = 0.999  # EMA of the weights
    log_every: int = 10  # steps between metrics.jsonl lines
    ckpt_every: int = 200  # steps between checkpoints (and one at the end)
    keep_last: int = 3  # checkpoints kept
    bf16: Literal["auto", "on", "off"] = "auto"  # auto: CUDA, or a CPU with AMX / AVX512-BF16
    latent_cache: bool = True  # encode each dataset once into a memory-mapped latent store
    cache_dir: str | None = None  # where latent caches live; None: <dataset>/.cache, or the user cache for a read-only dataset
    probe_every: int = 100  # steps between action-gain probes on held-out windows (metrics.jsonl); 0 = off
    probe_windows: int = 32  # held-out windows (the datasets' test split) the probe scores
    seed: int = 0  # batches and noise of step s are a pure function of (seed, s, rank)


@dataclass
class PolicySection:
    """The goal-conditioned network of ``navwm policy train`` (GNM / ViNT shape; models/gnm.py).

    Samples are drawn as ViNT draws them: a current frame, and a goal offset uniform in
    ``[0, max_distance]`` waypoint steps (clipped to the trajectory); offset 0 means a negative,
    a frame of another trajectory labelled ``max_distance``. Waypoints are learned only where
    ``min_action_distance < distance < max_action_distance`` and the goal is not a negative.
    """

    name: str = "gnm-tiny"  # a preset of navwm_cli.models.gnm.PRESETS
    overrides: dict[str, Any] = field(default_factory=dict)  # preset fields to change, e.g. {embed: 64}
    waypoint_spacing: int = 2  # frames per waypoint step: the unit of distances and predicted waypoints
    max_distance: int = 20  # the largest goal offset in waypoint steps, and the label of negatives
    min_action_distance: int = 0  # waypoints are learned for goals strictly farther than this...
    max_action_distance: int = 20  # ...and strictly nearer than this (ViNT's action mask)
    alpha: float = 0.5  # loss = alpha * 0.01 * distance MSE + (1 - alpha) * waypoint MSE (ViNT's weighting)


@dataclass
class CriticSection:
    """The goal-progress critic of ``navwm critic`` (models/critic.py): its data and its training.

    Data (``navwm critic collect``, planning/critic_data.py): start states in ``scenes``, each with
    ``candidates`` command sequences drawn as the CEM draws them, imagined by every model of
    ``imaginers`` and driven in the simulator, and goals of every kind labelled with the geodesic
    distance from each candidate's true end to the goal. Training (``navwm critic train``,
    training/critic.py) regresses that distance and ranks the candidates of each state and goal.
    """

    name: str = "critic-tiny"  # a preset of navwm_cli.models.critic.PRESETS
    overrides: dict[str, Any] = field(default_factory=dict)  # preset fields to change, e.g. {embed: 64}
    scenes: str = "10-29"  # apartments labels come from: the benchmark protocol's training list, never its validation or test
    states: int = 100  # start states per scene
    states_per_file: int = 10  # start states per data file (the unit a resumed collection skips)
    candidates: int = 24  # command sequences per start state: the anchor grid, perturbed anchors, random, proposals
    proposals: int = 2  # of them, the goal network's proposals for the first image goals
    proposer: str = "shipped:gnm-tiny-apartments"  # the goal network that proposes
    image_goals: int = 4  # goal images per start state (three quarters on the route to a random place, the rest random views)
    text_goals: int = 2  # objects named per start state
    point_goals: int = 2  # goal points per start state (one 0.5-4 m away, one 4-8 m)
    near_wall_fraction: float = 0.25  # share of start states 2 cm from an obstacle (where the planner gets pinned)
    imaginers: list[str] = field(default_factory=lambda: [  # model specs whose imagination is judged (the shipped critic's)
        "shipped:unet3d-cpu-apartments", "shipped:unet3d-cpu-composite-apartments", "warp",
        "blind=shipped:unet3d-cpu-apartments", "oracle"])
    text_encoder: str = "shipped:textimage-tiny-apartments"  # embeds instructions (and frames, for the text features)
    rank_weight: float = 1.0  # weight of the listwise ranking loss over a state's candidates, beside the distance loss
    rank_temperature: float = 0.5  # metres: the softness of the ranking target softmax(-distance / T)
    contact_weight: float = 0.5  # weight of the contact (touched an obstacle) loss
    locate_weight: float = 1.0  # weight of the image goal's location losses (its pose from the robot, from each end)
    seed: int = 0  # state i of a scene is a pure function of (seed, scene, i)


@dataclass
class PlanningSection:
    """How a plan step searches and drives: ``plan``, ``evaluate navigation``, ``serve`` and ``demo``.

    This is the one place of the planner's defaults: ``CEMConfig()``, ``MPCConfig()`` and the server
    read them from here, and the benchmark protocol ``apartments-v1`` its search (a test pins them, and
    changing the search means a new protocol version; the protocol writes its scorers out, so a new
    default scorer is a row of it). docs/results.md has what they reach; docs/notebook.md the runs that
    chose each ("A search that fits 1.5 s: CEM 16 x 2", "The language recipe, chosen on validation
    apartments", "The distilled student with the map clearance becomes the default").
    """

    samples: int = 16  # CEM candidates imagined and scored per iteration
    iterations: int = 2  # CEM iterations per plan step
    elites: int = 4  # CEM elites refitted each iteration; with fewer samples, every sample is one (min(elites, samples))
    init: Literal["anchor", "random"] = "anchor"  # CEM's first iteration: the anchor grid, or Gaussian around zero
    execute_steps: int = 4  # MPC: commands driven per plan step before re-planning
    max_steps: int = 60  # MPC: the step budget of one drive to a goal, in control steps (4 = 1 s); the protocol's tiers set their own
    wm_mean: bool = True  # world models imagine their posterior mean (one pass), not a sample
    # image goals, no weights to download; the clearance from every real depth frame of the episode (chosen with the
    # distilled default model on 216 validation episodes, docs/results.md "Speed"; apartments-v1 keeps its own recipe);
    # 0.1*follow keeps near the goal network's path where a +policy= proposal joins the search, and is 0 without one
    # (chosen among 0.1, 0.3 and 1 on 216 validation episodes, docs/results.md "The goal network leads")
    image_scorer: str = "latent-l2:pool=8 + 0.4*clearance:depth=map + 0.05*revisit + avoid-seen + 0.1*follow"
    text_scorer: str = "textimage:frames=min + 0.4*clearance + 0.05*revisit + avoid-seen"  # language goals (navwm's own encoder)
    point_scorer: str = "point:felt=true"  # point goals: map distance, what stopped the robot mapped too

    def elites_for(self, samples: int, elites: int | None = None) -> int:
        """``elites`` when given, else this section's elites capped at ``samples``."""
        return min(self.elites, samples) if elites is None else elites

    @property
    def scorers(self) -> dict[str, str]:
        """The scorer spec of each goal kind (image, text, point)."""
        return {"image": self.image_scorer, "text": self.text_scorer, "point": self.point_scorer}


@dataclass
class Config:
    robot: RobotSection = field(default_factory=RobotSection)
    collect: CollectSection = field(default_factory=CollectSection)
    data: DataSection = field(default_factory=DataSection)
    model: ModelSection = field(default_factory=ModelSection)
    objective: ObjectiveSection = field(default_factory=ObjectiveSection)
    train: TrainSection = field(default_factory=TrainSection)
    policy: PolicySection = field(default_factory=PolicySection)
    critic: CriticSection = field(default_factory=CriticSection)
    planning: PlanningSection = field(default_factory=PlanningSection)
    seed: int = 0  # global seed


# --------------------------------------------------------------------------- type checking


_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is not None:
        return f"{origin.__name__}[{', '.join(_type_name(a) for a in typing.get_args(tp))}]"
    return "null" if tp is type(None) else getattr(tp, "__name__", str(tp))


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Return ``value`` checked (and widened, int -> float) against ``tp``."""
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{key}: got {value!r} ({type(value).__name__}), expected {_type_name(tp)}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad
        return _build(tp, value, key)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise bad
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _coerce(key, value, arg)
            except ConfigError:
                continue
        raise bad
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        _k_tp, v_tp = typing.get_args(tp) or (str, Any)
        return {str(k): _coerce(f"{key}.{k}", v, v_tp) for k, v in value.items()}
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise bad
        (item_tp, *_rest) = typing.get_args(tp) or (Any,)
        items = [_coerce(f"{key}[{i}]", v, item_tp) for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if tp is Any:
        return value
    if tp is type(None):
        if value is not None:
            raise bad
        return None
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is float:
        if isinstance(value, str) and _FLOAT.fullmatch(value.strip()):
            return float(value)  # YAML 1.1 reads 1e-3 as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    raise ConfigError(f"{key}: unsupported field type {_type_name(tp)}")


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _unknown(prefix: str, key: str, valid: list[str]) -> ConfigError:
    path = f"{prefix}.{key}" if prefix else key
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    hint = f"; did you mean {(prefix + '.' if prefix else '') + close[0]!r}?" if close else ""
    return ConfigError(f"unknown config key {path!r}{hint} (valid keys: {', '.join(valid)})")


def _build(cls: type, values: dict[str, Any], prefix: str = "", base: Any = None) -> Any:
    """Build dataclass ``cls`` from ``values`` over ``base`` (or the defaults)."""
    types_ = _field_types(cls)
    obj = base if base is not None else cls()
    if cls is ModelSection and "codec" in values and values["codec"] != obj.codec:
        obj.codec_options = {}  # options belong to their codec: another codec starts from its own defaults
    for key, value in values.items():
        if key not in types_:
            raise _unknown(prefix, str(key), list(types_))
        path = f"{prefix}.{key}" if prefix else key
        tp = types_[key]
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            _build(tp, value, path, getattr(obj, key))
        elif typing.get_origin(tp) is dict and isinstance(value, dict):
            setattr(obj, key, {**getattr(obj, key), **_coerce(path, value, tp)})  # dicts merge key by key
        else:
            setattr(obj, key, _coerce(path, value, tp))
    return obj


# --------------------------------------------------------------------------- loading


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b=value`` into its key path and its YAML-parsed value."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, for example collect.trajectories=500")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set {text!r}: empty key component in {key!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {text!r}: value is not valid YAML ({exc.__class__.__name__})") from None
    return parts, value


def resolve_config_path(path: str | Path) -> Path:
    """A config path as given, or a bare name (``cpu-tiny``) from ``configs/``."""
    p = Path(path)
    if p.exists():
        return p
    named = CONFIG_DIR / f"{p.name}.yaml" if p.suffix == "" else CONFIG_DIR / p.name
    if named.exists():
        return named
    raise ConfigError(f"config file {str(path)!r} not found (nor {named})")


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Defaults, then the YAML file at ``path``, then each ``a.b=c`` override."""
    config = Config()
    if path is not None:
        p = resolve_config_path(path)
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"config file {str(p)!r} is not valid YAML: {exc}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"config file {str(p)!r}: top level must be a mapping, got {type(data).__name__}")
        try:
            _build(Config, data, "", config)
        except ConfigError as exc:
            raise ConfigError(f"{p}: {exc}") from None
    apply_overrides(config, overrides)
    return config


def _leaves(data: Any, prefix: str) -> set[str]:
    """``prefix`` and every dotted key path below it in ``data`` (a YAML mapping)."""
    keys = {prefix} if prefix else set()
    if isinstance(data, dict):
        for k, v in data.items():
            keys |= _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    return keys


def given_keys(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> set[str]:
    """The dotted keys a config file and ``--set`` overrides name (``model``, ``model.codec_options``,
    ``model.codec_options.with_depth``, ...): what the user asked for, as against the defaults."""
    keys: set[str] = set()
    if path is not None:
        try:
            keys |= _leaves(yaml.safe_load(resolve_config_path(path).read_text()) or {}, "")
        except yaml.YAMLError:
            pass  # load_config reports it
    for text in overrides:
        parts, value = parse_override(text)
        keys |= {".".join(parts[:i]) for i in range(1, len(parts) + 1)} | _leaves(value, ".".join(parts))
    return keys


def apply_overrides(config: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """Apply ``a.b=c`` overrides in order to ``config`` (in place) and check the result."""
    for text in overrides:
        parts, value = parse_override(text)
        nested: Any = value
        for part in reversed(parts):
            nested = {part: nested}
        _build(Config, nested, "", config)
    check_config(config)
    return config


def _require(ok: bool, key: str, value: Any, what: str) -> None:
    if not ok:
        raise ConfigError(f"{key}: got {value!r}, expected {what}")


def check_config(config: Config) -> None:
    """Range checks that types alone cannot express."""
    r, c, d = config.robot, config.collect, config.data
    r.validate()
    _require(c.trajectories >= 1, "collect.trajectories", c.trajectories, "at least 1")
    _require(2 <= c.min_steps <= c.max_steps, "collect.min_steps", c.min_steps, f"in [2, collect.max_steps={c.max_steps}]")
    _require(0 < c.min_goal_distance <= c.max_goal_distance, "collect.min_goal_distance", c.min_goal_distance,
             f"positive and at most collect.max_goal_distance={c.max_goal_distance}")
    _require(0.0 <= c.test_fraction < 1.0, "collect.test_fraction", c.test_fraction, "a fraction in [0, 1)")
    _require(1 <= c.jpeg_quality <= 100, "collect.jpeg_quality", c.jpeg_quality, "in [1, 100]")
    _require(c.workers >= 0, "collect.workers", c.workers, "0 or more")
    _require(d.context >= 1, "data.context", d.context, "at least 1")
    _require(d.horizon >= 1, "data.horizon", d.horizon, "at least 1")
    _require(d.stride >= 1, "data.stride", d.stride, "at least 1")
    _require(d.max_offset >= d.horizon, "data.max_offset", d.max_offset, f"at least data.horizon={d.horizon}")
    t = config.train
    _require(t.steps >= 1, "train.steps", t.steps, "at least 1")
    _require(t.batch_size >= 1, "train.batch_size", t.batch_size, "at least 1")
    _require(t.lr > 0, "train.lr", t.lr, "a positive learning rate")
    _require(0.0 <= t.ema_decay < 1.0, "train.ema_decay", t.ema_decay, "in [0, 1)")
    _require(t.probe_every >= 0, "train.probe_every", t.probe_every, "0 (off) or more steps")
    _require(t.probe_windows >= 2, "train.probe_windows", t.probe_windows, "at least 2 (actions are permuted among them)")
    _require(0.0 <= c.explore <= 1.0, "collect.explore", c.explore, "a probability in [0, 1]")
    _require(t.log_every >= 1 and t.ckpt_every >= 1, "train.log_every/ckpt_every", (t.log_every, t.ckpt_every), "at least 1")
    p = config.policy
    _require(p.waypoint_spacing >= 1, "policy.waypoint_spacing", p.waypoint_spacing, "at least 1 frame")
    _require(p.max_distance >= 1, "policy.max_distance", p.max_distance, "at least 1 waypoint step")
    _require(0 <= p.min_action_distance < p.max_action_distance, "policy.min_action_distance", p.min_action_distance,
             f"0 or more and below policy.max_action_distance={p.max_action_distance}")
    _require(0.0 <= p.alpha <= 1.0, "policy.alpha", p.alpha, "in [0, 1]")
    m = config.model
    from navwm_cli.geometry import FILLS  # the one list of fills (geometry needs torch, so imported here)

    _require(m.prior_fill in FILLS, "model.prior_fill", m.prior_fill, " or ".join(repr(f) for f in FILLS))
    _require(not m.prior_composite or (m.geometric_prior and m.predict_delta), "model.prior_composite",
             m.prior_composite, "false, or true with model.geometric_prior=true and model.predict_delta=true")
    pl = config.planning
    _require(pl.samples >= 1, "planning.samples", pl.samples, "at least 1")
    _require(pl.iterations >= 1, "planning.iterations", pl.iterations, "at least 1")
    _require(pl.elites >= 1, "planning.elites", pl.elites, "at least 1 (capped at planning.samples)")
    _require(pl.execute_steps >= 1, "planning.execute_steps", pl.execute_steps, "at least 1 command")
    for kind, spec in pl.scorers.items():
        _require(bool(spec.strip()), f"planning.{kind}_scorer", spec, "a scorer spec, e.g. point")
    o = config.objective
    _require(0.0 <= o.bootstrap_fraction < 1.0, "objective.bootstrap_fraction", o.bootstrap_fraction, "in [0, 1)")
    _require(o.distill_weight >= 0.0, "objective.distill_weight", o.distill_weight, "0 or more")
    _require(o.distill_depth_weight > 0.0, "objective.distill_depth_weight", o.distill_depth_weight, "above 0")
    _require(0.0 <= o.distill_candidates <= 1.0, "objective.distill_candidates", o.distill_candidates, "in [0, 1]")
    _require(o.distill_candidates == 0.0 or not config.data.normalize, "objective.distill_candidates",
             o.distill_candidates, "0 with data.normalize=true (candidates are drawn in metres)")
    _require(o.distill_from is None or o.parameterization == "data", "objective.distill_from", o.distill_from,
             "unset, or set with objective.parameterization=data (the posterior mean it distils is a data prediction)")


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain-data form of a config (for checkpoints, ``dataset.yaml`` and ``--json``)."""
    return dataclasses.asdict(config)


def load_config_dict(data: dict[str, Any]) -> Config:
    """A config from its plain-data form (as stored in checkpoints), checked like a file."""
    config = Config()
    _build(Config, data, "", config)
    check_config(config)
    return config
