"""The ``GoalScorer`` contract: how a goal modality plugs into the planner.

A scorer is a class with

- ``scorer_id`` (str): the id users pick it by (``--scorer lpips``);
- ``goal_kind``: ``"image"`` (a goal frame, (H, W, 3) uint8), ``"text"`` (an instruction, str)
  or ``"point"`` (a goal position (2,) in metres in the *odometry frame*: the robot's pose at the
  start of the episode, x forward, y left);
- ``goal_kinds`` (optional, a tuple): every kind a scorer that serves several scores (the ``critic``
  scorer takes image, text and point goals). The registry accepts it for any of them and binds
  the instance it builds to the kind asked for (:func:`bind_goal_kind` sets its ``goal_kind``);
- ``__init__(**options)``: options from the config / command line; heavy weights load here or
  lazily, from local paths only. A scorer may declare them as a nested ``Options`` dataclass
  (:mod:`navwm_cli.scoring.options`: typed, validated, with help that ``navwm plugins`` prints);
  the command line's ``ID:key=value`` is then parsed into that type. A scorer without one gets
  its options as keyword arguments, the values read as JSON (numbers, true/false) or strings;
- ``encode_goal(goal) -> goal_state``: run once per goal (embed the goal image or sentence);
- ``score(imagination, goal_state) -> costs``: (N,) float costs, lower is better, one per candidate.

A scorer that keeps per-episode state (the ``point`` scorer's map of what the robot has seen)
also overrides ``reset()``, called at the start of every episode, and ``observe(rgb, depth, pose,
robot)``, called with the robot's real camera frame before every plan step (rgb (H, W, 3) uint8,
depth (H, W) metres or None, pose (3,) in the odometry frame, robot the ``RobotConfig`` with the
camera's height and field of view), and optionally ``feel(points)``, called before ``observe``
with (K, 2) odometry points of an obstacle that stopped the robot since the last plan (it ended
short of where that plan's executed commands would have taken it: an obstacle beside it, outside
the camera's view). All three do nothing by default.

The planner calls ``score`` once per CEM iteration with all N candidates. A scorer must give each
candidate the same cost whether it is scored alone or in a batch (the contract test checks that
chunked scoring equals unchunked), except scorers whose cost is defined relative to the batch
(the paper's softmax-over-candidates cost), which set ``batch_relative = True``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from navwm_cli.errors import NavwmError

log = logging.getLogger(__name__)
_WARNED: set[str] = set()


def warn_once(key: str, message: str) -> None:
    """Log ``message`` as a warning the first time this process sees ``key``: a scorer term that reads no
    depth says so once (``navwm plan``, ``serve`` and every evaluation log it), not at every plan step."""
    if key not in _WARNED:
        _WARNED.add(key)
        log.warning(message)

if TYPE_CHECKING:
    from navwm_cli.scoring.options import ScorerOptions

GOAL_KINDS = ("image", "text", "point")


class ScorerError(NavwmError):
    """A scorer was misconfigured, given the wrong kind of goal, or is missing its weights."""


@dataclass
class Imagination:
    """What the world model imagined for N candidate action sequences of horizon L."""

    rgb: np.ndarray  # (N, L, H, W, 3) uint8 imagined frames
    waypoints: np.ndarray  # (N, L, 3) x, y, yaw of each future pose relative to the current pose
    pose: np.ndarray  # (3,) the current pose in the odometry frame (x, y, yaw)
    depth: np.ndarray | None = None  # (N, L, H, W) metres, when the world model imagines depth
    latents: Any = None  # (N, C, L, h, w) torch latents, when a world model produced them
    current: np.ndarray | None = None  # (H, W, 3) uint8: the observed current frame
    collided: np.ndarray | None = None  # (N, L) bool: steps at which a candidate touched an obstacle, when the
    # model knows (the oracle drives the simulator; a learned world model reports nothing here)
    proposal: np.ndarray | None = None  # (L, 3) x, y, yaw of the goal network's proposed path relative to the
    # current pose, when a proposal joined the search (``CEM.plan(proposals=...)``; the first one)

    def __len__(self) -> int:
        return len(self.rgb)

    def take(self, index: slice | np.ndarray) -> Imagination:
        """The sub-batch ``index`` of the candidates."""
        return Imagination(
            self.rgb[index], self.waypoints[index], self.pose,
            None if self.depth is None else self.depth[index],
            None if self.latents is None else self.latents[index], self.current,
            None if self.collided is None else self.collided[index], self.proposal,
        )

    def path_odom(self) -> np.ndarray:
        """(N, L + 1, 2): the current position, then each candidate's waypoints, in the odometry frame."""
        x, y, yaw = self.pose
        c, s = np.cos(yaw), np.sin(yaw)
        local = self.waypoints[..., :2]  # (N, L, 2) in the current robot frame
        odom = np.stack([x + c * local[..., 0] - s * local[..., 1], y + s * local[..., 0] + c * local[..., 1]], -1)
        here = np.broadcast_to(np.array([x, y], dtype=odom.dtype), (len(odom), 1, 2))
        return np.concatenate([here, odom], axis=1)

    def endpoints_odom(self) -> np.ndarray:
        """(N, 2) final positions of the candidates in the odometry frame."""
        return self.path_odom()[:, -1]


class GoalScorer:
    """Base class; subclasses set ``scorer_id`` and ``goal_kind`` and implement the two methods."""

    scorer_id: ClassVar[str]
    goal_kind: ClassVar[str]
    batch_relative: ClassVar[bool] = False
    Options: ClassVar[type[ScorerOptions] | None] = None  # typed options (module docstring), or none declared

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        sid = cls.__dict__.get("scorer_id")
        if cls.Options is not None and "Options" not in cls.__dict__ and isinstance(sid, str):
            # a scorer that inherits its Options gets a subclass of its own, so that its errors name it
            from dataclasses import dataclass

            cls.Options = dataclass(frozen=True)(type("Options", (cls.Options,), {
                "__qualname__": f"{cls.__qualname__}.Options", "__module__": cls.__module__}))
        if "Options" in cls.__dict__ and cls.Options is not None and isinstance(getattr(cls, "scorer_id", None), str):
            # errors from the options name their owner
            cls.Options.owner = f"{'term' if cls.goal_kind == 'any' else 'scorer'} {cls.scorer_id!r}"

    def __init__(self, **options: Any) -> None:
        if options:
            raise ScorerError(f"scorer {self.scorer_id!r}: unknown option(s) {sorted(options)}")

    @classmethod
    def make_options(cls, options: ScorerOptions | None, values: dict[str, Any]) -> ScorerOptions:
        """The scorer's ``Options`` from an instance, keyword values, or both (values override)."""
        assert cls.Options is not None, f"{cls.__name__} declares no Options"
        if options is None:
            return cls.Options.make(**values)
        if not isinstance(options, cls.Options):
            raise ScorerError(f"scorer {cls.scorer_id!r}: options must be {cls.__name__}.Options, "
                              f"got {type(options).__name__}")
        return cls.Options.make(**{**options.values(), **values}) if values else options

    def encode_goal(self, goal: Any) -> Any:
        raise NotImplementedError

    def reset(self) -> None:
        """A new episode starts: forget per-episode state (nothing by default)."""

    def observe(self, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
        """The robot's real frame before a plan step (nothing by default; see the module docstring)."""

    def feel(self, points: np.ndarray) -> None:
        """(K, 2) odometry points of an obstacle that stopped the robot since the last plan, called
        before ``observe`` (nothing by default; :func:`navwm_cli.scoring.memory.felt_obstacles`)."""

    def score(self, imagination: Imagination, goal_state: Any) -> np.ndarray:
        raise NotImplementedError

    def check_goal(self, goal: Any) -> None:
        """Raise ScorerError unless ``goal`` is of this scorer's ``goal_kind``."""
        ok = {
            "image": isinstance(goal, np.ndarray) and goal.ndim == 3 and goal.shape[-1] == 3,
            "text": isinstance(goal, str) and bool(goal.strip()),
            "point": isinstance(goal, np.ndarray | list | tuple) and np.asarray(goal).shape == (2,),
        }[self.goal_kind]
        if not ok:
            raise ScorerError(f"scorer {self.scorer_id!r} wants a {self.goal_kind} goal, got {type(goal).__name__}"
                              f"{getattr(goal, 'shape', '')}")


def kinds_of(scorer: Any) -> tuple[str, ...]:
    """The goal kinds a scorer class or instance scores: its ``goal_kinds``, else its one ``goal_kind``."""
    return tuple(getattr(scorer, "goal_kinds", None) or (getattr(scorer, "goal_kind", None),))


def bind_goal_kind(scorer: Any, kind: str) -> Any:
    """``scorer`` bound to goals of ``kind``: itself, or for a scorer of several kinds (``goal_kinds``)
    a shallow copy whose ``goal_kind`` is ``kind`` (sharing its networks)."""
    if len(kinds_of(scorer)) < 2 or getattr(scorer, "goal_kind", None) == kind:
        return scorer
    if kind not in kinds_of(scorer):
        raise ScorerError(f"scorer {getattr(scorer, 'scorer_id', scorer)!r} scores {', '.join(kinds_of(scorer))} "
                          f"goals, not {kind}")
    import copy

    bound = copy.copy(scorer)
    bound.goal_kind = kind
    return bound


def reset_scorer(scorer: Any) -> None:
    """Call ``scorer.reset()`` where it has one: plugin scorers need not subclass :class:`GoalScorer`,
    and the per-episode hooks are optional for them."""
    hook = getattr(scorer, "reset", None)
    if hook is not None:
        hook()


def observe_scorer(scorer: Any, rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, robot: Any) -> None:
    """Call ``scorer.observe(...)`` where it has one (optional, as :func:`reset_scorer`)."""
    hook = getattr(scorer, "observe", None)
    if hook is not None:
        hook(rgb, depth, pose, robot)


def feel_scorer(scorer: Any, points: np.ndarray) -> None:
    """Call ``scorer.feel(points)`` where it has one: (K, 2) odometry points of an obstacle that
    stopped the robot since the last plan (optional, as :func:`reset_scorer`)."""
    hook = getattr(scorer, "feel", None)
    if hook is not None and len(points):
        hook(points)


def episode_copy(scorer: Any) -> Any:
    """A copy of ``scorer`` with episode memories of its own that shares its networks.

    A server plans for many robots with one scorer prototype: each robot's session needs its own
    ``reset`` / ``observe`` state, but a deep copy would also copy every weight (a SigLIP is
    hundreds of MB). Every ``torch.nn.Module`` and tensor reachable from the scorer is shared
    (networks are read-only at planning time); everything else is copied.
    """
    import copy

    shared: dict[int, Any] = {}
    _collect_networks(scorer, shared, set())
    return copy.deepcopy(scorer, memo=shared)


def _collect_networks(obj: Any, shared: dict[int, Any], seen: set[int]) -> None:
    import sys

    torch = sys.modules.get("torch")  # no torch imported: no networks to share
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if torch is not None and isinstance(obj, torch.nn.Module | torch.Tensor):
        shared[id(obj)] = obj
        return
    if isinstance(obj, dict):
        children: Any = obj.values()
    elif isinstance(obj, list | tuple | set | frozenset):
        children = obj
    elif hasattr(obj, "__dict__") and not isinstance(obj, type):
        children = vars(obj).values()
    else:
        return
    for child in children:
        _collect_networks(child, shared, seen)
