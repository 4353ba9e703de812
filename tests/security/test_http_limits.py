"""HTTP resource attacks on a real ``coopsar serve`` process: a 300 MB body without a token,
half-open requests, an oversized request head; and TLS."""

from __future__ import annotations

import contextlib
import shutil
import socket
import ssl
import subprocess
from pathlib import Path

import httpx
import pytest

from tests.security.helpers import rss_mb, settled_rss_mb, wait_for
from tests.web.conftest import make_settings
from tests.web.server_proc import ServerProcess, write_config
from web.server import BackgroundServer, transport_warning
from web.settings import Settings

pytestmark = pytest.mark.integration

MB = 1024 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    cfg = write_config(tmp_path_factory.mktemp("sec-http") / "cfg.json", head_timeout_s=1.0)
    srv = ServerProcess(cfg).start()
    yield srv
    srv.stop()


def _post_body(port: int, total: int, chunked: bool) -> tuple[bytes, int]:
    """POST up to ``total`` bytes without a token; returns the response head and bytes sent."""
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    framing = "Transfer-Encoding: chunked" if chunked else f"Content-Length: {total}"
    s.sendall(f"POST /api/missions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n{framing}\r\n\r\n".encode())
    chunk = b"[" * MB
    sent = 0
    try:
        while sent < total:
            s.sendall((f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n") if chunked else chunk)
            sent += len(chunk)
    except OSError:
        pass  # the server refused and closed: the rest is never sent
    try:
        head = s.recv(4096)
    except OSError:
        head = b""
    s.close()
    return head, sent


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_a_300_mb_body_without_a_token_is_refused_before_it_is_read(server: ServerProcess, chunked: bool) -> None:
    """Old code: the body was read in full before the 401; RSS rose to 1.2 GB."""
    assert server.proc is not None
    before = settled_rss_mb(server.proc.pid)
    head, sent = _post_body(server.port, 300 * MB, chunked)
    after = rss_mb(server.proc.pid)
    print(
        f"300 MB body ({'chunked' if chunked else 'content-length'}): sent {sent / MB:.0f} MiB, "
        f"RSS {before:.1f} -> {after:.1f} MiB, reply {head[:40]!r}"
    )
    assert head.startswith(b"HTTP/1.1 413")
    assert after - before < 50.0
    assert server.get("/api/health").status_code == 200


def test_half_open_requests_are_closed(server: ServerProcess) -> None:
    """Old code: 300 half-open requests were all still held after 90 s (no head deadline)."""
    socks = []
    for _ in range(300):
        s = socket.create_connection(("127.0.0.1", server.port), timeout=30)
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\nX-Slow: ")
        s.setblocking(False)
        socks.append(s)

    def closed(s: socket.socket) -> bool:
        try:
            return s.recv(1) == b""
        except BlockingIOError:
            return False
        except OSError:
            return True

    # The deadline is 1 s in this server's settings; allow a loaded machine far longer.
    assert wait_for(lambda: all(closed(s) for s in socks), timeout=60.0, step=0.2)
    for s in socks:
        s.close()
    assert server.get("/api/health").status_code == 200


def test_an_oversized_request_head_is_refused(server: ServerProcess) -> None:
    s = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    with contextlib.suppress(OSError):
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * (200 * 1024) + b"\r\n\r\n")
    head = s.recv(4096)
    s.close()
    assert head == b"" or head.startswith(b"HTTP/1.1 4")


def test_keep_alive_and_head_limits_reach_uvicorn(tmp_path: Path) -> None:
    from web.server import uvicorn_config

    s = make_settings(tmp_path, keep_alive_s=3.0, max_header_bytes=8192, max_connections=64)
    cfg = uvicorn_config(s, object())
    assert cfg.timeout_keep_alive == 3.0 and cfg.h11_max_incomplete_event_size == 8192
    assert cfg.limit_concurrency == 64 and cfg.http.head_timeout_s == s.head_timeout_s


def test_warning_when_serving_plain_http_off_loopback(tmp_path: Path) -> None:
    assert transport_warning(make_settings(tmp_path)) is None
    warning = transport_warning(make_settings(tmp_path, host="0.0.0.0"))
    assert warning and "plain HTTP" in warning and "--tls-cert" in warning
    with pytest.raises(ValueError, match="tls_cert and tls_key"):
        Settings(tls_cert=tmp_path / "c.pem")


def _self_signed(tmp: Path) -> tuple[Path, Path]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    cert, key = tmp / "cert.pem", tmp / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
         "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


def test_tls_serves_https_with_the_given_pair(tmp_path: Path) -> None:
    cert, key = _self_signed(tmp_path)
    with BackgroundServer(make_settings(tmp_path, tls_cert=cert, tls_key=key)) as srv:
        assert srv.url.startswith("https://")
        ctx = ssl.create_default_context(cafile=str(cert))
        r = httpx.get(f"{srv.url}/api/health", verify=ctx, timeout=10)
        assert r.status_code in (200, 401)
        with pytest.raises(httpx.HTTPError):  # plain HTTP on the TLS port gets nothing useful
            httpx.get(srv.url.replace("https://", "http://") + "/api/health", timeout=5)


def test_serve_cli_passes_tls_and_warns_off_loopback(tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "cfg.json", host="0.0.0.0")
    srv = ServerProcess(cfg).start()
    try:
        assert wait_for(lambda: any("plain HTTP on 0.0.0.0" in line for line in srv.lines), 10)
    finally:
        srv.stop()
