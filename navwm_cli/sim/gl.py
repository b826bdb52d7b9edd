"""Pick an offscreen OpenGL backend for MuJoCo before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and PyOpenGL fixes
its platform at the same moment, so the choice cannot be undone inside a process. We
therefore probe each candidate backend in a short-lived child process and keep the first
one that can create a context. The result is written to ``os.environ`` so worker
processes inherit it and skip the probe.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys

from navwm_cli.errors import RenderBackendError

logger = logging.getLogger(__name__)

#: Backends tried in order when the user has not set ``MUJOCO_GL``.
CANDIDATE_BACKENDS: tuple[str, ...] = ("egl", "osmesa")

_PROBE_TIMEOUT_S = 60.0
_PROBE_SCRIPT = """
import mujoco
from mujoco.rendering.classic import gl_context
ctx = gl_context.GLContext(8, 8)
ctx.make_current()
ctx.free()
"""

_chosen: str | None = None


def _probe(backend: str) -> str | None:
    """Try to create a GL context with ``backend`` in a child process; return the error or None."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT],
            env=env,
            capture_output=True,
            text=True,
            timeout=_PROBE_TIMEOUT_S,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return str(exc)
    if result.returncode == 0:
        return None
    lines = result.stderr.strip().splitlines()
    return lines[-1] if lines else f"exit code {result.returncode}"


def ensure_gl_backend() -> str:
    """Set ``MUJOCO_GL`` (egl, else osmesa) before MuJoCo is imported and return it.

    A value the user already set is respected as is. Raises ``RenderBackendError`` naming
    every backend tried when none of them can create an offscreen context.
    """
    global _chosen
    if _chosen is not None:
        return _chosen
    user_value = os.environ.get("MUJOCO_GL", "").strip()
    if user_value:
        _chosen = user_value.lower()
        return _chosen
    if "mujoco" in sys.modules:
        # Too late to choose: mujoco already fixed its backend (its default is glfw).
        logger.warning("mujoco was imported before ensure_gl_backend(); MUJOCO_GL left unset")
        _chosen = ""
        return _chosen
    failures: list[str] = []
    for backend in CANDIDATE_BACKENDS:
        error = _probe(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            logger.info("offscreen rendering through MUJOCO_GL=%s", backend)
            _chosen = backend
            return backend
        logger.info("MUJOCO_GL=%s unavailable: %s", backend, error)
        failures.append(f"{backend}: {error}")
    raise RenderBackendError(
        "no offscreen OpenGL backend could create a context; tried "
        + "; ".join(failures)
        + ". Install Mesa's EGL (libegl1, libgl1-mesa-dri) or OSMesa (libosmesa6),"
        " or set MUJOCO_GL yourself."
    )


def create_gl_context(width: int, height: int) -> object:
    """Create and make current an offscreen GL context of the chosen backend."""
    backend = ensure_gl_backend()
    from mujoco.rendering.classic import gl_context  # imported after MUJOCO_GL is set

    try:
        context = gl_context.GLContext(width, height)
        context.make_current()
    except Exception as exc:  # the backends raise assorted ctypes/PyOpenGL errors
        raise RenderBackendError(
            f"MUJOCO_GL={backend or '(unset)'} could not create a {width}x{height} "
            f"offscreen context: {exc}"
        ) from exc
    return context
