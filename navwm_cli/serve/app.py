"""``navwm serve``: the planner behind HTTP and WebSocket, for robots (the paper's client-server setup).

The server loads one world model (a checkpoint, an exported graph, ``warp``, or the oracle of an
embedded scene) and builds each goal kind's scorer once; every robot session gets its own copy of
the scorer's episode memories (sharing its networks: :func:`~navwm_cli.scoring.base.episode_copy`)
and its own :class:`~navwm_cli.planning.session.PlanSession`, which keeps what the next plan needs
and nothing more, so a session may plan for as long as the robot runs.

- ``GET /healthz``: liveness, no auth, never behind the planning limits.
- ``GET /v1/info``: the model, the scorers (and why one is unavailable), limits, versions.
- ``POST /v1/plan``: one stateless plan step: ``{"observation": {...}, "goal": {...}, "seed", "warm_start"}``.
- ``WS /v1/session``: one robot. First message ``{"goal": {...}, "seed": int, "route": [images]?}``,
  then one ``{"observation": {...}}`` per plan step; each is answered with the plan. A bad message
  is answered with ``{"error": {...}, "status": 4xx}`` and the session goes on; the connection is
  closed with a code and a reason: 1008 (bad token), 1013 (sessions full), 1003 (a binary frame),
  1001 (the server is stopping: after the reply to the message in flight).

Admission comes before work: a request or message is read (size limit, body deadline), then
admitted (at most ``workers`` run and ``queue`` wait, beyond that 429 with ``Retry-After``), and
only then parsed, decoded and planned, in a worker thread, so the event loop (and ``/healthz``)
never waits on a client's images. Parsing is linear in the message and bounded in the objects it
creates (:func:`~navwm_cli.serve.protocol.parse_json`), so no message holds the interpreter long
enough to stall the loop, and unknown fields or repeated keys are refused by name. A request slower
than ``timeout_s`` (decoding included) answers 503; it finishes in the background (a running torch
call cannot be interrupted) and holds its worker slot until then. Stopping drains (:class:`Drain`).
With ``micro_batch`` the world-model calls of concurrent plans are merged into one batched call
(:mod:`navwm_cli.serve.batching`).

The code follows Starlette's own documentation: routes at module level reading
``request.app.state``, authentication as middleware, one ``lifespan`` that shuts the worker pool
down, and exception handlers that turn every error into JSON. Starlette + uvicorn rather than
FastAPI: requests are parsed by :mod:`~navwm_cli.serve.protocol` (which names every bad field
itself), so FastAPI's pydantic layer would add a dependency and a second error format without
adding checks.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hmac
import ipaddress
import logging
import threading
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from navwm_cli.config import PlanningSection
from navwm_cli.errors import NavwmError
from navwm_cli.planning.service import GoalError, PlanService, ServiceError
from navwm_cli.serve.protocol import (
    GOAL_KINDS,
    MAX_MESSAGE_PIXELS,
    MAX_ROUTE_FRAMES,
    PLAN_FIELDS,
    SESSION_START_FIELDS,
    SESSION_STEP_FIELDS,
    Goal,
    Observation,
    PixelBudget,
    RequestError,
    check_fields,
    decode_goal,
    decode_int,
    decode_numbers,
    decode_observation,
    decode_route,
    parse_json,
    plan_reply,
    shown,
)

logger = logging.getLogger("navwm.serve")


class ServeError(NavwmError):
    """The server cannot start as configured (no token, a non-loopback bind without auth...)."""


@dataclass
class ServeConfig:
    checkpoint: str = "shipped"  # a model spec (navwm_cli/planning/registry.py): shipped[:NAME], a directory, warp, copy, blind=SPEC, or oracle (with scene)
    scene: str | None = None  # the embedded scene the oracle renders
    scorers: dict[str, str | None] = field(default_factory=dict)  # a spec per goal kind the user named (must build)
    planning: PlanningSection = field(default_factory=PlanningSection)  # the search, commands per plan, posterior means, each goal kind's default scorer (may not build)
    workers: int = 1  # plans running at once (threads)
    queue: int = 8  # plans waiting beyond the running ones before 429
    timeout_s: float = 30.0  # a plan slower than this answers 503
    max_body_bytes: int = 4 << 20  # request (or WebSocket message) size limit
    max_sessions: int = 64  # WebSocket sessions open at once; beyond that, closed with 1013
    max_route_frames: int = MAX_ROUTE_FRAMES  # frames of a session's topological route
    max_message_pixels: int = MAX_MESSAGE_PIXELS  # pixels of all images of one message together
    header_timeout_s: float = 10.0  # a connection must send a request's headers within this
    body_timeout_s: float = 30.0  # ... and its body within this
    keep_alive_s: int = 5  # an idle keep-alive connection is closed after this
    retry_after_s: int = 1  # the Retry-After of 429 and 503 answers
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
        p = self.planning
        for name, value, low in (("--workers", self.workers, 1), ("--queue", self.queue, 0),
                                 ("planning.samples", p.samples, 1), ("planning.iterations", p.iterations, 1),
                                 ("planning.elites", p.elites, 1), ("planning.execute_steps", p.execute_steps, 1),
                                 ("--max-sessions", self.max_sessions, 1),
                                 ("--max-route-frames", self.max_route_frames, 0),
                                 ("--max-message-pixels", self.max_message_pixels, 1)):
            if value < low:
                raise ServeError(f"{name} must be >= {low}, got {value}")
        for name, seconds in (("--timeout", self.timeout_s), ("--header-timeout", self.header_timeout_s),
                              ("--body-timeout", self.body_timeout_s)):
            if seconds <= 0:
                raise ServeError(f"{name} must be > 0 seconds, got {seconds}")
        from navwm_cli.planning.registry import ORACLES, parse_model

        spec = parse_model(self.checkpoint)
        if spec.kind in ORACLES and not self.scene:
            raise ServeError(f"--checkpoint {spec.kind} renders the true futures in an embedded scene: give --scene")
        if spec.kind == "policy":
            raise ServeError(f"--checkpoint {spec}: a goal network has no world model to plan through; serve a world "
                             "model (shipped[:NAME], a run or exported directory, warp, copy or blind=SPEC)")
        unknown = sorted(set(self.scorers) - set(GOAL_KINDS))
        if unknown:
            raise ServeError(f"scorers: unknown goal kind(s) {unknown}; the kinds are {', '.join(GOAL_KINDS)}")

    @property
    def limits(self) -> dict[str, Any]:
        return {"workers": self.workers, "queue": self.queue, "timeout_s": self.timeout_s,
                "max_body_bytes": self.max_body_bytes, "max_sessions": self.max_sessions,
                "max_route_frames": self.max_route_frames, "max_message_pixels": self.max_message_pixels,
                "header_timeout_s": self.header_timeout_s, "body_timeout_s": self.body_timeout_s}


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Planner(PlanService):
    """The service of :mod:`navwm_cli.planning.service` behind the server: micro-batching, and the work
    of every request (parse, decode, plan), each error a :class:`RequestError` naming its field."""

    def __init__(self, config: ServeConfig) -> None:
        self.config = config
        try:
            super().__init__(config.checkpoint, config.planning, config.scorers, config.scene)
        except ServiceError as e:
            raise ServeError(str(e)) from None
        self.batcher = None
        if config.micro_batch and self.learned:
            from navwm_cli.serve.batching import MicroBatcher

            self.batcher = MicroBatcher(self.model, wait_s=config.batch_wait_s)

    def info(self) -> dict[str, Any]:
        import torch

        import navwm_cli

        return {**super().info(), "micro_batch": self.batcher is not None, "limits": self.config.limits,
                "versions": {"navwm": getattr(navwm_cli, "__version__", "?"), "torch": torch.__version__,
                             "numpy": np.__version__}}

    def session(self, goal: Goal, seed: int, route: list[np.ndarray] | None = None) -> Any:  # type: ignore[override]
        """A new robot session towards ``goal`` (its own episode memories, the prototype's networks)."""
        model = self.batcher.bind() if self.batcher is not None else None
        try:
            return super().session(goal.kind, goal.value, seed, route, model=model)
        except GoalError as e:
            message = e.message
            if isinstance(goal.value, str):  # quote the client's sentence cut short
                message = message.replace(repr(goal.value), shown(goal.value))
            raise RequestError(e.field, message) from None

    def plan(self, session: Any, observation: Any, world_pose: np.ndarray | None = None,  # type: ignore[override]
             warm_start: np.ndarray | None = None) -> Any:
        """One plan step of ``session``."""
        return super().plan(session, observation.rgb, observation.depth, observation.pose, world_pose, warm_start)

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

    # The work behind each endpoint: parse, decode, plan. It runs in a worker thread, after admission.

    def _message(self, raw: bytes | str, field: str) -> dict[str, Any]:
        message = parse_json(raw, field)
        if not isinstance(message, dict):
            raise RequestError(field, "must be a JSON object")
        return message

    def decode_plan_request(self, raw: bytes) -> PlanRequest:
        """``POST /v1/plan``'s body -> its decoded parts (every bad or unknown field a RequestError)."""
        body = self._message(raw, "body")
        check_fields(body, PLAN_FIELDS, "body", "a plan request")
        size, budget = self.image_size, PixelBudget(self.config.max_message_pixels)
        return PlanRequest(observation=decode_observation(body.get("observation"), size, budget=budget),
                           goal=decode_goal(body.get("goal"), size, budget=budget),
                           seed=decode_int(body, "seed", 0, 0, 2**31 - 1), world_pose=self.check_world_pose(body),
                           warm_start=self.decode_warm_start(body.get("warm_start")))

    def plan_request(self, raw: bytes, waited: Timer) -> dict[str, Any]:
        """``POST /v1/plan``: a body -> the plan's reply."""
        waited.mark_started()
        request = self.decode_plan_request(raw)
        result = self.plan(self.session(request.goal, request.seed), request.observation, request.world_pose,
                           request.warm_start)
        return plan_reply(result, waited.seconds())

    def session_message(self, robot: RobotSession, text: str, waited: Timer) -> dict[str, Any]:
        """One WebSocket message of ``robot``'s session -> its reply (the session started, or a plan)."""
        waited.mark_started()
        message = self._message(text, "message")
        size, budget = self.image_size, PixelBudget(self.config.max_message_pixels)
        with robot.lock:  # a timed-out plan of this robot may still be running
            if "goal" in message:  # (re)start the session
                check_fields(message, SESSION_START_FIELDS, "message", "a session's goal message")
                frames = decode_route(message.get("route"), size, budget, self.config.max_route_frames)
                robot.session = self.session(decode_goal(message["goal"], size, budget=budget),
                                             decode_int(message, "seed", 0, 0, 2**31 - 1), frames)
                return {"ok": True, "session": "started"}
            if robot.session is None:
                raise RequestError("goal", "the first message of a session must give the goal")
            check_fields(message, SESSION_STEP_FIELDS, "message", "a session's observation message")
            observation = decode_observation(message.get("observation"), size, pose_required=True, budget=budget)
            world_pose = self.check_world_pose(message)
            result = self.plan(robot.session, observation, world_pose)
            return {**plan_reply(result, waited.seconds()), "plan_step": robot.session.plan_count}


@dataclass
class PlanRequest:
    """A decoded ``POST /v1/plan`` body."""

    observation: Observation
    goal: Goal
    seed: int
    world_pose: np.ndarray | None  # the oracle's: the robot's pose in its scene
    warm_start: np.ndarray | None  # (L, 2) commands


class Timer:
    """From a request's arrival to its worker starting (``queue_s``) and to its reply (``total_s``)."""

    def __init__(self) -> None:
        self.start, self.started = time.perf_counter(), None

    def mark_started(self) -> None:
        """The request's worker starts on it."""
        self.started = time.perf_counter()

    def seconds(self) -> dict[str, float]:
        now = time.perf_counter()
        return {"queue_s": (self.started or now) - self.start, "total_s": now - self.start}


@dataclass
class RobotSession:
    """One WebSocket's state: its plan session (None until the goal) and a lock for its worker."""

    session: Any = None
    lock: threading.Lock = field(default_factory=threading.Lock)


class Gate:
    """Admission: at most ``workers`` requests run and ``queue`` wait; beyond that, 429."""

    def __init__(self, workers: int, queue: int, retry_after_s: int = 1) -> None:
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="navwm-plan")
        self.capacity = workers + queue
        self.retry_after_s = retry_after_s
        self.admitted = 0
        self.lock = threading.Lock()
        self.rejected = 0
        self.timeouts = 0
        self.stopping = False  # the server drains: every new request is refused with 503

    def admit(self) -> None:
        """Take a slot, or raise the 429 (the 503 once the server drains)."""
        with self.lock:
            if self.stopping:
                raise RequestError("server", "the server is shutting down; retry on another", status=503,
                                   retry_after=self.retry_after_s)
            if self.admitted >= self.capacity:
                self.rejected += 1
                raise RequestError("queue", "the server is busy; retry later", status=429,
                                   retry_after=self.retry_after_s)
            self.admitted += 1

    def _release(self, _future: Any = None) -> None:
        with self.lock:
            self.admitted -= 1

    async def run(self, timeout_s: float, fn: Any, *args: Any) -> Any:
        """``fn(*args)`` (parsing, decoding, planning) in a worker thread, if admitted; 503 after ``timeout_s``."""
        self.admit()
        future = self.pool.submit(fn, *args)
        future.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
        except TimeoutError:
            with self.lock:
                self.timeouts += 1
            raise RequestError("timeout", f"the request took longer than {timeout_s:g} s to decode and plan",
                               status=503, retry_after=self.retry_after_s) from None


class Sessions:
    """The open WebSocket sessions, counted without a race (check and count in one step)."""

    def __init__(self, limit: int) -> None:
        self.limit, self.open = int(limit), 0
        self.lock = threading.Lock()

    def try_open(self) -> bool:
        with self.lock:
            if self.open >= self.limit:
                return False
            self.open += 1
            return True

    def close(self) -> None:
        with self.lock:
            self.open -= 1


class Drain:
    """Stopping without dropping a reply (SIGTERM, SIGHUP, SIGINT: :mod:`navwm_cli.serve.http`).

    Once :meth:`begin` is called, admission refuses new work with 503 (``/healthz`` too, so a load
    balancer stops sending), an idle session is closed with 1001 at once and a busy one right after
    the reply to its message in flight. uvicorn itself then waits for the HTTP replies in flight.
    """

    def __init__(self, gate: Gate, sessions: Sessions) -> None:
        self.gate, self.sessions = gate, sessions
        self._event: asyncio.Event | None = None
        self._loop: Any = None

    @property
    def stopping(self) -> bool:
        return self.gate.stopping

    def _stop_event(self) -> asyncio.Event:
        """The event a waiting session wakes on, of the running loop (a test client runs loops of its own)."""
        loop = asyncio.get_running_loop()
        if self._loop is not loop or self._event is None:
            self._loop, self._event = loop, asyncio.Event()
            if self.stopping:
                self._event.set()
        return self._event

    def begin(self) -> None:
        """Start draining (called on the server's loop)."""
        self.gate.stopping = True
        self._stop_event().set()

    def done(self) -> bool:
        return self.sessions.open == 0

    def describe(self) -> str:
        return f"{self.gate.admitted} requests running or queued, {self.sessions.open} sessions open"

    async def receive(self, ws: Any) -> dict[str, Any] | None:
        """``ws``'s next message, or None once the server drains (the wait for it is given up)."""
        stop = self._stop_event()
        if stop.is_set():
            return None
        receiving, stopping = asyncio.ensure_future(ws.receive()), asyncio.ensure_future(stop.wait())
        try:
            await asyncio.wait({receiving, stopping}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopping.cancel()
            if not receiving.done():
                receiving.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await receiving
        return receiving.result() if not receiving.cancelled() else None


# Routes: module-level functions reading request.app.state (config, planner, gate, sessions).


async def healthz(request: Any) -> Any:
    from starlette.responses import JSONResponse

    if request.app.state.drain.stopping:
        return JSONResponse({"ok": False, "draining": True}, status_code=503,
                            headers={"Retry-After": str(request.app.state.config.retry_after_s)})
    return JSONResponse({"ok": True})


async def info(request: Any) -> Any:
    from starlette.responses import JSONResponse

    state = request.app.state
    gate = state.gate
    return JSONResponse({**state.planner.info(), "admitted": gate.admitted, "rejected": gate.rejected,
                         "timeouts": gate.timeouts, "sessions": state.sessions.open})


async def read_body(request: Any, config: ServeConfig) -> bytes:
    """The request body, at most ``max_body_bytes``, within ``body_timeout_s``."""
    length = request.headers.get("content-length")
    if length is not None and (not length.isdigit() or int(length) > config.max_body_bytes):
        raise RequestError("body", f"larger than the limit of {config.max_body_bytes} bytes", status=413)
    body = bytearray()
    chunks = request.stream().__aiter__()
    deadline = time.monotonic() + config.body_timeout_s
    while True:
        try:
            chunk = await asyncio.wait_for(chunks.__anext__(), max(0.0, deadline - time.monotonic()))
        except StopAsyncIteration:
            return bytes(body)
        except TimeoutError:
            raise RequestError("body", f"not received within {config.body_timeout_s:g} s", status=408) from None
        body += chunk
        if len(body) > config.max_body_bytes:
            raise RequestError("body", f"larger than the limit of {config.max_body_bytes} bytes", status=413)


async def plan(request: Any) -> Any:
    from starlette.requests import ClientDisconnect
    from starlette.responses import JSONResponse, Response

    state = request.app.state
    waited = Timer()
    try:
        raw = await read_body(request, state.config)
    except ClientDisconnect:
        logger.info("a client disconnected before sending its whole request body")
        return Response(status_code=400)
    reply = await state.gate.run(state.config.timeout_s, state.planner.plan_request, raw, waited)
    return JSONResponse(reply)


async def session(ws: Any) -> None:
    from starlette.websockets import WebSocketDisconnect

    state = ws.app.state
    config, drain = state.config, state.drain
    await ws.accept()  # refusals close with a code and a reason, which needs an accepted socket
    if not state.sessions.try_open():
        await ws.close(code=1013, reason=f"at most {config.max_sessions} sessions; retry later")
        return
    robot = RobotSession()
    try:
        while True:
            message = await drain.receive(ws)
            if message is None:  # the server drains: an idle session closes at once
                await ws.close(code=1001, reason="the server is shutting down")
                return
            if message["type"] == "websocket.disconnect":
                return
            if message.get("text") is None:
                await ws.close(code=1003, reason="binary frames are not accepted: send JSON text")
                return
            await ws.send_json(await session_reply(state, robot, message["text"]))
            if drain.stopping:  # ... and a busy one once its reply is sent
                await ws.close(code=1001, reason="the server is shutting down")
                return
    except WebSocketDisconnect:
        pass
    finally:
        state.sessions.close()


async def session_reply(state: Any, robot: RobotSession, text: str) -> dict[str, Any]:
    """The reply to one session message: its result, or its error in the WebSocket form."""
    config = state.config
    try:
        if len(text) > config.max_body_bytes:
            raise RequestError("message", f"larger than the limit of {config.max_body_bytes} bytes", 413)
        return await state.gate.run(config.timeout_s, state.planner.session_message, robot, text, Timer())
    except RequestError as e:
        return e.reply()
    except NavwmError as e:  # the planner refused these inputs (e.g. a prior model without depth)
        return RequestError("request", str(e).splitlines()[0]).reply()
    except Exception:  # a bug: logged, answered, and the session goes on
        logger.exception("internal error in a session message")
        return {"error": {"field": "server", "message": "internal error; see the server's log"}, "status": 500}


class BearerAuth:
    """ASGI middleware: every route but ``/healthz`` needs one ``Authorization: Bearer TOKEN`` header.

    HTTP: 401 with a JSON body (400 for a repeated header, which a proxy checking the first and the
    app the last would read two ways). WebSocket: accepted, then closed with 1008 and the reason
    (closing before accepting reaches a client through uvicorn as a bare HTTP 403)."""

    OPEN = ("/healthz",)

    def __init__(self, app: Any, token: str | None) -> None:
        self.app, self.token = app, token

    def refusal(self, scope: Any) -> RequestError | None:
        """Why ``scope`` may not pass, or None."""
        values = [v for k, v in scope.get("headers") or [] if k == b"authorization"]
        if len(values) > 1:
            return RequestError("authorization", f"{len(values)} Authorization headers; send exactly one", 400)
        if self.token is None or scope.get("path") in self.OPEN:
            return None
        scheme, _, token = (values[0] if values else b"").decode("latin-1").partition(" ")
        if scheme.lower() == "bearer" and hmac.compare_digest(token.strip().encode(), self.token.encode()):
            return None
        return RequestError("authorization", "missing or wrong bearer token", status=401)

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        error = self.refusal(scope) if scope["type"] in ("http", "websocket") else None
        if error is None:
            await self.app(scope, receive, send)
            return
        if scope["type"] == "http":
            from starlette.responses import JSONResponse

            await JSONResponse(error.to_dict(), status_code=error.status)(scope, receive, send)
            return
        if (await receive())["type"] == "websocket.connect":
            await send({"type": "websocket.accept"})
            await send({"type": "websocket.close", "code": 1008, "reason": error.message})


async def request_error(request: Any, exc: Exception) -> Any:
    from starlette.responses import JSONResponse

    if not isinstance(exc, RequestError):  # the planner refused these inputs (e.g. a prior model without depth)
        exc = RequestError("request", str(exc).splitlines()[0])
    headers = {"Retry-After": str(exc.retry_after)} if exc.retry_after is not None else None
    return JSONResponse(exc.to_dict(), status_code=exc.status, headers=headers)


async def internal_error(request: Any, exc: Exception) -> Any:
    from starlette.responses import JSONResponse

    logger.exception("internal error on %s", request.url.path, exc_info=exc)
    return JSONResponse({"error": {"field": "server", "message": "internal error; see the server's log"}},
                        status_code=500)


def create_app(config: ServeConfig, planner: Planner | None = None) -> Any:
    """The ASGI app (Starlette). ``planner`` may be given (tests); else it is built from ``config`` now,
    so a model or a named scorer that cannot load stops the server before it listens."""
    from starlette.applications import Starlette
    from starlette.middleware import Middleware
    from starlette.routing import Route, WebSocketRoute

    config.check()
    planner = planner or Planner(config)
    gate = Gate(config.workers, config.queue, config.retry_after_s)
    sessions = Sessions(config.max_sessions)

    @contextlib.asynccontextmanager
    async def lifespan(app: Any) -> AsyncIterator[None]:
        yield
        gate.pool.shutdown(wait=False, cancel_futures=True)

    app = Starlette(
        routes=[Route("/healthz", healthz), Route("/v1/info", info), Route("/v1/plan", plan, methods=["POST"]),
                WebSocketRoute("/v1/session", session)],
        middleware=[Middleware(BearerAuth, token=None if config.no_auth else str(config.token))],
        exception_handlers={RequestError: request_error, NavwmError: request_error, Exception: internal_error},
        lifespan=lifespan)
    app.state.config, app.state.planner, app.state.gate = config, planner, gate
    app.state.sessions, app.state.drain = sessions, Drain(gate, sessions)
    return app


def server(app: Any, config: ServeConfig, port: int | None = None) -> Any:
    """The uvicorn server of ``app``, which drains when stopped (:func:`navwm_cli.serve.http.draining_server`)."""
    from navwm_cli.serve.http import draining_server, uvicorn_config

    return draining_server(uvicorn_config(app, config, port), app.state.drain, config.timeout_s)


def serve(config: ServeConfig) -> int:
    """Run the server until a signal stops it (draining first); the plans still running then, which
    were answered with 503 at their timeout but whose threads cannot be stopped."""
    try:
        import httptools  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError:
        raise ServeError("navwm serve needs the serve extra: pip install 'navwm[serve]'") from None
    app = create_app(config)
    for kind, reason in app.state.planner.unavailable.items():
        logger.warning("no %s goals on this server: %s", kind, reason)
    server(app, config).run()
    return app.state.gate.admitted


@contextlib.contextmanager
def running_server(config: ServeConfig, planner: Planner | None = None) -> Iterator[str]:
    """A real uvicorn server on ``config.host``, a free port, in a background thread; yields its URL.

    For tests, benchmarks and notebooks: the same server ``navwm serve`` runs, over real sockets.
    """
    import socket

    app = create_app(config, planner)
    with socket.socket() as s:
        s.bind((config.host, 0))
        port = s.getsockname()[1]
    running = server(app, config, port)
    thread = threading.Thread(target=running.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not running.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise ServeError(f"the server did not start on {config.host}:{port}")
        time.sleep(0.02)
    try:
        yield f"http://{config.host}:{port}"
    finally:
        running.should_exit = True
        thread.join(timeout=config.timeout_s + 10)
        gate = app.state.gate
        gate.pool.shutdown(wait=False, cancel_futures=True)
