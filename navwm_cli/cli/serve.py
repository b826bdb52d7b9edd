"""``navwm serve``: the planner as a server for robots (HTTP + WebSocket, bearer-token auth)."""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Optional

import typer

from navwm_cli.cli.options import (
    ConfigOpt,
    ElitesOpt,
    ExecuteStepsOpt,
    IterationsOpt,
    SamplesOpt,
    SetOpt,
    WmMeanOpt,
    load_planning,
)
from navwm_cli.cli.render import out
from navwm_cli.planning.defaults import PLANNER, cem_config


def serve(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="A model spec: shipped[:NAME], a run or exported "
                                                  "directory, a checkpoint file, warp, copy, blind=SPEC, or oracle "
                                                  "(with --scene); any of them +policy=SPEC adds that goal network's "
                                                  "proposal to image goals' candidates.")] = "shipped",
    scene: Annotated[Optional[str], typer.Option("--scene", help="The embedded scene the oracle renders.")] = None,
    host: Annotated[str, typer.Option("--host", help="Bind address (loopback unless told otherwise).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port")] = 8000,
    token_file: Annotated[Optional[Path], typer.Option("--token-file", help="File holding the bearer token "
                                                             "(else the NAVWM_TOKEN environment variable).")] = None,
    no_auth: Annotated[bool, typer.Option("--no-auth", help="No token (allowed on a loopback --host only).")] = False,
    workers: Annotated[int, typer.Option("--workers", help="Plans running at once.")] = 1,
    queue: Annotated[int, typer.Option("--queue", help="Plans waiting beyond those before 429.")] = 8,
    timeout: Annotated[float, typer.Option("--timeout", help="Seconds before a request (decoding and plan) "
                                                "answers 503; also the most a stop waits for replies.")] = 30.0,
    max_body: Annotated[int, typer.Option("--max-body", help="Request / message size limit, bytes.")] = 4 << 20,
    max_sessions: Annotated[int, typer.Option("--max-sessions", help="WebSocket sessions open at once "
                                                    "(beyond: closed with 1013).")] = 64,
    max_route_frames: Annotated[int, typer.Option("--max-route-frames", help="Frames of a session's "
                                                        "topological route.")] = 512,
    max_message_pixels: Annotated[int, typer.Option("--max-message-pixels", help="Pixels of all images of one "
                                                          "request or message together.")] = 4 * 4096**2,
    header_timeout: Annotated[float, typer.Option("--header-timeout", help="Seconds a connection has to send a "
                                                        "request's headers.")] = 10.0,
    body_timeout: Annotated[float, typer.Option("--body-timeout", help="Seconds a request has to send its "
                                                      "body (408 after).")] = 30.0,
    micro_batch: Annotated[bool, typer.Option("--micro-batch", help="Merge concurrent plans' world-model calls "
                                                    "into one batch (with --workers > 1).")] = False,
    samples: SamplesOpt = None,
    iterations: IterationsOpt = None,
    elites: ElitesOpt = None,
    execute_steps: ExecuteStepsOpt = None,
    wm_mean: WmMeanOpt = None,
    image_scorer: Annotated[Optional[str], typer.Option("--image-scorer", help="Image-goal scorer spec "
                                                              "(default: planning.image_scorer, the weight-free "
                                                              "recipe).")] = None,
    text_scorer: Annotated[Optional[str], typer.Option("--text-scorer", help="Text-goal scorer spec (default: "
                                                             "planning.text_scorer, the weight-free textimage "
                                                             "recipe).")] = None,
    point_scorer: Annotated[Optional[str], typer.Option("--point-scorer", help="Point-goal scorer spec "
                                                              "(default: planning.point_scorer, point:felt=true).")] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    old_image: Annotated[Optional[str], typer.Option("--scorer-image", hidden=True)] = None,  # deprecated: --image-scorer
    old_text: Annotated[Optional[str], typer.Option("--scorer-text", hidden=True)] = None,  # deprecated: --text-scorer
    old_point: Annotated[Optional[str], typer.Option("--scorer-point", hidden=True)] = None,  # deprecated: --point-scorer
) -> None:
    """Serve plans to robots: POST /v1/plan, a WebSocket session per robot at /v1/session, GET /v1/info.

    A scorer named with --image-scorer, --text-scorer or --point-scorer (or changed in the configuration's planning section) must build,
    or the server does not start; an unnamed default that cannot leaves its goal kind unavailable,
    as /v1/info says."""
    from navwm_cli.serve.app import ServeConfig, ServeError
    from navwm_cli.serve.app import serve as run

    token = None
    if token_file is not None:
        try:
            token = token_file.read_text().strip()
        except OSError as e:
            raise ServeError(f"--token-file {token_file}: cannot be read ({e.strerror})") from None
        if not token:
            raise ServeError(f"--token-file {token_file}: is empty")
    elif os.environ.get("NAVWM_TOKEN"):
        token = os.environ["NAVWM_TOKEN"].strip()
    planning = load_planning(config, set_)
    flags = {"image": image_scorer or old_image, "text": text_scorer or old_text, "point": point_scorer or old_point}
    named = {k: flags[k] or spec for k, spec in planning.scorers.items() if flags[k] or spec != PLANNER.scorers[k]}
    cem = cem_config(planning, samples, iterations, elites)  # a flag wins over the section; checked here
    planning = replace(planning, samples=cem.samples, iterations=cem.iterations, elites=cem.elites,
                       execute_steps=planning.execute_steps if execute_steps is None else execute_steps,
                       wm_mean=planning.wm_mean if wm_mean is None else wm_mean)
    serve_config = ServeConfig(checkpoint=checkpoint, scene=scene, host=host, port=port, token=token, no_auth=no_auth,
                               workers=workers, queue=queue, timeout_s=timeout, max_body_bytes=max_body,
                               max_sessions=max_sessions, max_route_frames=max_route_frames,
                               max_message_pixels=max_message_pixels, header_timeout_s=header_timeout,
                               body_timeout_s=body_timeout, micro_batch=micro_batch, planning=planning, scorers=named)
    serve_config.check()
    out.print(f"navwm serve: loading {checkpoint}; then listening on http://{host}:{port} "
              f"({'no auth' if no_auth else 'bearer token'}; Ctrl-C, SIGTERM or SIGHUP drains and stops)")
    abandoned = run(serve_config)
    if abandoned:  # answered 503 at --timeout, their threads still computing: do not wait for them
        out.print(f"navwm serve: {abandoned} plan(s) past --timeout left running at exit")
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
