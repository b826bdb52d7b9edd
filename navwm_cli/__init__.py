"""navwm: navigation with a one-step video world model."""

from navwm_cli.hookspecs import hookimpl

__version__ = "0.1.0"

__all__ = ["__version__", "hookimpl"]
