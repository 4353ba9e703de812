"""Running the app under uvicorn: a pre-bound socket (so port 0 works and is reported)."""

from __future__ import annotations

import asyncio
import logging
import socket
import sys
import threading

import uvicorn

from web.app import create_app
from web.limits import BodyLimit, head_timeout_protocol
from web.settings import Settings

log = logging.getLogger(__name__)


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket; port 0 lets the OS choose (read it with ``getsockname``)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(256)
    sock.setblocking(False)
    return sock


LOOPBACK = ("127.0.0.1", "::1", "localhost")


def uvicorn_config(settings: Settings, app: object, log_level: str = "info") -> uvicorn.Config:
    """uvicorn's settings: resource bounds (see :mod:`web.limits`) and TLS when configured."""
    return uvicorn.Config(
        BodyLimit(app, settings.max_body_bytes),
        log_level=log_level,
        http=head_timeout_protocol(settings.head_timeout_s),
        h11_max_incomplete_event_size=settings.max_header_bytes,
        timeout_keep_alive=settings.keep_alive_s,  # type: ignore[arg-type]
        limit_concurrency=settings.max_connections,
        ws_max_size=settings.max_scan_bytes + 4096,
        ws_ping_interval=10.0,
        ws_ping_timeout=10.0,
        lifespan="on",
        access_log=False,
        ssl_certfile=settings.tls_cert,
        ssl_keyfile=settings.tls_key,
    )


def transport_warning(settings: Settings) -> str | None:
    """The warning for a server reachable off this machine without TLS, or None."""
    if settings.tls_cert is not None or settings.host in LOOPBACK:
        return None
    return (
        f"WARNING: serving plain HTTP on {settings.host}: tokens and commands cross the network in clear. "
        "Use --tls-cert/--tls-key (see the README) or bind 127.0.0.1 behind a TLS reverse proxy."
    )


def serve(settings: Settings, log_level: str = "info") -> int:
    """Run the server until interrupted; prints the URL it listens on (with the real port)."""
    sock = bind(settings.host, settings.port)
    host, port = sock.getsockname()[:2]
    app = create_app(settings, settle_heap=True)
    server = uvicorn.Server(uvicorn_config(settings, app, log_level))
    warning = transport_warning(settings)
    if warning:
        log.warning(warning)
        print("\n" + "!" * 78 + f"\n{warning}\n" + "!" * 78 + "\n", file=sys.stderr, flush=True)
    scheme = "https" if settings.tls_cert else "http"
    print(f"coopsar server listening on {scheme}://{host}:{port}", flush=True)
    server.run(sockets=[sock])
    return 0


class BackgroundServer:
    """The real server in a thread of this process, on an OS-chosen port (tests, benchmarks).

    Example:
        >>> with BackgroundServer(settings) as srv:  # doctest: +SKIP
        ...     httpx.get(f"{srv.url}/api/health", headers=...)
    """

    def __init__(self, settings: Settings, log_level: str = "warning") -> None:
        self.settings = settings
        self.sock = bind(settings.host, settings.port)
        self.port: int = self.sock.getsockname()[1]
        self.app = create_app(settings)
        self.server = uvicorn.Server(uvicorn_config(settings, self.app, log_level))
        self.server.install_signal_handlers = lambda: None  # type: ignore[method-assign]
        self.thread = threading.Thread(target=self._run, name="coopsar-server", daemon=True)

    @property
    def url(self) -> str:
        return f"{'https' if self.settings.tls_cert else 'http'}://{self.settings.host}:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"{'wss' if self.settings.tls_cert else 'ws'}://{self.settings.host}:{self.port}"

    def _run(self) -> None:
        asyncio.run(self.server.serve(sockets=[self.sock]))

    def start(self) -> BackgroundServer:
        self.thread.start()
        for _ in range(500):
            if self.server.started:
                return self
            if not self.thread.is_alive():
                break
            threading.Event().wait(0.02)
        raise RuntimeError("server did not start")

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(serve(Settings.load()))
