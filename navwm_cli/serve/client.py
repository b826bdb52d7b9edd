"""A small Python client for ``navwm serve``: HTTP for one-off plans, a WebSocket per robot.

    from navwm_cli.serve.client import NavwmClient, point_goal

    client = NavwmClient("http://127.0.0.1:8000", token="...")
    with client.session(point_goal(2.0, 0.5), seed=0) as robot:
        reply = robot.step(rgb, pose=[0, 0, 0], depth=depth)   # -> {"command": [v, w], "commands": ...}

Frames go as PNG by default (lossless: the server plans on exactly the pixels the robot saw) or
JPEG (``image_format="JPEG"``, a third of the bytes); depth goes as exact float32. Needs the
``serve`` extra (httpx, websockets).
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from navwm_cli.errors import NavwmError
from navwm_cli.serve.protocol import encode_depth, encode_image


class ServerError(NavwmError):
    """The server answered with an error: ``status`` and its ``field`` / ``message``."""

    def __init__(self, status: int, body: Any) -> None:
        err = body.get("error", {}) if isinstance(body, dict) else {}
        self.status, self.field, self.message = status, err.get("field"), err.get("message", str(body))
        super().__init__(f"server answered {status}: {self.field}: {self.message}")


def image_goal(rgb: np.ndarray) -> dict[str, Any]:
    return {"kind": "image", "image": encode_image(rgb)}


def point_goal(x: float, y: float) -> dict[str, Any]:
    """A point in the robot's odometry frame (start pose = origin, x forward, y left), metres."""
    return {"kind": "point", "point": [float(x), float(y)]}


def text_goal(text: str) -> dict[str, Any]:
    return {"kind": "text", "text": text}


def observation(rgb: np.ndarray, pose: Any = None, depth: np.ndarray | None = None,
                image_format: str = "PNG") -> dict[str, Any]:
    out: dict[str, Any] = {"image": encode_image(rgb, image_format)}
    if pose is not None:
        out["pose"] = [float(v) for v in np.asarray(pose, dtype=np.float64)[:3]]
    if depth is not None:
        out["depth"] = encode_depth(depth)
    return out


class NavwmClient:
    """``NavwmClient(url, token)``: ``health()``, ``info()``, ``plan(...)``, ``session(goal)``."""

    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None, timeout_s: float = 60.0,
                 image_format: str = "PNG", busy_retries: int = 0, busy_wait_s: float = 0.25) -> None:
        """``busy_retries``: times a plan refused with 429 (server busy) is resent, ``busy_wait_s`` apart;
        ``rejected`` counts the refusals."""
        import httpx

        self.busy_retries, self.busy_wait_s, self.rejected = int(busy_retries), float(busy_wait_s), 0

        self.url = url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.image_format = image_format
        self.timeout_s = timeout_s
        self.http = httpx.Client(base_url=self.url, headers=self.headers, timeout=timeout_s)

    def _check(self, response: Any) -> dict[str, Any]:
        body = response.json()
        if response.status_code >= 400:
            raise ServerError(response.status_code, body)
        return body

    def health(self) -> dict[str, Any]:
        return self._check(self.http.get("/healthz"))

    def info(self) -> dict[str, Any]:
        return self._check(self.http.get("/v1/info"))

    def plan(self, rgb: np.ndarray, goal: dict[str, Any], depth: np.ndarray | None = None, pose: Any = None,
             seed: int = 0, warm_start: Any = None, world_pose: Any = None) -> dict[str, Any]:
        """One stateless plan step (no memory between calls: use :meth:`session` for a robot)."""
        body: dict[str, Any] = {"observation": observation(rgb, pose, depth, self.image_format), "goal": goal,
                                "seed": int(seed)}
        if warm_start is not None:
            body["warm_start"] = np.asarray(warm_start, dtype=np.float64).tolist()
        if world_pose is not None:
            body["world_pose"] = [float(v) for v in world_pose]
        return self._check(self.http.post("/v1/plan", json=body))

    def session(self, goal: dict[str, Any], seed: int = 0, route: list[np.ndarray] | None = None) -> RobotSession:
        """A WebSocket session: the server keeps this robot's memories between frames."""
        return RobotSession(self, goal, seed, route)

    def close(self) -> None:
        self.http.close()


class RobotSession:
    """One robot's WebSocket session; ``step(frame, pose) -> plan`` (use as a context manager)."""

    def __init__(self, client: NavwmClient, goal: dict[str, Any], seed: int, route: list[np.ndarray] | None) -> None:
        from websockets.sync.client import connect

        ws_url = "ws" + client.url[len("http"):] + "/v1/session"
        self.client = client
        self._connection = connect(ws_url, additional_headers=client.headers, max_size=None,
                                   open_timeout=client.timeout_s)
        self.ws = self._connection.__enter__()
        start: dict[str, Any] = {"goal": goal, "seed": int(seed)}
        if route:
            start["route"] = [encode_image(f) for f in route]
        self._send(start)

    def _send(self, message: dict[str, Any]) -> dict[str, Any]:
        text = json.dumps(message)
        for attempt in range(self.client.busy_retries + 1):
            self.ws.send(text)
            reply = json.loads(self.ws.recv(timeout=self.client.timeout_s))
            if reply.get("status") == 429:
                self.client.rejected += 1
                if attempt < self.client.busy_retries:
                    time.sleep(self.client.busy_wait_s)
                    continue
            if "error" in reply:
                raise ServerError(int(reply.get("status", 422)), reply)
            return reply
        raise AssertionError("unreachable")

    def step(self, rgb: np.ndarray, pose: Any, depth: np.ndarray | None = None, world_pose: Any = None) -> dict[str, Any]:
        """Send the current frame and odometry pose; the plan comes back."""
        message: dict[str, Any] = {"observation": observation(rgb, pose, depth, self.client.image_format)}
        if world_pose is not None:
            message["world_pose"] = [float(v) for v in world_pose]
        return self._send(message)

    def close(self) -> None:
        self._connection.__exit__(None, None, None)

    def __enter__(self) -> RobotSession:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
