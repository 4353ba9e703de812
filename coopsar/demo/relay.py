"""A loopback TCP relay that can go silent: the demo's link-outage fault.

``python -m coopsar.demo.relay --upstream 127.0.0.1:PORT`` listens on an OS-chosen
loopback port (printed as a JSON ``ready`` line) and pipes every accepted connection to
the upstream address byte for byte, so a UAV agent pointed at the relay talks to the
ground station exactly as it would directly (the websocket runs end to end through it).

``SIGUSR1`` cuts the link and ``SIGUSR2`` restores it. While cut, the relay moves no byte
in either direction and opens no upstream connection, but closes nothing: as with a radio
that loses its peer, both ends see silence (their pings go unanswered, the kernel buffers
fill) and each side's own timeout decides what happens. A close or reset from one end
during the outage is passed on only once the link is back; connections accepted during it
are held until then. Every change is logged as a JSON line (``link_cut``, ``link_restored``,
``open``, ``close``) with its wall time, which the demo report reads.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from typing import Any


def log(event: str, **data: Any) -> None:
    """One JSON line on stdout (the demo reads them from the relay's log)."""
    print(json.dumps({"event": event, "wall": time.time(), **data}), flush=True)


class Relay:
    """The relay's state: the gate every pump waits on, and the upstream address."""

    def __init__(self, upstream_host: str, upstream_port: int) -> None:
        self.upstream = (upstream_host, upstream_port)
        self.gate = asyncio.Event()
        self.gate.set()
        self.connections = 0

    def cut(self) -> None:
        if self.gate.is_set():
            self.gate.clear()
            log("link_cut", open=self.connections)

    def restore(self) -> None:
        if not self.gate.is_set():
            self.gate.set()
            log("link_restored", open=self.connections)

    async def pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Copy bytes one way while the gate is open; pass the end of stream on once it is."""
        try:
            while True:
                await self.gate.wait()
                data = await reader.read(65536)
                await self.gate.wait()
                if not data:
                    break
                writer.write(data)
                await writer.drain()
        except (ConnectionError, OSError):
            await self.gate.wait()
        finally:
            with contextlib.suppress(ConnectionError, OSError):
                writer.close()

    async def handle(self, down_r: asyncio.StreamReader, down_w: asyncio.StreamWriter) -> None:
        """One accepted connection: wait for the link, connect upstream, pump both ways."""
        peer = down_w.get_extra_info("peername")
        await self.gate.wait()
        try:
            up_r, up_w = await asyncio.open_connection(*self.upstream)
        except OSError as exc:
            log("upstream_refused", peer=str(peer), error=str(exc))
            down_w.close()
            return
        self.connections += 1
        log("open", peer=str(peer))
        try:
            await asyncio.gather(self.pump(down_r, up_w), self.pump(up_r, down_w))
        finally:
            self.connections -= 1
            log("close", peer=str(peer))


async def serve(upstream: str, listen_host: str = "127.0.0.1", listen_port: int = 0) -> None:
    """Run the relay until SIGTERM/SIGINT."""
    host, _, port = upstream.rpartition(":")
    relay = Relay(host or "127.0.0.1", int(port))
    server = await asyncio.start_server(relay.handle, listen_host, listen_port)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGUSR1, relay.cut)
    loop.add_signal_handler(signal.SIGUSR2, relay.restore)
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    bound = server.sockets[0].getsockname()
    log("ready", host=bound[0], port=bound[1], upstream=upstream)
    async with server:
        await stop.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--upstream", required=True, help="host:port every connection is piped to")
    p.add_argument("--listen-port", type=int, default=0, help="loopback port to listen on (default: OS-chosen)")
    args = p.parse_args(argv)
    _, sep, port = args.upstream.rpartition(":")
    if not sep or not port.isdigit():
        print(f"error: --upstream must be host:port, got {args.upstream!r}", file=sys.stderr)
        return 2
    asyncio.run(serve(args.upstream, listen_port=args.listen_port))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
