"""The HTTP layer under ``navwm serve``: uvicorn's settings, plus the header read timeout it lacks.

uvicorn closes a keep-alive connection that stays idle after a response (``timeout_keep_alive``),
but not a connection that never sends a request, nor one that sends its headers a byte at a
time: 75 such connections once held their sockets open for good. :func:`protocol_class` is
uvicorn's own h11 protocol with one timer more: a connection must finish a request's headers
within ``header_timeout_s`` of opening (or of its previous response), or it is closed. The
request body has a deadline of its own in the app (``ServeConfig.body_timeout_s``).

``limit_concurrency`` stays off: uvicorn answers it with a plain-text 503 to every request,
``/healthz`` included. Plans are limited by the app's admission (workers + queue, 429) and
sessions by ``max_sessions``; a reverse proxy in front should cap connections per client
(docs/deployment.md).
"""

from __future__ import annotations

from typing import Any


def protocol_class(header_timeout_s: float) -> type:
    """uvicorn's ``H11Protocol`` closing connections whose request headers take longer than the timeout."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class HeaderTimeoutProtocol(H11Protocol):
        def connection_made(self, transport: Any) -> None:
            super().connection_made(transport)
            self._arm_header_timer()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            self._arm_header_timer()

        def _arm_header_timer(self) -> None:
            scope = self.scope  # a new request's headers replace the scope
            self.loop.call_later(header_timeout_s, self._header_deadline, scope)

        def _header_deadline(self, scope: Any) -> None:
            if self.scope is scope and not self.transport.is_closing():
                self.logger.info("closing a connection that sent no complete request headers in %.0f s",
                                 header_timeout_s)
                self.transport.close()

    return HeaderTimeoutProtocol


def uvicorn_config(app: Any, config: Any, port: int | None = None, lifespan: str = "on") -> Any:
    """The ``uvicorn.Config`` of a :class:`~navwm_cli.serve.app.ServeConfig` (``navwm serve``, tests)."""
    import uvicorn

    return uvicorn.Config(app, host=config.host, port=config.port if port is None else port, log_level="warning",
                          http=protocol_class(config.header_timeout_s), ws_max_size=config.max_body_bytes,
                          timeout_keep_alive=config.keep_alive_s, lifespan=lifespan)
