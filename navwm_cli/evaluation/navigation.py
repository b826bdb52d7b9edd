"""The closed-loop navigation benchmark: every method on the same seeded episodes, resumable.

``run_navigation(cfg, out_dir)`` drives each (episode, method) pair in the embedded simulator
and appends one JSON line per finished episode to ``out_dir/records.jsonl`` (with ``shard=(i, n)``,
``records-<i>of<n>.jsonl``, episodes ``i, i + n, ...``), flushed and fsynced as it ends. A rerun
reads the file first and skips the pairs already there, so a killed run loses at most the episode
in flight; a half-written last line (a kill mid-write) is cut off before appending.
``build_report(out_dir)`` (:mod:`~navwm_cli.evaluation.report`) merges every records file in
``out_dir`` (the merge step of a sharded run) and writes ``report.md`` / ``report.json`` and a
top-down plot per episode. The records files themselves are :mod:`~navwm_cli.evaluation.records`.

Methods (``parse_method``; every model spec resolves in :mod:`navwm_cli.planning.registry`):
``oracle`` (the simulator as the world model: the planner's upper bound; it renders only each
candidate's final frame), ``baseline`` (the task's no-model baseline,
:data:`~navwm_cli.planning.baselines.BASELINES`), a world model given as ``SPEC`` or ``NAME=SPEC``
(``shipped[:NAME]``, a run or exported directory, a checkpoint file), and the controls of :mod:`navwm_cli.world.controls`: ``warp`` (the
geometric world model, no weights), ``copy`` (current RGB and depth for every candidate) and
``blind=PATH`` (that checkpoint imagining every candidate standing still), and ``policy=PATH``
(the goal network of ``navwm policy train`` driving by its own waypoints, no world model and no
search: :mod:`navwm_cli.planning.policy`; image goals only, other tasks are skipped for it, and
its long routes localise in the topological memory by its own distance head). Any world-model
method may end in ``+policy=SPEC`` (``wm+policy=shipped+policy=shipped:gnm-tiny-apartments``): the
goal network's waypoints join the CEM's candidates on image goals, towards the subgoal its own
localisation picks on long routes (:mod:`navwm_cli.planning.proposals`); such a row plans the other
tasks as its world model alone does, and its records count ``proposal_plans``, the plans a
proposal won. A method may end in
``,init=anchor`` or ``,init=random``: that row's CEM starts from that initialisation instead of the
evaluation's (``--init``, or the protocol's anchors), so an ablation's arms run side by side
on the same episodes (``--method wm=shipped --method wm-random=shipped,init=random``); likewise
``,cem=SAMPLESxITERATIONS[:ELITES]`` gives a row its own search (``wm-32x3=shipped,cem=32x3:5``
beside the protocol's 16 x 2), and every record says the ``search`` it planned with. Episodes come from :func:`~navwm_cli.sim.tasks.make_episodes`
(image goals posed along the path by :func:`~navwm_cli.sim.tasks.align_to_path`); image-goal
episodes whose geodesic distance exceeds ``topomap_distance`` navigate through a topological
memory built from an expert traversal of the route (its frames every ``topomap_every`` steps,
the goal image last), as NoMaD and NWM evaluate long image-goal routes.

``tiers`` (a protocol's, :mod:`~navwm_cli.evaluation.protocol`) take the place of the single distance range:
each tier has its own geodesic range, step budget and episode generator
(:mod:`navwm_cli.sim.tiers`), and every record then says its ``tier``, and its ``protocol`` and
``split`` when a protocol set them.
"""

from __future__ import annotations

import json
import os
import time
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.errors import ConfigError, DataError
from navwm_cli.evaluation.gif import gif_frame, goal_for_gif
from navwm_cli.evaluation.records import RECORDS_GLOB, RecordLog, records_path
from navwm_cli.motion import PlanningError
from navwm_cli.planning.cem import CEM, CEMConfig
from navwm_cli.planning.command import DEFAULT_SCORERS
from navwm_cli.planning.defaults import PLANNER, cem_config, parse_search
from navwm_cli.planning.mpc import MPCConfig, episode_goal, run_episode
from navwm_cli.planning.registry import (
    FORMS,
    KINDS,
    PREFIXED,
    PROPOSE,
    WEIGHT_FREE,
    ModelSpec,
    load_model,
    load_policy,
    parse_model,
)
from navwm_cli.scoring.base import ScorerError
from navwm_cli.scoring.spec import ScorerSpec
from navwm_cli.sim.robot import RobotConfig
from navwm_cli.sim.tasks import TASKS, Episode, align_to_path, make_episodes

METHOD_KINDS = ("baseline", *KINDS)  # the registry's model kinds, and the task's no-model baseline
RESERVED = ("baseline", *WEIGHT_FREE, *PREFIXED)  # words a row may not be named with a checkpoint
INITS = ("anchor", "random")  # CEM initialisations (navwm_cli.planning.cem)
ROW_OPTIONS = {"init": "init", "cem": "search"}  # ``,OPTION=VALUE`` after a --method -> the Method field it sets
IMAGE_SCORER = ",image-scorer="  # the last option of a --method: the rest of the text is a scorer spec
SCORER = ",scorer="  # the same, for the row's every task (a scorer of several goal kinds, e.g. critic)


@dataclass(frozen=True)
class Method:
    """One row of the table."""

    name: str
    kind: str  # baseline, or a model kind of navwm_cli.planning.registry: world-model | blind | policy | oracle | warp | copy
    checkpoint: str | None = None
    propose: str | None = None  # SPEC+policy=NET: the goal network whose waypoints join the CEM's candidates
    init: str | None = None  # this row's CEM initialisation (anchor | random); None: the evaluation's
    search: str | None = None  # this row's CEM search, SAMPLESxITERATIONS[:ELITES]; None: the evaluation's
    image_scorer: str | None = None  # this row's image-goal scorer spec; None: the evaluation's
    scorer: str | None = None  # this row's scorer spec for every task (before image_scorer); None: the evaluation's

    def planner_init(self, default: str) -> str:
        """The CEM initialisation this row plans with."""
        return self.init or default

    def planner(self, cem: CEMConfig, default_init: str) -> CEMConfig:
        """The CEM settings this row plans with: the evaluation's ``cem``, with the row's own init and search."""
        cem = replace(cem, init=self.planner_init(default_init))
        if self.search is None:
            return cem
        n, k, e = parse_search(self.search, "cem=")
        return replace(cem, samples=n, iterations=k, elites=PLANNER.elites_for(n, e))

    @property
    def learned(self) -> bool:
        """A checkpoint is loaded (a world model, its blind control, or a goal network)."""
        return self.checkpoint is not None

    @property
    def spec(self) -> ModelSpec:
        """The model spec of this row (:mod:`navwm_cli.planning.registry`)."""
        return ModelSpec(self.kind, self.checkpoint, self.propose)

    def can_do(self, task: str) -> bool:
        """Whether this method drives to ``task``'s goals (a goal-image policy has no other goal)."""
        return self.kind != "policy" or task == "image"


def parse_method(text: str) -> Method:
    """``baseline``, or a model spec (:func:`~navwm_cli.planning.registry.parse_model`: ``oracle``, ``warp``,
    ``copy``, a checkpoint, ``blind=SPEC``, ``policy=SPEC``), optionally named: ``NAME=SPEC`` (also
    ``NAME=blind:SPEC``, ``NAME=oracle`` for a second row of a weight-free method). Unnamed, a row is
    named by its kind, or by the checkpoint's last path part. Any of them may end in ``,init=anchor``
    or ``,init=random`` (the row's own CEM initialisation) and ``,cem=SAMPLESxITERATIONS[:ELITES]``
    (the row's own search, e.g. ``,cem=32x3:5``), in either order, and last ``,image-scorer=SPEC``
    (the row's own image-goal cost; everything after ``=`` is the spec, commas and all) or
    ``,scorer=SPEC`` (the row's cost for every task, e.g. ``,scorer=critic``: a scorer of every goal kind)."""
    text = text.strip()
    for marker, field_name in ((SCORER, "scorer"), (IMAGE_SCORER, "image_scorer")):
        base, sep, scorer = text.partition(marker)
        if not sep:
            continue
        option = marker.strip(",=")
        method = parse_method(base)
        if method.kind in ("baseline", "policy"):
            raise ConfigError(f"--method {text!r}: {method.kind} rows do not plan with a scorer's costs, so take no "
                              f"{option}=")
        try:
            ScorerSpec.parse(scorer)
        except ScorerError as err:
            raise ConfigError(f"--method {text!r}: {option}: {err}") from None
        return replace(method, **{field_name: scorer.strip()})
    for option in ROW_OPTIONS:
        base, sep, value = text.rpartition(f",{option}=")
        if sep and "," not in value:
            method = parse_method(base)
            if method.kind in ("baseline", "policy"):
                raise ConfigError(f"--method {text!r}: {method.kind} rows do not plan with CEM, so take no {option}=")
            if option == "init" and value not in INITS:
                raise ConfigError(f"--method {text!r}: init={value!r}, expected {' or '.join(INITS)}")
            if option == "cem":
                try:
                    n, k, e = parse_search(value, "cem=")
                except PlanningError as err:
                    raise ConfigError(f"--method {text!r}: {err}") from None
                value = f"{n}x{k}" + ("" if e is None else f":{e}")
            return replace(method, **{ROW_OPTIONS[option]: value})
    name, sep, rest = text.partition("=")
    unnamed_proposal = name.endswith(PROPOSE) and PROPOSE not in rest  # SPEC+policy=NET; NAME=SPEC+policy=NET is named
    if not sep or name in PREFIXED or unnamed_proposal:  # blind=SPEC, policy=SPEC and SPEC+policy=NET are specs
        name, rest = "", text
    elif not name or not rest:
        raise ConfigError(f"--method {text!r}: expected baseline, NAME=SPEC or a model spec ({FORMS})")
    if rest == "baseline":
        return Method(name or rest, "baseline")
    spec = parse_model(rest, "--method")
    if name in RESERVED and spec.kind == "world-model":
        raise ConfigError(f"--method {text!r}: {name!r} is reserved; give the checkpoint another NAME=")
    if not name:
        base = rest.partition(PROPOSE)[0]
        name = Path(base.rstrip("/")).name or base if spec.kind == "world-model" else spec.kind
        name = name if spec.propose is None else name + PROPOSE
    return Method(name, spec.kind, spec.checkpoint, spec.propose)


@dataclass(frozen=True)
class TierSettings:
    """One tier of a protocol: its episodes' geodesic range (metres) and step budget."""

    name: str  # easy | hard (navwm_cli.sim.tiers.TIERS)
    min_distance: float
    max_distance: float
    max_steps: int  # control steps per episode (4 = 1 s)


@dataclass
class NavigationEval:
    """What to evaluate; the defaults are the README's."""

    methods: list[Method]
    tasks: list[str] = field(default_factory=lambda: ["image", "point"])
    scenes: list[str] = field(default_factory=lambda: ["apartment-7"])
    episodes: int = 10  # per scene and task
    seed: int = 0  # the episode lists' seed
    init: str = PLANNER.init  # CEM initialisation
    scorers: dict[str, str] = field(default_factory=lambda: {"image": DEFAULT_SCORERS["image"],
                                                             "point": DEFAULT_SCORERS["point"],
                                                             "language": DEFAULT_SCORERS["text"]})
    cem: CEMConfig = field(default_factory=cem_config)
    mpc: MPCConfig = field(default_factory=MPCConfig)  # the planning section's commands per plan and step budget
    min_distance: float = 1.0  # geodesic start-goal distance range, metres
    max_distance: float = 4.0
    topomap_distance: float = 2.5  # image routes longer than this use a topological memory
    topomap_every: int = 4  # traversal frames per map node
    image_size: int | str = RobotConfig.image_size  # frames rendered for the oracle and baselines (world models bring their own)
    wm_steps: int = 1  # shortcut sampling steps of world-model methods
    wm_mean: bool = PLANNER.wm_mean  # world models imagine their posterior mean instead of a sample
    gifs: int = 0  # episodes per method and task recorded as GIFs (real view | imagined best future)
    tiers: list[TierSettings] = field(default_factory=list)  # empty: one range, min/max_distance and mpc.max_steps
    protocol: str | None = None  # the benchmark protocol these settings are (e.g. apartments-v1), recorded per episode
    split: str | None = None  # its validation or test split

    def __post_init__(self) -> None:
        bad = [t for t in self.tasks if t not in TASKS]
        if bad or not self.tasks:
            raise ConfigError(f"--task {','.join(bad) or '(none)'}: expected some of {', '.join(TASKS)}")
        if not self.methods:
            raise ConfigError("give at least one --method (oracle, baseline, or a checkpoint)")
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise ConfigError(f"--method names must be unique, got {names}; use NAME=PATH")
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if self.init not in INITS:
            raise ConfigError(f"--init {self.init!r}: expected {' or '.join(INITS)}")
        self.cem.init = self.init
        self.cem.validate()
        from navwm_cli.sim.tiers import TIERS

        bad = [t.name for t in self.tiers if t.name not in TIERS]
        if bad:
            raise ConfigError(f"--tier {', '.join(bad)}: expected some of {', '.join(TIERS)}")

    def max_steps(self, episode: Episode) -> int:
        """The step budget of ``episode``: its tier's, else ``mpc.max_steps``."""
        return next((t.max_steps for t in self.tiers if t.name == episode.tier), self.mpc.max_steps)


def episode_list(cfg: NavigationEval) -> list[Episode]:
    """Every episode of the evaluation, scene-major then task, then tier, in a fixed order."""
    from navwm_cli.plugins import make_env

    episodes: list[Episode] = []
    for scene in cfg.scenes:
        env = make_env(scene, image_size=cfg.image_size)
        try:
            for task in cfg.tasks:
                for tier in cfg.tiers or [TierSettings("easy", cfg.min_distance, cfg.max_distance, cfg.mpc.max_steps)]:
                    eps = make_episodes(env.spec, task, cfg.episodes, cfg.seed, min_geodesic=tier.min_distance,
                                        max_geodesic=tier.max_distance, tier=tier.name)
                    episodes += align_to_path(env.spec, eps, cfg.seed) if task == "image" else eps
        finally:
            env.close()
    return episodes


# ---------------------------------------------------------------------------------------- running


class _Runner:
    """Builds each method's model and planner per scene, and each task's scorer, once."""

    def __init__(self, cfg: NavigationEval) -> None:
        self.cfg = cfg
        self.world_models: dict[str, Any] = {}
        self.policies: dict[str, Any] = {}
        self.proposers: dict[str, Any] = {}
        self.scorers: dict[tuple[str, str | None], Any] = {}  # (task, spec) -> the scorer, built once

    def world_model(self, method: Method, env: Any = None) -> Any:
        """The method's model through the registry: a checkpoint (or its blind control), loaded once, or the
        warp / copy model for ``env``'s robot, or the oracle of ``env`` (its candidates' final frames)."""
        if not method.learned:
            return load_model(method.spec, env=env, final_frame_only=True)
        if method.name not in self.world_models:
            self.world_models[method.name] = load_model(method.spec, steps=self.cfg.wm_steps, mean=self.cfg.wm_mean,
                                                        option="--method")
        return self.world_models[method.name]

    def preload(self, todo: list[tuple[Episode, Method]]) -> None:
        """Load every checkpoint and build every scorer the pairs ``todo`` will use, once, up front."""
        for method in dict.fromkeys(m for _, m in todo):
            if method.kind == "policy":
                self.policy(method)
            elif method.learned:
                self.world_model(method)
            if method.propose is not None and method.learned:
                self.proposer(method, self.world_model(method), None)
        for task, method in dict.fromkeys((e.task, m) for e, m in todo if m.kind not in ("baseline", "policy")):
            self.scorer(task, method)

    def scorer_spec(self, task: str, method: Method | None = None) -> str | None:
        """The scorer spec ``method`` plans ``task`` with: its own scorer, its own image scorer, else the evaluation's."""
        if method is not None and method.scorer is not None:
            return method.scorer
        if task == "image" and method is not None and method.image_scorer is not None:
            return method.image_scorer
        return self.cfg.scorers.get(task)

    def scorer(self, task: str, method: Method | None = None) -> Any:
        spec = self.scorer_spec(task, method)
        if (task, spec) not in self.scorers:
            from navwm_cli.planning.command import resolve_scorer

            kind = {"image": "image", "point": "point", "language": "text"}[task]
            self.scorers[(task, spec)] = resolve_scorer(spec, kind)
        return self.scorers[(task, spec)]

    def policy(self, method: Method) -> Any:
        """The method's goal network (``policy`` methods), loaded once."""
        if method.name not in self.policies:
            self.policies[method.name] = load_policy(method.spec)
        return self.policies[method.name]

    def proposer(self, method: Method, model: Any, episode: Episode | None, route: Any = None) -> Any:
        """A fresh proposer of a ``+policy=`` method for ``episode`` (its goal network loaded once, fitted to
        ``model``), on the route's frames and poses when the episode is long; None for other methods or
        non-image goals."""
        if method.propose is None:
            return None
        if method.name not in self.proposers:
            from navwm_cli.planning.registry import load_proposer

            self.proposers[method.name] = load_proposer(method.spec, model, option="--method")
        if episode is None or episode.task != "image":
            return None
        proposer = self.proposers[method.name].fresh()
        if route is not None:
            proposer.set_route(route[0], self.cfg.topomap_every, route[1])
        return proposer

    def image_size(self, method: Method) -> int | str:
        if method.kind == "policy":
            return self.policy(method).image_size
        return self.world_model(method).image_size if method.learned else self.cfg.image_size

    def setup(self, method: Method, env: Any, task: str) -> tuple[Any, Any, Any, MPCConfig]:
        """(model, scorer, planner, mpc config) for one method on one task in ``env``."""
        from navwm_cli.planning.baselines import BASELINES

        if method.kind == "baseline":
            r = env.robot
            return None, None, BASELINES[task](r.max_v, r.max_w, r.dt), replace(self.cfg.mpc, stop_on_collision=True)
        if method.kind == "policy":  # its own distance head encodes the goal and localises on long routes
            from navwm_cli.planning.policy import PolicyPlanner
            from navwm_cli.scoring.distance import DistanceScorer

            net, r = self.policy(method), env.robot
            return None, DistanceScorer(network=net), PolicyPlanner(net, r.max_v, r.max_w, r.dt), self.cfg.mpc
        model = self.world_model(method, env)
        return model, self.scorer(task, method), CEM(method.planner(self.cfg.cem, self.cfg.init)), self.cfg.mpc

    def navigator(self, method: Method, env: Any, episode: Episode, scorer: Any, model: Any = None) -> tuple[Any, Any]:
        """A topological memory of the route for long image-goal episodes (else None), and the proposer
        of a ``+policy=`` method on image goals (else None), on the same route."""
        if (method.kind == "baseline" or episode.task != "image"
                or episode.geodesic_distance <= self.cfg.topomap_distance):
            return None, self.proposer(method, model, episode)
        from navwm_cli.planning.topomap import TopoNavigator
        from navwm_cli.sim.expert import rollout_expert

        rng = np.random.default_rng([self.cfg.seed, zlib.crc32(episode.episode_id.encode())])  # hash() is salted per process
        traversal = rollout_expert(env, episode.start_pose, episode.goal_pose[:2], rng)
        frames = [*traversal.rgb, episode_goal(env, episode)]
        poses = np.concatenate([traversal.poses, np.asarray(episode.goal_pose)[None]])
        return (TopoNavigator.for_route(frames, scorer, self.cfg.topomap_every, poses),
                self.proposer(method, model, episode, (frames, poses)))


def run_navigation(cfg: NavigationEval, out_dir: str | Path, shard: tuple[int, int] = (0, 1),
                   progress: Callable[[dict[str, Any], int, int], None] | None = None) -> Path:
    """Run every (episode, method) of this shard not yet in its records file; returns that file.

    ``progress(record, done, total)`` is called after each episode (``record`` is the new line).
    """
    from navwm_cli.plugins import make_env

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    description = _resume_description(out_dir, cfg)
    tmp = out_dir / f".evaluation.json.{os.getpid()}"
    tmp.write_text(json.dumps(description, indent=2) + "\n")
    os.replace(tmp, out_dir / "evaluation.json")
    episodes = episode_list(cfg)[shard[0]::shard[1]]
    log = RecordLog(records_path(out_dir, shard))
    done = log.done()
    pairs = [(e, m) for e in episodes for m in cfg.methods if m.can_do(e.task)]
    todo = [(e, m) for e, m in pairs if (m.name, e.episode_id) not in done]
    total, finished = len(pairs), len(pairs) - len(todo)
    runner = _Runner(cfg)
    runner.preload(todo)  # a missing checkpoint or scorer weight fails now, not after hours of episodes
    envs: dict[tuple[str, int], Any] = {}
    gif_counts: dict[tuple[str, str], int] = {}
    try:
        for episode, method in todo:
            key = (episode.scene, runner.image_size(method))
            if key not in envs:
                envs[key] = make_env(episode.scene, image_size=key[1])
            env = envs[key]
            model, scorer, planner, mpc = runner.setup(method, env, episode.task)
            mpc = replace(mpc, max_steps=cfg.max_steps(episode))
            navigator, proposer = runner.navigator(method, env, episode, scorer, model)
            frames: list[np.ndarray] = []
            won: list[bool] = []  # per plan, whether a proposal won it (``+policy=`` methods)
            want_gif = (method.kind != "baseline"
                        and gif_counts.get((method.name, episode.task), 0) < cfg.gifs)

            def on_plan(plan: Any, frame: np.ndarray, frames: list[np.ndarray] = frames, won: list[bool] = won,
                        goal: Any = goal_for_gif(episode, env) if want_gif else None) -> None:
                if plan.proposal_won is not None:
                    won.append(bool(plan.proposal_won))
                if goal is not None and len(plan.rgb):
                    frames.append(gif_frame(frame, plan.rgb[-1], goal, step=len(frames) + 1, cost=plan.cost))

            t0 = time.perf_counter()
            seed = cfg.seed * 7919 + int(episode.episode_id.rsplit("-", 1)[-1])
            record, trajectory = run_episode(env, episode, model, scorer, planner, mpc, seed=seed,
                                             navigator=navigator, proposer=proposer,
                                             on_plan=on_plan if want_gif or proposer is not None else None)
            line = {"method": method.name, "kind": method.kind, "scene": episode.scene, "seed": episode.seed,
                    **record.to_dict(), "topomap": navigator is not None,
                    "init": method.planner_init(cfg.init), "search": _search_of(planner),
                    "scorer": None if method.kind in ("baseline", "policy") else runner.scorer_spec(episode.task, method),
                    "seconds": time.perf_counter() - t0,
                    "trajectory": np.round(trajectory, 3).tolist(), "goal_pose": episode.goal_pose}
            if proposer is not None:
                line["proposal_plans"] = sum(won)
            if cfg.tiers:
                line["tier"] = episode.tier
            if cfg.protocol:
                line.update(protocol=cfg.protocol, split=cfg.split)
            if want_gif and frames:
                gif_counts[(method.name, episode.task)] = gif_counts.get((method.name, episode.task), 0) + 1
                line["gif"] = str(_write_gif(out_dir / "gifs" / method.name / f"{episode.episode_id}.gif", frames)
                                  .relative_to(out_dir))
            log.append(line)
            finished += 1
            if progress is not None:
                progress(line, finished, total)
    finally:
        for env in envs.values():
            env.close()
    return log.path


def _search_of(planner: Any) -> str | None:
    """``"16x2:4"``: the CEM search a row planned with (None for the baseline and the policy)."""
    c = getattr(planner, "config", None)
    return f"{c.samples}x{c.iterations}:{c.elites}" if isinstance(c, CEMConfig) else None


def _describe(cfg: NavigationEval) -> dict[str, Any]:
    from navwm_cli.checkpoint import named_shipped

    d = asdict(cfg)
    # a row without its own init, search, scorer or proposer is described as before those options existed, so older
    # runs resume; a plain `shipped` is described by the model it names, so that an evaluation begun when it named
    # another model is not extended with this one's episodes
    optional = ("init", "propose", "search", "image_scorer", "scorer")
    d["methods"] = [{k: v for k, v in asdict(m).items() if k not in optional or v is not None} for m in cfg.methods]
    for m in d["methods"]:
        if m["checkpoint"] is not None:
            m["checkpoint"] = named_shipped(m["checkpoint"])
    return d


# Settings that change what an episode's record says: a resumed evaluation must keep them.
OUTCOME_SETTINGS = ("seed", "init", "cem", "mpc", "min_distance", "max_distance", "topomap_distance",
                    "topomap_every", "image_size", "wm_steps", "wm_mean", "protocol", "split")


def _resume_description(out_dir: Path, cfg: NavigationEval) -> dict[str, Any]:
    """``evaluation.json`` for a run into ``out_dir``: this run's settings, merged with an earlier
    run's there. More methods, tasks, scenes or episodes may join existing records; other planner,
    scorer or episode settings may not (their records would sit in one table as if they matched)."""
    current = _describe(cfg)
    path = out_dir / "evaluation.json"
    has_records = any(p.stat().st_size > 0 for p in out_dir.glob(RECORDS_GLOB))
    if not (path.exists() and has_records):
        return current
    try:
        previous = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"{path}: unreadable ({e}); it describes the records beside it, restore it or use "
                        "another --out") from None
    diff = [f"{k} ({previous[k]} there, {current[k]} now)" for k in OUTCOME_SETTINGS
            if k in previous and previous[k] != current[k]]
    old_scorers = previous.get("scorers", {})
    diff += [f"the {t} scorer ({old_scorers[t]!r} there, {cfg.scorers[t]!r} now)" for t in cfg.tasks
             if t in old_scorers and old_scorers[t] != cfg.scorers.get(t)]
    old_tiers = {t["name"]: t for t in previous.get("tiers", [])}
    diff += [f"--tier {t['name']} ({old_tiers[t['name']]} there, {t} now)" for t in current["tiers"]
             if t["name"] in old_tiers and old_tiers[t["name"]] != t]
    old_methods = {m["name"]: m for m in previous.get("methods", [])}
    diff += [f"--method {m['name']} ({old_methods[m['name']]} there, {m} now)" for m in current["methods"]
             if m["name"] in old_methods and old_methods[m["name"]] != m]
    if diff:
        raise ConfigError(f"--out {out_dir} holds episodes evaluated with other settings: {'; '.join(diff)}. "
                          "Use the same settings to resume or extend it, or another --out")
    merged = dict(current)
    merged["methods"] = [*old_methods.values(), *(m for m in current["methods"] if m["name"] not in old_methods)]
    merged["tasks"] = list(dict.fromkeys([*previous.get("tasks", []), *cfg.tasks]))
    merged["scenes"] = list(dict.fromkeys([*previous.get("scenes", []), *cfg.scenes]))
    merged["tiers"] = [*old_tiers.values(), *(t for t in current["tiers"] if t["name"] not in old_tiers)]
    merged["episodes"] = max(int(previous.get("episodes", 0)), cfg.episodes)
    merged["scorers"] = {**old_scorers, **{t: cfg.scorers[t] for t in cfg.tasks if t in cfg.scorers}}
    return merged


def _write_gif(path: Path, frames: list[np.ndarray], ms: int = 400) -> Path:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=ms, loop=0)
    return path


__all__ = ["METHOD_KINDS", "Method", "NavigationEval", "TierSettings", "episode_list", "parse_method", "run_navigation"]
