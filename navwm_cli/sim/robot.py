"""The robot: a disk with a forward camera, driven by unicycle (v, w) commands.

This is also the ``robot`` section of navwm's configuration (``navwm_cli.config``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from navwm_cli.errors import ConfigError


@dataclass
class RobotConfig:
    """The robot body, its camera and its motion limits."""

    radius: float = 0.18  # metres; the robot is a disk of this radius
    camera_height: float = 0.5  # metres above the floor
    fov_deg: float = 90.0  # horizontal field of view, degrees
    image_size: int = 64  # square images, pixels per side
    fps: float = 4.0  # frames (and control steps) per second; dt = 1 / fps
    max_v: float = 0.5  # metres per second, forward and backward
    max_w: float = 1.0  # radians per second, either way

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range field."""
        checks = [
            (self.radius > 0, "radius", "must be > 0 metres"),
            (self.camera_height > 0, "camera_height", "must be > 0 metres"),
            (0 < self.fov_deg < 180, "fov_deg", "must lie strictly between 0 and 180 degrees"),
            (8 <= int(self.image_size) <= 2048, "image_size", "must be between 8 and 2048 pixels"),
            (self.fps > 0, "fps", "must be > 0"),
            (self.max_v >= 0, "max_v", "must be >= 0"),
            (self.max_w >= 0, "max_w", "must be >= 0"),
        ]
        for ok, name, what in checks:
            if not ok:
                raise ConfigError(f"robot.{name}: got {getattr(self, name)!r}, {what}")

    @property
    def dt(self) -> float:
        """Seconds per control step."""
        return 1.0 / self.fps

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view giving ``fov_deg`` horizontally (images are square)."""
        aspect = 1.0  # height / width
        return math.degrees(2 * math.atan(math.tan(math.radians(self.fov_deg) / 2) * aspect))
