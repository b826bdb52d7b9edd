"""What each HTTP parser under uvicorn refuses: the same malformed or ambiguous requests, sent raw.

Three servers of the same app (``navwm serve --checkpoint warp``'s, in process, over real
sockets): uvicorn with its ``h11`` protocol, uvicorn with its ``httptools`` protocol (llhttp), and
navwm's own (httptools plus the checks of ``navwm_cli/serve/http.py``). Each request goes on a
fresh connection; the answer is read until the server closes it or 1.5 s pass. A cell gives the
statuses answered in order (two statuses: the bytes after the first request ran as a second
one), ``json`` when the answer is navwm's JSON error, ``text`` for uvicorn's plain-text 400,
``open`` when the connection was left open, ``-`` for no answer. It prints a markdown table.

    python benchmarks/http_wire.py [--servers h11 httptools navwm]
"""

from __future__ import annotations

import argparse
import re
import socket
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TOKEN = "wire-token"
AUTH = f"Authorization: Bearer {TOKEN}\r\n"
POST = f"POST /v1/plan HTTP/1.1\r\nHost: x\r\n{AUTH}"
CHUNKED_EMPTY_OBJECT = "2\r\n{}\r\n0\r\n\r\n"
SECOND = "GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"  # runs only if the first request's framing let it

#: name -> (what it is, the raw request)
CASES: dict[str, tuple[str, str]] = {
    "cl-te": ("Content-Length and Transfer-Encoding: chunked, a request after the chunked body",
              f"{POST}Content-Length: 40\r\nTransfer-Encoding: chunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}{SECOND}"),
    "te-cl": ("Transfer-Encoding: chunked, then Content-Length",
              f"{POST}Transfer-Encoding: chunked\r\nContent-Length: 3\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "cl-differ": ("two Content-Length headers that differ", f"{POST}Content-Length: 2\r\nContent-Length: 3\r\n\r\n{{}} "),
    "cl-same": ("two equal Content-Length headers", f"{POST}Content-Length: 2\r\nContent-Length: 2\r\n\r\n{{}}"),
    "cl-list": ("Content-Length: 2, 2", f"{POST}Content-Length: 2, 2\r\n\r\n{{}}"),
    "cl-plus": ("Content-Length: +2", f"{POST}Content-Length: +2\r\n\r\n{{}}"),
    "te-gzip": ("Transfer-Encoding: gzip, chunked", f"{POST}Transfer-Encoding: gzip, chunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "te-unknown": ("Transfer-Encoding: xchunked", f"{POST}Transfer-Encoding: xchunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "te-twice": ("Transfer-Encoding: chunked twice",
                 f"{POST}Transfer-Encoding: chunked\r\nTransfer-Encoding: chunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "te-space": ("'Transfer-Encoding : chunked' (space before the colon)",
                 f"{POST}Transfer-Encoding : chunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "te-fold": ("Transfer-Encoding folded onto a continuation line (obs-fold)",
                f"{POST}Transfer-Encoding:\r\n chunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "te-http10": ("Transfer-Encoding: chunked on HTTP/1.0",
                  f"POST /v1/plan HTTP/1.0\r\nHost: x\r\n{AUTH}Transfer-Encoding: chunked\r\n\r\n{CHUNKED_EMPTY_OBJECT}"),
    "chunk-0x": ("chunk size written 0x2", f"{POST}Transfer-Encoding: chunked\r\n\r\n0x2\r\n{{}}\r\n0\r\n\r\n"),
    "chunk-huge": ("a chunk size of 20 hex digits",
                   f"{POST}Transfer-Encoding: chunked\r\n\r\nffffffffffffffffffff\r\n{{}}\r\n0\r\n\r\n"),
    "chunk-lf": ("chunk lines ended by a bare LF", f"{POST}Transfer-Encoding: chunked\r\n\r\n2\n{{}}\n0\n\n"),
    "bare-lf": ("header lines ended by a bare LF", "GET /healthz HTTP/1.1\nHost: x\n\n"),
    "bare-cr": ("a line ended by a bare CR", "GET /healthz HTTP/1.1\rHost: x\r\n\r\n"),
    "no-host": ("HTTP/1.1 without Host", "GET /healthz HTTP/1.1\r\n\r\n"),
    "two-hosts": ("two Host headers", "GET /healthz HTTP/1.1\r\nHost: x\r\nHost: y\r\n\r\n"),
    "two-auth": ("two Authorization headers, a wrong one first",
                 f"GET /v1/info HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer wrong\r\n{AUTH}\r\n"),
    "nul": ("a NUL byte in a header value", "GET /healthz HTTP/1.1\r\nHost: x\r\nX-A: a\x00b\r\n\r\n"),
    "bad-name": ("a header name with '(' in it", "GET /healthz HTTP/1.1\r\nHost: x\r\nX(A): 1\r\n\r\n"),
    "space-target": ("a space inside the request target", "GET /heal thz HTTP/1.1\r\nHost: x\r\n\r\n"),
    "lower-method": ("the method in lower case", "get /healthz HTTP/1.1\r\nHost: x\r\n\r\n"),
    "http2-line": ("HTTP/2.0 in an HTTP/1 request line", "GET /healthz HTTP/2.0\r\nHost: x\r\n\r\n"),
    "leading-crlf": ("an empty line before the request line", "\r\nGET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"),
    "header-64k": ("one header of 64 KiB, in one write", f"GET /healthz HTTP/1.1\r\nHost: x\r\nX-A: {'a' * 65536}\r\n\r\n"),
    "headers-1m": ("1 MB of headers", "GET /healthz HTTP/1.1\r\nHost: x\r\n" + "X-A: aaaaaaaaaaaaaaaaaaaa\r\n" * 40000
                   + "\r\n"),
    "tls": ("a TLS ClientHello", "\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03"),
    "good": ("a well-formed GET /healthz (the control)", "GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"),
}


def probe(port: int, raw: str, wait_s: float = 1.5) -> str:
    """Send ``raw`` on a fresh connection; the cell of the table (see the module's docstring)."""
    got, left_open = b"", False
    with socket.create_connection(("127.0.0.1", port)) as s:
        s.settimeout(wait_s)
        try:
            s.sendall(raw.encode("latin-1"))
            while chunk := s.recv(65536):
                got += chunk
        except TimeoutError:
            left_open = True
        except OSError:
            pass
    statuses = [m.decode() for m in re.findall(rb"HTTP/1\.[01] (\d{3}) ", got)]  # pipelined answers follow bodies
    kind = "json" if b'{"error"' in got else "text" if b"Invalid HTTP" in got else ""
    return " ".join(p for p in (",".join(statuses) or "-", kind, "open" if left_open else "") if p)


def answers(kind: str) -> dict[str, str]:
    """Every case's cell against a server with the ``kind`` HTTP layer."""
    import uvicorn

    from navwm_cli.config import PlanningSection
    from navwm_cli.serve.app import ServeConfig, create_app
    from navwm_cli.serve.http import uvicorn_config

    config = ServeConfig(checkpoint="warp", token=TOKEN, planning=PlanningSection(samples=4, iterations=1))
    app = create_app(config)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    if kind == "navwm":
        uv = uvicorn_config(app, config, port)
    else:
        uv = uvicorn.Config(app, host="127.0.0.1", port=port, http=kind, log_level="error")
    server = uvicorn.Server(uv)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    try:
        return {name: probe(port, raw) for name, (_, raw) in CASES.items()}
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--servers", nargs="+", default=["h11", "httptools", "navwm"],
                        choices=["h11", "httptools", "navwm"])
    args = parser.parse_args()
    cells = {kind: answers(kind) for kind in args.servers}
    print("| request | " + " | ".join(args.servers) + " |")
    print("|---|" + "---|" * len(args.servers))
    for name, (what, _) in CASES.items():
        print(f"| {what} | " + " | ".join(cells[kind][name] for kind in args.servers) + " |")


if __name__ == "__main__":
    main()
