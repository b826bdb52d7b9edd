"""navwm's own plugin: the parts that ship with the package, on the public hooks."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from navwm_cli.hookspecs import hookimpl


def _apartment(name: str, **options: Any) -> Any:
    from navwm_cli.sim.env import make_env  # imported on use: no GL context at plugin load

    return make_env(name, **options)


@hookimpl
def register_envs(register: Callable[[str, Callable[..., Any]], None]) -> None:
    register("apartment", _apartment)


@hookimpl
def register_codecs(register: Callable[[type], None]) -> None:
    from navwm_cli.codecs import CODECS  # diffusers is imported only when an autoencoder loads

    for codec in CODECS:
        register(codec)


@hookimpl
def register_scorers(register: Callable[[type], None]) -> None:
    from navwm_cli.scoring.builtin import SCORERS, TERMS  # classes only: no weights load until one is built

    for scorer in [*SCORERS, *TERMS]:
        register(scorer)
