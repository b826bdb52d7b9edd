"""The robot's action space: per-step (v, w) commands and the waypoints they drive to.

Neutral (imported by planning, by the critic's data and by training's distillation on the
planner's kind of candidates).

A candidate is a sequence of L commands (v, w) held for ``dt`` seconds each. Exact unicycle
integration (constant v and w over a step traces a circular arc) turns it into L waypoints
(x, y, yaw) relative to the current pose (x forward, y left, yaw counter-clockwise), and those
into the world model's conditioning, (x, y, cos yaw, sin yaw) per future frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navwm_cli.errors import DataError, NavwmError


class PlanningError(NavwmError):
    """The planner, its models or its inputs were set up inconsistently."""


@dataclass(frozen=True)
class VelocityLimits:
    """The box the planner's (v, w) commands are clipped to."""

    min_v: float  # m/s; 0 forbids driving backwards
    max_v: float  # m/s
    max_w: float  # rad/s, either way

    def __post_init__(self) -> None:
        if not (self.min_v <= self.max_v and self.max_w >= 0):
            raise PlanningError(f"velocity limits need min_v <= max_v and max_w >= 0, "
                                f"got min_v={self.min_v}, max_v={self.max_v}, max_w={self.max_w}")

    @classmethod
    def of_robot(cls, max_v: float, max_w: float, reverse: bool = False) -> VelocityLimits:
        """The robot's limits; forward-only unless ``reverse``."""
        return cls(-max_v if reverse else 0.0, max_v, max_w)

    @property
    def low(self) -> np.ndarray:
        return np.array([self.min_v, -self.max_w])  # (2,)

    @property
    def high(self) -> np.ndarray:
        return np.array([self.max_v, self.max_w])  # (2,)

    def clip(self, velocities: np.ndarray) -> np.ndarray:
        """(..., 2) commands clipped into the box."""
        return np.clip(velocities, self.low, self.high)


def integrate_unicycle(velocities: np.ndarray, dt: float) -> np.ndarray:
    """(N, L, 2) commands (v, w) -> (N, L, 3) waypoints (x, y, yaw) relative to the start pose.

    Each command is held for ``dt`` seconds; the arc is integrated exactly (a straight segment
    when w is 0). Yaw is not wrapped, so a full turn reads as 2 pi.
    """
    velocities = np.asarray(velocities, dtype=np.float64)
    if velocities.ndim != 3 or velocities.shape[-1] != 2:
        raise PlanningError(f"velocities must be (N, L, 2) pairs (v, w), got shape {velocities.shape}")
    if not dt > 0:
        raise PlanningError(f"dt must be > 0 seconds, got {dt}")
    v, w = velocities[..., 0], velocities[..., 1]  # (N, L) each
    yaw_after = np.cumsum(w * dt, axis=1)  # (N, L) heading at the end of each step
    yaw_before = yaw_after - w * dt  # (N, L) heading at the start of each step
    straight = np.abs(w) < 1e-9  # (N, L)
    safe_w = np.where(straight, 1.0, w)  # avoids 0 / 0; those entries are replaced below
    radius = v / safe_w  # (N, L) turning radius of each arc
    dx = np.where(straight, v * dt * np.cos(yaw_before), radius * (np.sin(yaw_after) - np.sin(yaw_before)))
    dy = np.where(straight, v * dt * np.sin(yaw_before), -radius * (np.cos(yaw_after) - np.cos(yaw_before)))
    xy = np.stack([np.cumsum(dx, axis=1), np.cumsum(dy, axis=1)], axis=-1)  # (N, L, 2)
    return np.concatenate([xy, yaw_after[..., None]], axis=-1)  # (N, L, 3)


def waypoints_to_actions(waypoints: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N, L, 3) waypoints -> (N, L, 4) world-model actions (x / scale, y / scale, cos yaw, sin yaw)."""
    waypoints = np.asarray(waypoints, dtype=np.float64)
    if waypoints.ndim != 3 or waypoints.shape[-1] != 3:
        raise PlanningError(f"waypoints must be (N, L, 3) poses (x, y, yaw), got shape {waypoints.shape}")
    yaw = waypoints[..., 2:]  # (N, L, 1)
    return np.concatenate([waypoints[..., :2] / scale, np.cos(yaw), np.sin(yaw)], axis=-1).astype(np.float32)


def anchor_grid(n: int, horizon: int, limits: VelocityLimits) -> np.ndarray:
    """``n`` constant-command candidates (n, L, 2): a grid of forward speeds x turn rates.

    As in the paper: ``n_v`` forward speeds evenly spaced up to ``max_v`` times an odd number
    ``n_w`` of turn rates from ``-max_w`` to ``+max_w`` (so straight ahead is included and
    left and right turns are symmetric). Slots left over are turns in place (v = 0) with rates
    spread over both signs.
    """
    if n < 3:
        raise PlanningError(f"anchor initialisation needs at least 3 samples (left, straight, right), got {n}")
    if limits.max_v <= 0:
        raise PlanningError(f"anchor initialisation needs forward motion, but max_v is {limits.max_v}")
    n_v = max(1, int(round(np.sqrt(n / 2))))
    n_w = n // n_v
    n_w -= 1 - n_w % 2  # odd, so w = 0 is on the grid
    if n_w < 3:  # too few samples for several speeds: one speed, all turn rates
        n_v, n_w = 1, n if n % 2 else n - 1
    speeds = limits.max_v * np.arange(1, n_v + 1) / n_v  # (n_v,)
    rates = np.linspace(-limits.max_w, limits.max_w, n_w)  # (n_w,)
    grid = np.stack(np.meshgrid(speeds, rates, indexing="ij"), axis=-1).reshape(-1, 2)  # (n_v n_w, 2)
    rest = n - len(grid)
    if rest > 0:
        spin = np.linspace(-limits.max_w, limits.max_w, rest) if rest > 1 else np.array([limits.max_w])
        grid = np.concatenate([grid, np.stack([np.zeros(rest), spin], axis=1)])  # (n, 2)
    return np.repeat(grid[:, None, :], horizon, axis=1)  # (n, L, 2)


def sample_candidates(n: int, horizon: int, limits: VelocityLimits, rng: np.random.Generator,
                      anchors: int, proposals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(n, L, 2) commands and (n,) their origin (0 anchor, 1 perturbed anchor, 2 random, 3 proposal):
    the anchor grid of ``anchors``, the proposals last, and between them, half perturbed anchors (a
    refitted Gaussian's draws) and half random Gaussian sequences (random initialisation)."""
    grid = anchor_grid(anchors, horizon, limits)  # (A, L, 2)
    P = 0 if proposals is None else len(proposals)
    rest = n - len(grid) - P
    if rest < 0:
        raise DataError(f"critic.candidates={n} is fewer than the {len(grid)} anchors and {P} proposals")
    scale = np.array([limits.max_v, limits.max_w])  # (2,)
    k_perturbed = (rest + 1) // 2
    base = grid[rng.integers(len(grid), size=k_perturbed)]  # (K, L, 2)
    std = rng.uniform(0.05, 0.35, size=(k_perturbed, 1, 1)) * scale  # (K, 1, 2)
    perturbed = base + std * rng.standard_normal(base.shape)
    random = 0.5 * scale * rng.standard_normal((rest - k_perturbed, horizon, 2))  # the CEM's random init
    parts = [grid, perturbed, random] + ([proposals] if P else [])
    origin = np.concatenate([np.full(len(grid), 0), np.full(k_perturbed, 1), np.full(rest - k_perturbed, 2),
                             np.full(P, 3)])
    return limits.clip(np.concatenate(parts)), origin
