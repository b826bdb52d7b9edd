"""A ROS 2 node for `navwm serve`: camera + odometry in, geometry_msgs/Twist out.

    ros2 run ... (or: python examples/ros2/navwm_node.py --ros-args -p url:=http://server:8000 \
        -p goal_x:=2.0 -p goal_y:=0.5 -p token_file:=/etc/navwm/token)

It is a thin shell: every conversion is in navwm_cli/serve/ros.py and tested there without ROS
(ROS 2 cannot be installed on navwm's build machines). Each control period it takes the newest
colour frame, depth frame and odometry, sends them to the server's WebSocket session, and
publishes the commands of the plan that comes back, one per period, re-planning every
`execute_steps` commands (the server says how many), as examples/robot_loop.py does in simulation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Image

from navwm_cli.serve.client import NavwmClient, point_goal
from navwm_cli.serve.ros import command_to_twist, depth_to_metres, image_to_rgb, odometry_pose, relative_pose


class NavwmNode(Node):
    def __init__(self) -> None:
        super().__init__("navwm")
        url = self.declare_parameter("url", "http://127.0.0.1:8000").value
        token_file = self.declare_parameter("token_file", "").value
        goal = point_goal(self.declare_parameter("goal_x", 2.0).value, self.declare_parameter("goal_y", 0.0).value)
        token = Path(token_file).read_text().strip() if token_file else None
        self.client = NavwmClient(url, token=token)
        info = self.client.info()
        self.execute_steps, dt = int(info["execute_steps"]), float(info["dt"])
        self.session = self.client.session(goal, seed=0)
        self.rgb = self.depth = self.pose = self.start = None
        self.commands: list = []
        self.create_subscription(Image, "camera/color/image_raw", self.on_rgb, 1)
        self.create_subscription(Image, "camera/depth/image_raw", self.on_depth, 1)
        self.create_subscription(Odometry, "odom", self.on_odom, 10)
        self.cmd = self.create_publisher(Twist, "cmd_vel", 1)
        self.create_timer(dt, self.tick)

    def on_rgb(self, msg: Image) -> None:
        self.rgb = image_to_rgb(msg)

    def on_depth(self, msg: Image) -> None:
        self.depth = depth_to_metres(msg)

    def on_odom(self, msg: Odometry) -> None:
        self.pose = odometry_pose(msg)
        if self.start is None:
            self.start = self.pose

    def tick(self) -> None:
        if self.rgb is None or self.pose is None:
            return
        if not self.commands:  # re-plan from the newest frame
            reply = self.session.step(self.rgb, relative_pose(self.start, self.pose), self.depth)
            self.commands = [] if reply["stop"] else list(reply["commands"][: self.execute_steps])
        command = self.commands.pop(0) if self.commands else np.zeros(2)
        self.cmd.publish(command_to_twist(command, Twist()))


def main() -> None:
    rclpy.init()
    node = NavwmNode()
    try:
        rclpy.spin(node)
    finally:
        node.cmd.publish(Twist())  # stop the base
        node.session.close()
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
