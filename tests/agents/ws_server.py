"""A scripted ground-station websocket for the link tests, speaking :mod:`coopsar.protocol`.

It is a real websockets server on loopback in its own thread. It answers hello with
welcome (or a fatal error for a wrong token), records every message and scan it gets,
acknowledges scans (optionally only some of them), and can drop every connection or push
commands to the connected UAV.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable

import websockets
from pydantic import BaseModel

from coopsar.protocol import Assignment, Error, Hello, ScanAck, Welcome, decode_scan, encode, parse_uav_message


class ScriptedServer:
    """Loopback websocket server; ``port`` is chosen by the OS unless given."""

    def __init__(self, token: str = "secret", port: int = 0) -> None:
        self.token = token
        self.port = port
        self.messages: list[BaseModel] = []
        self.scan_seqs: list[int] = []
        self.acked: set[int] = set()
        self.ack_filter = lambda seq: True
        self.reply: Callable[[BaseModel], list[BaseModel]] = lambda msg: []
        self.welcome_assignment: Assignment | None = None  # a resumed mission's open assignment
        self.hellos = 0
        self._ws: set[websockets.ServerConnection] = set()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Future | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self._ready.wait(5)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        self._stop = self._loop.create_future()
        async with websockets.serve(self._handler, "127.0.0.1", self.port, max_size=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop

    async def _handler(self, ws: websockets.ServerConnection) -> None:
        hello = parse_uav_message(await ws.recv())
        assert isinstance(hello, Hello)
        self.hellos += 1
        if hello.token != self.token:
            await ws.send(encode(Error(code="bad_token", message="wrong token", fatal=True)))
            await ws.close()
            return
        a = self.welcome_assignment
        await ws.send(
            encode(
                Welcome(
                    uav_id=hello.uav_id,
                    server_time=time.time(),
                    mission_id=a.mission_id if a else None,
                    mission_state="running" if a else None,
                    assignment=a,
                )
            )
        )
        self._ws.add(ws)
        try:
            async for raw in ws:
                if isinstance(raw, bytes):
                    frame = decode_scan(raw)
                    self.scan_seqs.append(frame.seq)
                    if self.ack_filter(frame.seq):
                        self.acked.add(frame.seq)
                        await ws.send(encode(ScanAck(seq=frame.seq, stored=True)))
                else:
                    msg = parse_uav_message(raw)
                    self.messages.append(msg)
                    for out in self.reply(msg):
                        await ws.send(encode(out))
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            self._ws.discard(ws)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/uav"

    def push(self, *messages: BaseModel) -> None:
        """Send messages, in order, to every connected UAV."""

        async def go() -> None:
            for ws in list(self._ws):
                for m in messages:
                    await ws.send(encode(m))

        asyncio.run_coroutine_threadsafe(go(), self._loop).result(5)

    def drop_all(self) -> None:
        """Close every UAV connection abruptly (the UAV must reconnect)."""

        async def go() -> None:
            for ws in list(self._ws):
                ws.transport.abort()

        asyncio.run_coroutine_threadsafe(go(), self._loop).result(5)

    def close(self) -> None:
        if not self._thread.is_alive():
            return
        self._loop.call_soon_threadsafe(lambda: self._stop.done() or self._stop.set_result(None))
        self._thread.join(timeout=5)
