"""The ROS 2 conversions of navwm_cli/serve/ros.py on stand-in messages with the real fields."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from navwm_cli.serve.ros import (
    RosConversionError,
    command_to_twist,
    depth_to_metres,
    image_to_rgb,
    odometry_pose,
    relative_pose,
)


def image(array: np.ndarray, encoding: str, pad: int = 0, bigendian: bool = False) -> NS:
    h, w = array.shape[:2]
    row = array.reshape(h, -1).view(np.uint8) if array.dtype != np.uint8 else array.reshape(h, -1)
    data = np.concatenate([row, np.zeros((h, pad), np.uint8)], axis=1)
    return NS(height=h, width=w, encoding=encoding, step=data.shape[1], is_bigendian=int(bigendian), data=data.tobytes())


def test_colour_encodings_and_row_padding():
    rgb = np.random.default_rng(0).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(image_to_rgb(image(rgb, "rgb8", pad=3)), rgb)
    np.testing.assert_array_equal(image_to_rgb(image(rgb[..., ::-1].copy(), "bgr8")), rgb)
    rgba = np.concatenate([rgb, np.full((4, 5, 1), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(image_to_rgb(image(rgba, "rgba8", pad=1)), rgb)
    with pytest.raises(RosConversionError, match="'yuv422'"):
        image_to_rgb(image(rgb, "yuv422"))
    short = image(rgb, "rgb8")
    short.data = short.data[:-10]
    with pytest.raises(RosConversionError, match="do not hold it"):
        image_to_rgb(short)


def test_depth_units_and_unknown_pixels():
    mm = np.array([[1000, 2500], [0, 65535]], dtype="<u2")
    np.testing.assert_allclose(depth_to_metres(image(mm, "16UC1", pad=2)), [[1.0, 2.5], [0.0, 65.535]])
    m = np.array([[1.5, np.nan], [np.inf, -1.0]], dtype="<f4")
    np.testing.assert_allclose(depth_to_metres(image(m, "32FC1")), [[1.5, 0.0], [0.0, 0.0]])
    big = image(np.array([[1000]], dtype=">u2"), "16UC1", bigendian=True)
    np.testing.assert_allclose(depth_to_metres(big), [[1.0]])
    with pytest.raises(RosConversionError, match="16UC1"):
        depth_to_metres(image(np.zeros((2, 2, 3), np.uint8), "rgb8"))


def test_odometry_to_the_start_frame_and_twist():
    def odom(x, y, yaw):
        q = NS(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        return NS(pose=NS(pose=NS(position=NS(x=x, y=y, z=0.0), orientation=q)))

    start = odometry_pose(odom(1.0, 2.0, math.pi / 2))
    np.testing.assert_allclose(start, [1.0, 2.0, math.pi / 2])
    # One metre "north" of a robot that started facing north is one metre forward.
    np.testing.assert_allclose(relative_pose(start, odometry_pose(odom(1.0, 3.0, math.pi / 2))), [1.0, 0.0, 0.0],
                               atol=1e-12)
    twist = command_to_twist([0.3, -0.5], NS(linear=NS(x=9, y=9, z=9), angular=NS(x=9, y=9, z=9)))
    assert (twist.linear.x, twist.linear.y, twist.angular.z, twist.angular.x) == (0.3, 0.0, -0.5, 0.0)
    with pytest.raises(RosConversionError, match="not finite"):
        command_to_twist([float("nan"), 0.0], twist)
