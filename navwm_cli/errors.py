"""Typed library errors.

Library code raises these; the CLI turns each into one red line and exit code 1.
The message must name the bad input and say what was wrong with it.
"""


class NavwmError(Exception):
    """Base class of every error that is the user's to fix."""


class ConfigError(NavwmError):
    """A configuration file or ``--set`` override is invalid."""


class PluginError(NavwmError):
    """A plugin failed to load, or two plugins registered the same id."""


class DataError(NavwmError):
    """A dataset, trajectory or file on disk is malformed."""


class OutputError(NavwmError):
    """An output could not be written (a full disk, a read-only mount); what was written before is intact."""


class UnsafePickleError(DataError):
    """A pickle tried to load something other than plain data."""


class SimError(NavwmError):
    """The simulator cannot start or was given an impossible request."""


class RenderBackendError(SimError):
    """No offscreen OpenGL backend (EGL or OSMesa) could be started."""
