"""The planner's default settings: a view of the configuration's ``planning`` section.

The numbers live in one place, :class:`navwm_cli.config.PlanningSection` (where docs/results.md's
measurements behind each are cited). :data:`PLANNER` is that section with nothing changed, for the
code that needs the defaults without a configuration (the benchmark protocol ``apartments-v1``,
:mod:`navwm_cli.evaluation.protocol`, is built from it, and a test pins its values); a command
that loads a configuration reads ``config.planning`` instead, and :func:`cem_config` turns either
into a :class:`~navwm_cli.planning.cem.CEMConfig`.
"""

from __future__ import annotations

from typing import Any, Final

from navwm_cli.config import PlanningSection
from navwm_cli.motion import PlanningError
from navwm_cli.planning.cem import CEMConfig

PLANNER: Final = PlanningSection()


def parse_search(text: str, what: str = "--cem") -> tuple[int, int, int | None]:
    """``"16x2:4"`` -> (samples 16, iterations 2, elites 4); ``"32x3"`` -> (32, 3, None): elites then
    follow the planning section's rule (``min(elites, samples)``). ``what`` names the input in the error."""
    head, colon, elites = str(text).strip().partition(":")
    samples, _, iterations = head.partition("x")
    try:
        n, k, e = int(samples), int(iterations), int(elites) if colon else None
    except ValueError:
        n = k = 0
        e = None
    if n < 1 or k < 1 or (e is not None and not 1 <= e <= n):
        raise PlanningError(f"{what} {text!r}: expected SAMPLESxITERATIONS[:ELITES] with 1 <= ELITES <= SAMPLES, "
                            "e.g. 32x3 or 16x2:4")
    return n, k, e


def cem_config(planning: PlanningSection = PLANNER, samples: int | None = None, iterations: int | None = None,
               elites: int | None = None, **kw: Any) -> CEMConfig:
    """The :class:`CEMConfig` of ``planning``, with whatever is given in place of its values.

    ``elites`` defaults to ``min(planning.elites, samples)``; ``init`` to ``planning.init``.
    """
    samples = planning.samples if samples is None else samples
    kw.setdefault("init", planning.init)
    return CEMConfig(samples=samples, iterations=planning.iterations if iterations is None else iterations,
                     elites=planning.elites_for(samples, elites), **kw)


__all__ = ["PLANNER", "PlanningSection", "cem_config", "parse_search"]
