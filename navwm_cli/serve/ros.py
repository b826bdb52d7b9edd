"""ROS 2 message <-> navwm conversions, without ROS: what ``examples/ros2/`` wraps in a node.

The functions read and write the fields of ``sensor_msgs/Image``, ``nav_msgs/Odometry`` and
``geometry_msgs/Twist`` by name (any object with those attributes: the real messages, or the
stand-ins of the tests), so they are tested here, where ROS 2 cannot be installed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from navwm_cli.errors import NavwmError

RGB_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}


class RosConversionError(NavwmError):
    """A message navwm cannot use (an encoding it does not read, a size that does not add up)."""


def _rows(msg: Any, channels: int, dtype: str) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < w * channels * itemsize or len(data) < h * step:
        raise RosConversionError(f"Image {w}x{h} {msg.encoding}: step {step} and {len(data)} data bytes do not hold it")
    rows = data[: h * step].reshape(h, step)[:, : w * channels * itemsize]
    out = np.ascontiguousarray(rows).view(dtype)
    if bool(getattr(msg, "is_bigendian", 0)) != (np.dtype(dtype).byteorder == ">") and itemsize > 1:
        out = out.byteswap()
    return out.reshape(h, w, channels) if channels > 1 else out.reshape(h, w)


def image_to_rgb(msg: Any) -> np.ndarray:
    """``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8) -> (H, W, 3) uint8 RGB."""
    if msg.encoding not in RGB_ENCODINGS:
        raise RosConversionError(f"Image encoding {msg.encoding!r}: expected one of {', '.join(RGB_ENCODINGS)}")
    channels, bgr = RGB_ENCODINGS[msg.encoding]
    px = _rows(msg, channels, "u1")[..., :3]
    return np.ascontiguousarray(px[..., ::-1] if bgr else px)


def depth_to_metres(msg: Any) -> np.ndarray:
    """``sensor_msgs/Image`` depth (16UC1 millimetres or 32FC1 metres) -> (H, W) float32 metres; 0 where unknown."""
    if msg.encoding in ("16UC1", "mono16"):
        depth = _rows(msg, 1, "<u2").astype(np.float32) / 1000.0
    elif msg.encoding == "32FC1":
        depth = _rows(msg, 1, "<f4").astype(np.float32)
    else:
        raise RosConversionError(f"depth Image encoding {msg.encoding!r}: expected 16UC1 (mm) or 32FC1 (m)")
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)


def yaw_of(q: Any) -> float:
    """Yaw (rad) of a ``geometry_msgs/Quaternion``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry_pose(msg: Any) -> np.ndarray:
    """``nav_msgs/Odometry`` -> (x, y, yaw) of ``pose.pose`` in the odometry frame."""
    p = msg.pose.pose
    return np.array([float(p.position.x), float(p.position.y), yaw_of(p.orientation)])


def relative_pose(start: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``pose`` in the frame of ``start`` (x forward, y left): the pose navwm's goals and memories use."""
    from navwm_cli.planning.mpc import odometry_pose as in_start_frame

    return in_start_frame(start, pose)


def command_to_twist(command: Any, twist: Any) -> Any:
    """(v, w) -> the given ``geometry_msgs/Twist`` (linear.x = v m/s, angular.z = w rad/s; the rest 0)."""
    v, w = (float(c) for c in command)
    if not (math.isfinite(v) and math.isfinite(w)):
        raise RosConversionError(f"command {command!r} is not finite")
    twist.linear.x, twist.linear.y, twist.linear.z = v, 0.0, 0.0
    twist.angular.x, twist.angular.y, twist.angular.z = 0.0, 0.0, w
    return twist
