"""Training objectives for the world model: the shortcut objective and plain flow matching."""

from navwm_cli.objectives.shortcut import (
    FlowMatchingObjective,
    ObjectiveError,
    ShortcutConfig,
    ShortcutObjective,
    check_steps,
    sample,
    to_data,
    to_velocity,
)

OBJECTIVES = {"shortcut": ShortcutObjective, "flow": FlowMatchingObjective}  # keyed by objective.name

__all__ = [
    "OBJECTIVES",
    "FlowMatchingObjective",
    "ObjectiveError",
    "ShortcutConfig",
    "ShortcutObjective",
    "check_steps",
    "sample",
    "to_data",
    "to_velocity",
]
