"""``navwm serve``: the planner behind HTTP and WebSocket, for robots (the paper's client-server setup).

The server loads one world model (a checkpoint, an exported graph, ``warp``, or the oracle of an
embedded scene) and builds each goal kind's scorer once; every robot session gets its own copy of
the scorer (scorers keep episode memory) and its own :class:`~navwm_cli.planning.session.PlanSession`.

- ``GET /healthz``: liveness, no auth.
- ``GET /v1/info``: the model, the scorers (and why one is unavailable), limits, versions.
- ``POST /v1/plan``: one stateless plan step: ``{"observation": {...}, "goal": {...}, "seed", "warm_start"}``.
- ``WS /v1/session``: one robot. First message ``{"goal": {...}, "seed": int, "route": [images]?}``,
  then one ``{"observation": {...}}`` per plan step; each is answered with the plan. The session
  keeps the scorer's memories, the warm start and the topological route between frames.

Planning is CPU- (or GPU-) bound and runs in ``workers`` threads; at most ``queue`` more requests
wait, beyond that a plan is refused with 429 (WebSocket: an ``{"error": ...}`` message with
``status`` 429). A plan that takes longer than ``timeout_s`` answers 503; it finishes in the
background (a running torch call cannot be interrupted) and still holds its worker slot until
then, so a slow model cannot pile up unbounded work. With ``micro_batch`` the world-model calls
of concurrent plans are merged into one batched call (:mod:`navwm_cli.serve.batching`).

Starlette + uvicorn rather than FastAPI: the requests are parsed by :mod:`~navwm_cli.serve.protocol`
(which names every bad field itself), so FastAPI's pydantic layer would add a dependency and a
second error format without adding checks.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import copy
import hmac
import ipaddress
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from navwm_cli.errors import NavwmError
from navwm_cli.serve.protocol import (
    GOAL_KINDS,
    Goal,
    RequestError,
    decode_goal,
    decode_image,
    decode_int,
    decode_numbers,
    decode_observation,
    plan_reply,
)

#: The default scorer of each goal kind on the server: the weight-free recipe for images (no
#: LPIPS weights needed), the point scorer, SigLIP for text (available where its weights are).
DEFAULT_SERVE_SCORERS = {"image": None, "text": "siglip", "point": "point"}


class ServeError(NavwmError):
    """The server cannot start as configured (no token, a non-loopback bind without auth...)."""


@dataclass
class ServeConfig:
    checkpoint: str = "shipped"  # a checkpoint, exported directory, "warp", or "oracle" (with scene)
    scene: str | None = None  # the embedded scene the oracle renders
    scorers: dict[str, str | None] = field(default_factory=lambda: dict(DEFAULT_SERVE_SCORERS))
    samples: int = 32
    iterations: int = 3
    elites: int | None = None  # None: min(5, samples)
    execute_steps: int = 4
    workers: int = 1  # plans running at once (threads)
    queue: int = 8  # plans waiting beyond the running ones before 429
    timeout_s: float = 30.0  # a plan slower than this answers 503
    max_body_bytes: int = 4 << 20  # request (or WebSocket message) size limit
    max_sessions: int = 64
    micro_batch: bool = False
    batch_wait_s: float = 0.01
    token: str | None = None  # bearer token; None only with no_auth
    no_auth: bool = False
    host: str = "127.0.0.1"
    port: int = 8000

    def check(self) -> None:
        if self.no_auth:
            if not _is_loopback(self.host):
                raise ServeError(f"--no-auth is only allowed on a loopback address; --host {self.host} is not one "
                                 "(give a token with --token-file or NAVWM_TOKEN)")
        elif not self.token:
            raise ServeError("no auth token: give --token-file FILE or set NAVWM_TOKEN (or --no-auth on 127.0.0.1)")
        for name, value, low in (("--workers", self.workers, 1), ("--queue", self.queue, 0),
                                 ("--samples", self.samples, 1), ("--iterations", self.iterations, 1),
                                 ("--execute-steps", self.execute_steps, 1)):
            if value < low:
                raise ServeError(f"{name} must be >= {low}, got {value}")
        if self.elites is not None and not 1 <= self.elites <= self.samples:
            raise ServeError(f"--elites must be between 1 and --samples ({self.samples}), got {self.elites}")
        if self.timeout_s <= 0:
            raise ServeError(f"--timeout must be > 0 seconds, got {self.timeout_s}")
        if self.checkpoint == "oracle" and not self.scene:
            raise ServeError("--checkpoint oracle renders the true futures in an embedded scene: give --scene")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Planner:
    """The loaded model and scorer prototypes, and the plan step every endpoint runs."""

    def __init__(self, config: ServeConfig) -> None:
        from navwm_cli.planning.cem import CEM, CEMConfig

        self.config = config
        self.env: Any = None
        self.model = self._load_model(config)
        self.cem_config = CEMConfig(samples=config.samples, elites=config.elites,
                                    iterations=config.iterations)
        self.cem = CEM(self.cem_config)
        self.batcher = None
        if config.micro_batch and self._learned:
            from navwm_cli.serve.batching import MicroBatcher

            self.batcher = MicroBatcher(self.model, wait_s=config.batch_wait_s)
        self.scorers: dict[str, Any] = {}
        self.specs: dict[str, str] = {}  # the spec each goal kind's scorer was built from
        self.unavailable: dict[str, str] = {}
        for kind in GOAL_KINDS:
            self._build_scorer(kind, config.scorers.get(kind))
        if not self.scorers:
            raise ServeError(f"no goal scorer could be built: {self.unavailable}")
        self.env_lock = threading.Lock()  # the oracle's one scene is rendered by one plan at a time

    @property
    def _learned(self) -> bool:
        return self.config.checkpoint not in ("oracle", "warp", "copy")

    def _load_model(self, config: ServeConfig) -> Any:
        from navwm_cli.planning.models import GEOMETRIC_MODELS, geometric_model, load_world_model

        if config.checkpoint == "oracle":
            from navwm_cli.planning.oracle import OracleModel
            from navwm_cli.plugins import make_env

            self.env = make_env(config.scene)
            return OracleModel(self.env, final_frame_only=True)
        if config.checkpoint in GEOMETRIC_MODELS:
            from navwm_cli.config import RobotSection as RobotConfig

            return geometric_model(config.checkpoint, RobotConfig())
        return load_world_model(config.checkpoint)

    def _build_scorer(self, kind: str, spec: str | None) -> None:
        from navwm_cli.planning.command import DEFAULT_SCORERS, WEIGHT_FREE_IMAGE_SCORER, resolve_scorer

        if kind == "image" and spec is None:
            spec = WEIGHT_FREE_IMAGE_SCORER
        try:
            self.scorers[kind] = resolve_scorer(spec, kind)
            self.specs[kind] = str(spec or DEFAULT_SCORERS.get(kind, kind))
            if kind in ("image", "text"):  # load the weights now: encode a goal once
                self.scorers[kind].encode_goal(np.zeros((self.image_size,) * 2 + (3,), np.uint8)
                                               if kind == "image" else "a door")
        except (NavwmError, OSError) as e:
            self.scorers.pop(kind, None)
            self.unavailable[kind] = str(e).splitlines()[0]

    @property
    def image_size(self) -> int:
        return int(self.model.image_size)

    @property
    def robot(self) -> Any:
        from navwm_cli.config import RobotSection as RobotConfig

        if self.env is not None:
            return self.env.robot
        cfg = getattr(getattr(self.model, "world_model", None), "cfg", None)
        return cfg.robot if cfg is not None else RobotConfig()

    def info(self) -> dict[str, Any]:
        import torch

        import navwm_cli

        return {"model": self.config.checkpoint, "scene": self.config.scene, "image_size": self.image_size,
                "horizon": int(self.model.horizon), "dt": float(self.model.dt),
                "runtime": getattr(getattr(getattr(self.model, "world_model", None), "model", None), "runtime", "torch"),
                "scorers": dict(self.specs),
                "unavailable": self.unavailable, "cem": asdict(self.cem_config),
                "execute_steps": self.config.execute_steps, "micro_batch": self.batcher is not None,
                "limits": {"workers": self.config.workers, "queue": self.config.queue,
                           "timeout_s": self.config.timeout_s, "max_body_bytes": self.config.max_body_bytes},
                "versions": {"navwm": getattr(navwm_cli, "__version__", "?"), "torch": torch.__version__,
                             "numpy": np.__version__}}

    def session(self, goal: Goal, seed: int, route: list[np.ndarray] | None = None) -> Any:
        """A new robot session towards ``goal`` (its own scorer copy, memories reset)."""
        from navwm_cli.planning.session import PlanSession

        if goal.kind not in self.scorers:
            raise RequestError("goal.kind", f"no {goal.kind} scorer on this server "
                               f"({self.unavailable.get(goal.kind, 'not configured')})")
        scorer = copy.deepcopy(self.scorers[goal.kind])
        navigator = None
        if route:
            if goal.kind != "image":
                raise RequestError("route", "a topological route is for image goals only")
            from navwm_cli.planning.topomap import TopoNavigator

            navigator = TopoNavigator.for_route([*route, goal.value], scorer)
        model = self.batcher.bind() if self.batcher is not None else self.model
        session = PlanSession(model, scorer, self.cem, None, self.robot, self.config.execute_steps,
                              warm_start=True, navigator=navigator, seed=seed)
        session.set_goal(goal.value)
        return session

    def plan(self, session: Any, observation: Any, world_pose: np.ndarray | None = None,
             warm_start: np.ndarray | None = None) -> Any:
        """One plan step of ``session`` (runs in a worker thread)."""
        with self.env_lock if self.env is not None else contextlib.nullcontext():
            if self.env is not None:  # the oracle renders from the robot's true pose in its scene
                self.env.set_pose(world_pose)
            return session.plan(observation.rgb, observation.depth, observation.pose, warm_start)

    def check_world_pose(self, message: dict[str, Any]) -> np.ndarray | None:
        """The oracle needs the robot's true pose in its scene (``world_pose``); others ignore it."""
        if self.env is None:
            return None
        if message.get("world_pose") is None:
            raise RequestError("world_pose", "missing: the oracle server renders from the robot's pose in its scene")
        return decode_numbers(message["world_pose"], 3, "world_pose")

    def decode_warm_start(self, value: Any) -> np.ndarray | None:
        if value is None:
            return None
        L = int(self.model.horizon)
        if not isinstance(value, list) or len(value) != L:
            raise RequestError("warm_start", f"must be a list of {L} [v, w] commands")
        return np.stack([decode_numbers(c, 2, f"warm_start[{i}]") for i, c in enumerate(value)])


class Gate:
    """Admission: at most ``workers`` plans run and ``queue`` wait; beyond that, 429."""

    def __init__(self, workers: int, queue: int) -> None:
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="navwm-plan")
        self.capacity = workers + queue
        self.admitted = 0
        self.lock = threading.Lock()
        self.rejected = 0
        self.timeouts = 0

    def try_admit(self) -> bool:
        with self.lock:
            if self.admitted >= self.capacity:
                self.rejected += 1
                return False
            self.admitted += 1
            return True

    def _release(self, _future: Any = None) -> None:
        with self.lock:
            self.admitted -= 1

    async def run(self, timeout_s: float, fn: Any, *args: Any) -> Any:
        """``fn(*args)`` in a worker thread (already admitted); 503 after ``timeout_s``."""
        future = self.pool.submit(fn, *args)
        future.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
        except TimeoutError:
            with self.lock:
                self.timeouts += 1
            raise RequestError("timeout", f"the plan took longer than {timeout_s:g} s", status=503) from None


def create_app(config: ServeConfig, planner: Planner | None = None) -> Any:
    """The ASGI app (Starlette). ``planner`` may be given (tests); else it is built from ``config``."""
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import JSONResponse
    from starlette.routing import Route, WebSocketRoute
    from starlette.websockets import WebSocket, WebSocketDisconnect

    config.check()
    planner = planner or Planner(config)
    gate = Gate(config.workers, config.queue)
    sessions = {"open": 0}

    def authorised(headers: Any) -> bool:
        if config.no_auth:
            return True
        got = headers.get("authorization", "")
        scheme, _, token = got.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(token.strip().encode(), str(config.token).encode())

    def error(e: RequestError) -> JSONResponse:
        return JSONResponse(e.to_dict(), status_code=e.status)

    async def read_json(request: Request) -> Any:
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > config.max_body_bytes):
            raise RequestError("body", f"larger than the limit of {config.max_body_bytes} bytes", status=413)
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > config.max_body_bytes:
                raise RequestError("body", f"larger than the limit of {config.max_body_bytes} bytes", status=413)
        try:
            return json.loads(body)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise RequestError("body", "is not JSON", status=400) from None

    async def healthz(request: Request) -> JSONResponse:
        return JSONResponse({"ok": True})

    async def info(request: Request) -> JSONResponse:
        if not authorised(request.headers):
            return error(RequestError("authorization", "missing or wrong bearer token", status=401))
        return JSONResponse({**planner.info(), "rejected": gate.rejected, "timeouts": gate.timeouts,
                             "sessions": sessions["open"]})

    async def plan(request: Request) -> JSONResponse:
        t0 = time.perf_counter()
        try:
            if not authorised(request.headers):
                raise RequestError("authorization", "missing or wrong bearer token", status=401)
            body = await read_json(request)
            if not isinstance(body, dict):
                raise RequestError("body", "must be a JSON object")
            size = planner.image_size
            observation = decode_observation(body.get("observation"), size)
            goal = decode_goal(body.get("goal"), size)
            seed = decode_int(body, "seed", 0, 0, 2**31 - 1)
            world_pose = planner.check_world_pose(body)
            warm = planner.decode_warm_start(body.get("warm_start"))
            session = planner.session(goal, seed)
            if not gate.try_admit():
                raise RequestError("queue", "the server is busy; retry later", status=429)
            t1 = time.perf_counter()
            result = await gate.run(config.timeout_s, planner.plan, session, observation, world_pose, warm)
            return JSONResponse(plan_reply(result, {"queue_s": t1 - t0, "total_s": time.perf_counter() - t0}))
        except RequestError as e:
            return error(e)
        except NavwmError as e:  # the planner refused these inputs (e.g. a prior model without depth)
            return error(RequestError("request", str(e).splitlines()[0]))

    async def session_ws(ws: WebSocket) -> None:
        if not authorised(ws.headers):
            await ws.close(code=1008, reason="missing or wrong bearer token")
            return
        if sessions["open"] >= config.max_sessions:
            await ws.close(code=1013, reason=f"at most {config.max_sessions} sessions")
            return
        await ws.accept()
        sessions["open"] += 1
        state: Any = None
        try:
            while True:
                text = await ws.receive_text()
                t0 = time.perf_counter()
                try:
                    if len(text) > config.max_body_bytes:
                        raise RequestError("message", f"larger than the limit of {config.max_body_bytes} bytes", 413)
                    try:
                        message = json.loads(text)
                    except json.JSONDecodeError:
                        raise RequestError("message", "is not JSON", status=400) from None
                    if not isinstance(message, dict):
                        raise RequestError("message", "must be a JSON object")
                    size = planner.image_size
                    if "goal" in message:  # (re)start the session
                        route = message.get("route")
                        if route is not None and not isinstance(route, list):
                            raise RequestError("route", "must be a list of base64 images")
                        frames = [decode_image(r, size, f"route[{i}]") for i, r in enumerate(route or [])]
                        state = planner.session(decode_goal(message["goal"], size),
                                                decode_int(message, "seed", 0, 0, 2**31 - 1), frames)
                        await ws.send_json({"ok": True, "session": "started"})
                        continue
                    if state is None:
                        raise RequestError("goal", "the first message of a session must give the goal")
                    observation = decode_observation(message.get("observation"), size, pose_required=True)
                    world_pose = planner.check_world_pose(message)
                    if not gate.try_admit():
                        raise RequestError("queue", "the server is busy; retry later", status=429)
                    t1 = time.perf_counter()
                    result = await gate.run(config.timeout_s, planner.plan, state, observation, world_pose)
                    reply = plan_reply(result, {"queue_s": t1 - t0, "total_s": time.perf_counter() - t0})
                    await ws.send_json({**reply, "plan_step": len(state.plans)})
                except RequestError as e:
                    await ws.send_json({**e.to_dict(), "status": e.status})
                except NavwmError as e:
                    await ws.send_json({**RequestError("request", str(e).splitlines()[0]).to_dict(), "status": 422})
        except WebSocketDisconnect:
            pass
        finally:
            sessions["open"] -= 1

    app = Starlette(routes=[Route("/healthz", healthz), Route("/v1/info", info), Route("/v1/plan", plan, methods=["POST"]),
                            WebSocketRoute("/v1/session", session_ws)])
    app.state.planner, app.state.gate = planner, gate
    return app


def serve(config: ServeConfig) -> None:
    """Run the server with uvicorn until interrupted."""
    try:
        import uvicorn
    except ImportError:
        raise ServeError("navwm serve needs the serve extra: pip install 'navwm[serve]'") from None
    app = create_app(config)
    uvicorn.run(app, host=config.host, port=config.port, log_level="warning", ws_max_size=config.max_body_bytes,
                limit_concurrency=config.max_sessions + config.workers + config.queue + 8)


@contextlib.contextmanager
def running_server(config: ServeConfig, planner: Planner | None = None) -> Iterator[str]:
    """A real uvicorn server on ``config.host``, a free port, in a background thread; yields its URL.

    For tests, benchmarks and notebooks: the same server ``navwm serve`` runs, over real sockets.
    """
    import socket

    import uvicorn

    app = create_app(config, planner)
    with socket.socket() as s:
        s.bind((config.host, 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host=config.host, port=port, log_level="warning",
                                           ws_max_size=config.max_body_bytes, lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise ServeError(f"the server did not start on {config.host}:{port}")
        time.sleep(0.02)
    try:
        yield f"http://{config.host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        app.state.gate.pool.shutdown(wait=False, cancel_futures=True)
