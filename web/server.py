"""Running the app under uvicorn: a pre-bound socket (so port 0 works and is reported)."""

from __future__ import annotations

import asyncio
import logging
import socket
import sys
import threading

import uvicorn

from web.app import create_app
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


def uvicorn_config(settings: Settings, app: object, log_level: str = "info") -> uvicorn.Config:
    return uvicorn.Config(
        app,  # type: ignore[arg-type]
        log_level=log_level,
        ws_max_size=settings.max_scan_bytes + 4096,
        ws_ping_interval=10.0,
        ws_ping_timeout=10.0,
        lifespan="on",
        access_log=False,
    )


def serve(settings: Settings, log_level: str = "info") -> int:
    """Run the server until interrupted; prints the URL it listens on (with the real port)."""
    sock = bind(settings.host, settings.port)
    host, port = sock.getsockname()[:2]
    app = create_app(settings)
    server = uvicorn.Server(uvicorn_config(settings, app, log_level))
    print(f"coopsar server listening on http://{host}:{port}", flush=True)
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
        return f"http://{self.settings.host}:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://{self.settings.host}:{self.port}"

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
