"""Hook specifications: the one file a plugin author must read.

A plugin is a module (or object) with functions marked ``@navwm_cli.hookimpl``
whose names match the hooks below, published under the ``navwm`` entry-point
group. Each ``register_*`` hook receives a ``register`` callback; call it with
a *class* (never an instance) so that nothing heavy loads until it is chosen.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("navwm")
hookimpl = pluggy.HookimplMarker("navwm")


@hookspec
def register_scorers(register: Callable[[type], None]) -> None:
    """Register goal-scorer classes (each with ``scorer_id`` and ``goal_kind``)."""


@hookspec
def register_envs(register: Callable[[str, Callable[..., Any]], None]) -> None:
    """Register environment factories by scene-family prefix (``"apartment"`` -> ``apartment-<seed>``)."""


@hookspec
def register_codecs(register: Callable[[type], None]) -> None:
    """Register image-latent codec classes (each with ``codec_id``)."""


@hookspec
def register_commands(cli: Any) -> None:
    """Add commands to the ``navwm`` Typer app passed as ``cli``."""
