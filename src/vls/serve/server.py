"""The websocket server: openpi's `WebsocketPolicyServer` protocol over a per-connection Session.

The event loop only moves frames; each inference runs in a worker thread (the torch work is
CPU-bound), one at a time per connection, so a slow or stuck client never blocks another.
Untrusted input is bounded: frame size (`max_message_bytes`), msgpack container sizes and array
dtypes (protocol.py), connections at once (`max_clients`, more get HTTP 503), silence
(`idle_timeout_s`), dead peers (websockets' keepalive pings). A bad request closes only its own
connection, after a text frame saying why (what openpi's client turns into a RuntimeError).
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import logging
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import websockets
import websockets.asyncio.server as ws_server
from websockets.frames import CloseCode

from vls.serve.config import Engine, ServeConfig
from vls.serve.protocol import ProtocolError, decode, encode, parse
from vls.serve.session import Session

log = logging.getLogger("vls.serve")


class PolicyServer:
    def __init__(self, engine: Engine) -> None:
        self.engine, self.config = engine, engine.config
        self.metadata = engine.metadata()
        self.executor = ThreadPoolExecutor(self.config.max_clients, thread_name_prefix="vls-infer")
        self.clients = 0
        self.served = 0  # responses sent, all connections (for tests and logs)

    @classmethod
    def from_config(cls, config: ServeConfig) -> PolicyServer:
        return cls(Engine.load(config))

    def _admit(self, connection: ws_server.ServerConnection, request: ws_server.Request):
        if request.path == "/healthz":  # openpi's health check
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if self.clients >= self.config.max_clients:
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE,
                                      f"vls serve: {self.clients} clients already connected\n")
        return None

    async def serve(self, host: str, port: int, ready: asyncio.Future | None = None,
                    announce: Callable[[int], None] | None = None) -> None:
        """Serve until cancelled; `ready` receives the bound port, `announce` is called with it."""
        async with ws_server.serve(self._handler, host, port, compression=None,
                                   max_size=self.config.max_message_bytes,
                                   process_request=self._admit) as server:
            bound = server.sockets[0].getsockname()[1]
            log.info("serving %s on ws://%s:%d", self.metadata["method"], host, bound)
            if ready is not None:
                ready.set_result(bound)
            if announce is not None:
                announce(bound)
            await server.serve_forever()

    async def _handler(self, ws: ws_server.ServerConnection) -> None:
        self.clients += 1
        session, loop = Session(self.engine), asyncio.get_running_loop()
        prev_total_ms = None
        try:
            await ws.send(encode(self.metadata))
            while True:
                try:
                    frame = await asyncio.wait_for(ws.recv(), self.config.idle_timeout_s)
                except TimeoutError:
                    await ws.close(CloseCode.NORMAL_CLOSURE, "idle timeout")
                    return
                start = time.monotonic()
                if isinstance(frame, str):
                    await self._fail(ws, CloseCode.UNSUPPORTED_DATA, "vls serve: expected a "
                                     "binary msgpack-numpy frame, got a text frame")
                    return
                try:
                    req = parse(decode(frame), self.engine.ckpt.config.obs_dim)
                    out = await loop.run_in_executor(self.executor, session.infer, req)
                except ProtocolError as e:
                    await self._fail(ws, CloseCode.POLICY_VIOLATION,
                                     f"vls serve: invalid observation: {e}")
                    return
                except Exception:  # as openpi's server: the traceback, then close
                    log.exception("inference failed")
                    await self._fail(ws, CloseCode.INTERNAL_ERROR,
                                     "vls serve: internal error\n" + traceback.format_exc())
                    return
                out["server_timing"] = {"infer_ms": out.pop("infer_ms")}
                if prev_total_ms is not None:
                    out["server_timing"]["prev_total_ms"] = prev_total_ms
                await ws.send(encode(out))
                self.served += 1
                prev_total_ms = 1000.0 * (time.monotonic() - start)
        except websockets.ConnectionClosed:
            log.info("connection from %s closed", ws.remote_address)
        finally:
            self.clients -= 1

    @staticmethod
    async def _fail(ws: ws_server.ServerConnection, code: CloseCode, message: str) -> None:
        log.warning("closing %s: %s", ws.remote_address, message.splitlines()[0])
        try:
            await ws.send(message)
            await ws.close(code, message.splitlines()[0][:120])
        except websockets.ConnectionClosed:
            pass


class BackgroundServer:
    """A PolicyServer on its own event loop in a daemon thread (tests, benchmarks).
    `with BackgroundServer(server) as port: ...`"""

    def __init__(self, server: PolicyServer, host: str = "127.0.0.1", port: int = 0) -> None:
        self.server, self.host, self.port = server, host, port
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.task: asyncio.Task | None = None

    def __enter__(self) -> int:
        self.thread.start()
        ready = self.loop.create_future()

        def start() -> None:
            self.task = self.loop.create_task(self.server.serve(self.host, self.port, ready))

        self.loop.call_soon_threadsafe(start)
        self.port = asyncio.run_coroutine_threadsafe(_wait(ready), self.loop).result(30)
        return self.port

    def __exit__(self, *exc) -> None:
        async def stop() -> None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task

        asyncio.run_coroutine_threadsafe(stop(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(30)


async def _wait(fut: asyncio.Future) -> int:
    return await fut


