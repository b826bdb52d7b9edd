"""The cross-entropy method (CEM) over per-step (v, w) commands, shared by every goal modality.

One plan step: the first iteration's candidates are the anchor grid (or Gaussian samples around
zero); each iteration integrates them into waypoints, imagines all of them in ONE batched world
model call, scores all of them in ONE batched scorer call, and fits a Gaussian (per step and
per command) to the ``elites`` cheapest, from which the next iteration samples.

Proposals (``plan(proposals=...)``, e.g. a goal-network policy's commands,
:mod:`navwm_cli.planning.proposals`) join the first iteration next to the anchors (with random
initialisation the first Gaussian is drawn around the first proposal) and every later iteration
beside the samples, imagined and scored like any other candidate. The scorer also gets the
first proposal's path (``Imagination.proposal``), which the ``follow`` term keeps the search near.

The plan returned is the cheapest candidate seen. Costs of different iterations are compared
only when they are absolute: a scorer whose costs are relative to their own batch
(``batch_relative``: rank normalisation, a softmax over candidates) gives every batch's best the
same cost, so such a plan is chosen inside the final batch, where ``keep_best`` re-scores the
incumbent beside the new candidates. The winner's frames are copied out of the batch, so a kept
:class:`PlanResult` holds one candidate's frames, never the whole batch's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from navwm_cli.config import PlanningSection
from navwm_cli.motion import (
    PlanningError,
    VelocityLimits,
    anchor_grid,
    integrate_unicycle,
    waypoints_to_actions,
)
from navwm_cli.planning.models import WorldModelLike
from navwm_cli.scoring.base import GoalScorer, Imagination
from navwm_cli.sim.robot import parse_image_size

INITS = ("anchor", "random")
PER_CANDIDATE = ("rgb", "depth", "latents", "poses", "collided")  # model outputs indexed by candidate


@dataclass
class CEMConfig:
    """How one plan step searches."""

    # The search's defaults are the planning section's (navwm_cli/config.py), written there once.
    samples: int = PlanningSection.samples  # N, candidates imagined and scored per iteration
    elites: int | None = None  # the cheapest candidates each iteration refits the Gaussian to; None: min(planning.elites, samples)
    iterations: int = PlanningSection.iterations  # rounds of sample -> imagine -> score -> refit
    init: Literal["anchor", "random"] = PlanningSection.init  # first round: the anchor grid, or Gaussian around zero
    init_std: float = 0.5  # std of the random init, as a fraction of the limits (v: max_v, w: max_w)
    min_std: float = 0.05  # floor on the refitted std, same units, so the search never collapses
    keep_best: bool = True  # the best candidate so far replaces one sample each round: cost never rises
    reverse: bool = False  # allow driving backwards (v < 0); the camera looks forward, so off by default
    seed: int = 0  # seeds the sampling and the world model's noise; same seed, same plan

    def __post_init__(self) -> None:
        if self.elites is None:  # the one rule of the planning section (navwm_cli/config.py)
            self.elites = PlanningSection().elites_for(self.samples)
        self.validate()

    def validate(self) -> None:
        """Raise PlanningError naming the first bad field."""
        if self.samples < 1:
            raise PlanningError(f"cem.samples must be >= 1, got {self.samples}")
        if not 1 <= self.elites <= self.samples:
            raise PlanningError(f"cem.elites must be between 1 and samples ({self.samples}), got {self.elites}")
        if self.iterations < 1:
            raise PlanningError(f"cem.iterations must be >= 1, got {self.iterations}")
        if self.init not in INITS:
            raise PlanningError(f"cem.init must be one of {', '.join(INITS)}, got {self.init!r}")
        if self.init_std <= 0 or self.min_std < 0:
            raise PlanningError(f"cem.init_std must be > 0 and cem.min_std >= 0, got {self.init_std} and {self.min_std}")


@dataclass
class IterationRecord:
    """Everything one CEM iteration imagined and scored (for plots and debugging)."""

    velocities: np.ndarray  # (N, L, 2) candidate commands (v, w)
    waypoints: np.ndarray  # (N, L, 3) their waypoints relative to the current pose
    costs: np.ndarray  # (N,) scorer costs, lower is better


@dataclass
class PlanResult:
    """The outcome of one plan step."""

    velocities: np.ndarray  # (L, 2) the best command sequence
    waypoints: np.ndarray  # (L, 3) its waypoints relative to the current pose
    cost: float  # its cost
    iterations: list[IterationRecord]  # every iteration's candidates, in order
    rgb: np.ndarray  # (L', H, W, 3) uint8 imagined frames of the winner (L' = L, or 1 for a final-frame oracle)
    depth: np.ndarray | None  # (L', H, W) metres, when the model imagines depth
    model_seconds: float = 0.0  # time inside model.imagine, all iterations
    scorer_seconds: float = 0.0  # time inside scorer.score, all iterations
    seconds: float = 0.0  # wall time of the whole plan step
    extras: dict[str, Any] = field(default_factory=dict)  # model-specific outputs of the winner (oracle poses)
    proposal_won: bool | None = None  # the winner is a proposal (None: no proposals were given)

    def shifted(self, k: int) -> np.ndarray:
        """(L, 2) the plan's commands after executing the first ``k``, padded with the last command."""
        tail = self.velocities[k:]
        pad = np.repeat(self.velocities[-1:], min(k, len(self.velocities)), axis=0)
        return np.concatenate([tail, pad])[: len(self.velocities)]

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON summary (no frames)."""
        return {"velocities": self.velocities.round(4).tolist(), "waypoints": self.waypoints.round(4).tolist(),
                "cost": self.cost, "iteration_best_costs": [float(it.costs.min()) for it in self.iterations],
                "seconds": self.seconds, "model_seconds": self.model_seconds, "scorer_seconds": self.scorer_seconds}


class CEM:
    """``CEM(config).plan(model, context, goal_state, scorer, pose)`` -> :class:`PlanResult`."""

    def __init__(self, config: CEMConfig | None = None) -> None:
        self.config = config or CEMConfig()

    def initial_candidates(self, horizon: int, limits: VelocityLimits, rng: np.random.Generator,
                           warm_start: np.ndarray | None, proposals: np.ndarray | None = None) -> np.ndarray:
        """(N, L, 2) first-iteration commands (N + 1 with a warm start, which is the extra one); the P
        ``proposals`` (P, L, 2) come last, and with random initialisation the first is the Gaussian's mean."""
        cfg = self.config
        scale = np.array([limits.max_v, limits.max_w])  # (2,)
        if cfg.init == "anchor":
            candidates = anchor_grid(cfg.samples, horizon, limits)  # (N, L, 2)
            if warm_start is not None:
                candidates = np.concatenate([candidates, warm_start[None]])  # (N + 1, L, 2)
        else:
            mean = warm_start if warm_start is not None else np.zeros((horizon, 2))  # (L, 2)
            mean = proposals[0] if proposals is not None and warm_start is None else mean
            candidates = mean + cfg.init_std * scale * rng.standard_normal((cfg.samples, horizon, 2))
        if proposals is not None:
            candidates = np.concatenate([candidates, proposals])
        return limits.clip(candidates)

    def plan(self, model: WorldModelLike, context: np.ndarray, goal_state: Any, scorer: GoalScorer,
             pose: Any = (0.0, 0.0, 0.0), warm_start: np.ndarray | None = None, seed: int | None = None,
             context_depth: np.ndarray | None = None, proposals: np.ndarray | None = None) -> PlanResult:
        """Search for the command sequence whose imagined future the scorer likes best.

        ``context`` (Tc, H, W, 3) uint8: the last ``model.context_frames`` observations, current last;
        ``pose``: the current pose in the odometry frame (for point goals); ``warm_start`` (L, 2):
        e.g. ``previous.shifted(k)``; ``seed`` overrides the config's; ``context_depth`` (Tc, H, W)
        metres: the observations' depth, passed on to the model (RGB-D world models condition on it,
        and the geometric prior reprojects through it) only when given; ``proposals`` (P, L, 2):
        commands imagined and scored in every iteration beside the samples (module docstring).
        """
        t_start = time.perf_counter()
        cfg = self.config
        seed = cfg.seed if seed is None else int(seed)
        rng = np.random.default_rng(seed)
        L, dt = int(model.horizon), float(model.dt)
        limits = VelocityLimits.of_robot(model.max_v, model.max_w, reverse=cfg.reverse)
        context = self._check_context(model, context)
        if context_depth is not None:
            context_depth = self._check_depth(context, context_depth)
        if warm_start is not None:
            warm_start = np.asarray(warm_start, dtype=np.float64)
            if warm_start.shape != (L, 2):
                raise PlanningError(f"warm_start must be ({L}, 2) commands, got shape {warm_start.shape}")
        if proposals is not None:
            proposals = np.asarray(proposals, dtype=np.float64)
            if proposals.ndim != 3 or proposals.shape[1:] != (L, 2) or not len(proposals):
                raise PlanningError(f"proposals must be (P, {L}, 2) commands, got shape {proposals.shape}")
            proposals = limits.clip(proposals)
        pose = np.asarray(pose, dtype=np.float64).reshape(3)
        floor = cfg.min_std * np.array([limits.max_v, limits.max_w])  # (2,)

        relative = bool(getattr(scorer, "batch_relative", False))
        candidates = self.initial_candidates(L, limits, rng, warm_start, proposals)  # (N [+ 1] [+ P], L, 2)
        records: list[IterationRecord] = []
        best: tuple[float, np.ndarray, np.ndarray, dict[str, Any]] | None = None  # cost, commands, waypoints, frames
        P = 0 if proposals is None else len(proposals)
        proposed_path = integrate_unicycle(proposals[:1], dt)[0] if P else None  # (L, 3) the first proposal's path
        best_proposed = False  # whether ``best`` is a proposal
        model_s = scorer_s = 0.0
        for it in range(cfg.iterations):
            if it > 0:
                elite = records[-1].velocities[np.argsort(records[-1].costs, kind="stable")[: cfg.elites]]  # (E, L, 2)
                mean, std = elite.mean(axis=0), np.maximum(elite.std(axis=0), floor)  # (L, 2) each
                candidates = limits.clip(mean + std * rng.standard_normal((cfg.samples, L, 2)))  # (N, L, 2)
                if cfg.keep_best and best is not None:
                    candidates[-1] = best[1]
                if P:  # the proposals are the last P rows, after the kept best
                    candidates = np.concatenate([candidates, proposals])
            waypoints = integrate_unicycle(candidates, dt)  # (N, L, 3)
            actions = waypoints_to_actions(waypoints)  # (N, L, 4)
            n = len(candidates)
            batch = np.broadcast_to(context[None], (n, *context.shape))  # (N, Tc, H, W, 3)
            extra = {} if context_depth is None else {"context_depth": np.broadcast_to(context_depth[None],
                                                                                       (n, *context_depth.shape))}
            t0 = time.perf_counter()
            out = model.imagine(batch, actions, velocities=candidates, seed=seed * 1009 + it, **extra)
            t1 = time.perf_counter()
            # A model that knows where each candidate really ends up (the oracle stops at walls)
            # reports those waypoints; scorers then judge the reached poses, not the commanded ones.
            imagination = Imagination(rgb=out["rgb"], waypoints=out.get("waypoints", waypoints), pose=pose,
                                      depth=out.get("depth"), latents=out.get("latents"), current=context[-1],
                                      collided=out.get("collided"), proposal=proposed_path)
            costs = self._check_costs(scorer, scorer.score(imagination, goal_state), n)  # (N,)
            model_s, scorer_s = model_s + t1 - t0, scorer_s + time.perf_counter() - t1
            records.append(IterationRecord(candidates.copy(), waypoints, costs))
            i = int(np.argmin(costs))
            if best is None or costs[i] < best[0] or relative:  # relative costs: the latest batch decides
                frames = {key: np.asarray(out[key][i]).copy() for key in PER_CANDIDATE if out.get(key) is not None}
                kept = it > 0 and cfg.keep_best and i == n - P - 1  # the incumbent, re-scored
                best_proposed = i >= n - P or (kept and best_proposed)
                best = (float(costs[i]), candidates[i].copy(), waypoints[i].copy(), frames)
        assert best is not None  # iterations >= 1
        cost, commands, waypoints_best, frames = best
        extras = {k: v for k, v in frames.items() if k not in ("rgb", "depth", "latents")}
        return PlanResult(velocities=commands, waypoints=waypoints_best, cost=cost, iterations=records,
                          rgb=frames["rgb"], depth=frames.get("depth"), model_seconds=model_s,
                          scorer_seconds=scorer_s, seconds=time.perf_counter() - t_start, extras=extras,
                          proposal_won=best_proposed if P else None)

    @staticmethod
    def _check_context(model: WorldModelLike, context: np.ndarray) -> np.ndarray:
        context = np.asarray(context)
        if context.ndim == 3:
            context = context[None]  # a single (H, W, 3) frame
        (h, w), tc = parse_image_size(model.image_size), int(model.context_frames)
        if context.ndim != 4 or context.shape[1:] != (h, w, 3) or context.dtype != np.uint8:
            raise PlanningError(f"context must be (Tc, {h}, {w}, 3) uint8 frames for this model, "
                                f"got {context.shape} {context.dtype}")
        if len(context) < tc:  # too little history yet: repeat the oldest frame
            context = np.concatenate([np.repeat(context[:1], tc - len(context), axis=0), context])
        return context[-tc:]

    @staticmethod
    def _check_depth(context: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(Tc', H, W) depth aligned with the checked context (padded or cut the same way)."""
        depth = np.asarray(depth, dtype=np.float32)
        if depth.ndim == 2:
            depth = depth[None]
        if depth.ndim != 3 or depth.shape[1:] != context.shape[1:3]:
            raise PlanningError(f"context_depth must be (Tc, {context.shape[1]}, {context.shape[2]}) metres to match "
                                f"the frames, got {depth.shape}")
        if len(depth) < len(context):
            depth = np.concatenate([np.repeat(depth[:1], len(context) - len(depth), axis=0), depth])
        return depth[-len(context):]

    @staticmethod
    def _check_costs(scorer: GoalScorer, costs: Any, n: int) -> np.ndarray:
        costs = np.asarray(costs, dtype=np.float64)
        if costs.shape != (n,):
            raise PlanningError(f"scorer {getattr(scorer, 'scorer_id', scorer)!r} returned costs of shape "
                                f"{costs.shape}, expected ({n},)")
        if not np.all(np.isfinite(costs)):
            raise PlanningError(f"scorer {getattr(scorer, 'scorer_id', scorer)!r} returned non-finite costs")
        return costs
