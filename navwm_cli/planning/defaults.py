"""The planner's default settings, in one place: the setting measured in closed loop.

``navwm plan``, ``navwm evaluate navigation`` and ``navwm serve`` default to :data:`PLANNER`, and the
benchmark protocol ``apartments-v1`` (:mod:`navwm_cli.evaluation.protocol`) is built from it. The
values are those of docs/results.md, "A search that fits 1.5 s: CEM 16 x 2 (2026-12-17)": CEM 16 x 2
with 4 elites, 4 commands driven per plan step, world models planning on their posterior means; on
5 unseen apartments the shipped model reached image-goal success 0.50 and point-goal 1.00 there, at
1.03-1.24 s per plan step on 2 CPU cores. (32 x 3 with 5 elites reached 0.67 on image goals at
3.4-3.6 s per step: ``--samples 32 --iterations 3 --elites 5``.) A protocol is versioned, so a test
pins ``apartments-v1``'s values: changing these defaults means a new protocol version too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from navwm_cli.planning.cem import CEMConfig


@dataclass(frozen=True)
class PlannerDefaults:
    """What a plan step searches when nothing is said."""

    samples: int = 16  # CEM candidates per iteration
    iterations: int = 2  # CEM iterations per plan step
    elites: int = 4  # CEM elites; with fewer samples, every sample is one (min(elites, samples))
    execute_steps: int = 4  # commands driven per plan step before re-planning
    wm_mean: bool = True  # world models imagine their posterior mean (one pass), not a sample

    def elites_for(self, samples: int, elites: int | None = None) -> int:
        """``elites`` when given, else the default capped at ``samples``."""
        return min(self.elites, samples) if elites is None else elites

    def cem(self, samples: int | None = None, iterations: int | None = None, elites: int | None = None,
            **kw: Any) -> CEMConfig:
        """A :class:`CEMConfig` of these defaults, with whatever is given in place of them."""
        samples = self.samples if samples is None else samples
        return CEMConfig(samples=samples, iterations=self.iterations if iterations is None else iterations,
                         elites=self.elites_for(samples, elites), **kw)


PLANNER = PlannerDefaults()

__all__ = ["PLANNER", "PlannerDefaults"]
