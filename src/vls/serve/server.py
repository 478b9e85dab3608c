"""The websocket server: openpi's `WebsocketPolicyServer` protocol over a per-connection Session.

The event loop only moves frames; each request is decoded, validated, served and encoded in a
worker thread (the torch work is CPU-bound, and decoding a large frame takes up to ~0.1 s), one
at a time per connection, so a slow or stuck client never blocks another. Untrusted input is
bounded before its work starts: frame size (`max_message_bytes`), frames buffered per connection
(`max_queue`; beyond it the socket is not read, so TCP holds the sender back), msgpack entries
and array dtypes (protocol.py), grounding views, pixels and objects (keypoints.py), states and
keypoints (config.py), connections at once (`max_clients`, more get HTTP 503), silence
(`idle_timeout_s`), dead peers (websockets' keepalive pings), web pages (the `Origin` check:
browsers send one, robots' clients do not; HTTP 403). A connection that closes frees its slot at
once and its request in flight stops at its next step (Session.cancel). A bad request closes only
its own connection, after a text frame saying why (what openpi's client turns into a
RuntimeError) with its request id; an internal failure's traceback goes to the log under that id,
never to the client. There is no authentication: see the README before exposing the port.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import logging
import secrets
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import websockets
import websockets.asyncio.server as ws_server
from websockets.frames import CloseCode

from vls.serve.config import ActionRefused, Engine, ServeConfig
from vls.serve.protocol import ProtocolError, decode, encode, parse
from vls.serve.session import Cancelled, Session

log = logging.getLogger("vls.serve")


class PolicyServer:
    def __init__(self, engine: Engine) -> None:
        self.engine, self.config = engine, engine.config
        self.metadata = engine.metadata()
        # twice the clients: a closed connection's request may still finish its current step
        # while the client that took its slot starts
        self.executor = ThreadPoolExecutor(2 * self.config.max_clients,
                                           thread_name_prefix="vls-infer")
        self.clients = 0
        self.served = 0  # responses sent, all connections (for tests and logs)
        self.cancelled = 0  # requests whose connection closed before their response
        self.ws_server: ws_server.Server | None = None  # while serving (tests, logs)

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
        c = self.config
        async with ws_server.serve(self._handler, host, port, compression=None,
                                   max_size=c.max_message_bytes, max_queue=c.max_queue,
                                   origins=[None, *c.allowed_origins],
                                   process_request=self._admit) as server:
            self.ws_server = server
            bound = server.sockets[0].getsockname()[1]
            log.info("serving %s on ws://%s:%d", self.metadata["method"], host, bound)
            if ready is not None:
                ready.set_result(bound)
            if announce is not None:
                announce(bound)
            await server.serve_forever()

    def _work(self, session: Session, frame: bytes, prev_total_ms: float | None) -> bytes:
        """One request, in a worker thread: decode, validate, infer, encode."""
        req = parse(decode(frame), self.engine.ckpt.config.obs_dim)
        out = session.infer(req)
        out["server_timing"] = {"infer_ms": out.pop("infer_ms")}
        if prev_total_ms is not None:
            out["server_timing"]["prev_total_ms"] = prev_total_ms
        return encode(out)

    async def _handler(self, ws: ws_server.ServerConnection) -> None:
        self.clients += 1
        session, loop = Session(self.engine), asyncio.get_running_loop()
        cid, n = secrets.token_hex(3), 0  # request ids: connection-request, e.g. 3fa2c1-0
        closed = asyncio.ensure_future(ws.wait_closed())
        prev_total_ms = None
        log.info("connection %s from %s", cid, ws.remote_address)
        try:
            await ws.send(encode(self.metadata))
            while True:
                try:
                    frame = await asyncio.wait_for(ws.recv(), self.config.idle_timeout_s)
                except TimeoutError:
                    await ws.close(CloseCode.NORMAL_CLOSURE, "idle timeout")
                    return
                start, rid, n = time.monotonic(), f"{cid}-{n}", n + 1
                if isinstance(frame, str):
                    await self._fail(ws, CloseCode.UNSUPPORTED_DATA, "vls serve: expected a "
                                     "binary msgpack-numpy frame, got a text frame", rid)
                    return
                job = loop.run_in_executor(self.executor, self._work, session, frame,
                                           prev_total_ms)
                job.add_done_callback(_retrieve)
                await asyncio.wait((job, closed), return_when=asyncio.FIRST_COMPLETED)
                if not job.done():  # the client left: free its slot now, stop its work
                    self.cancelled += 1
                    log.info("request %s cancelled: the client closed the connection", rid)
                    return
                try:
                    reply = job.result()
                except Cancelled:
                    return
                except ProtocolError as e:
                    await self._fail(ws, CloseCode.POLICY_VIOLATION,
                                     f"vls serve: invalid observation: {e}", rid)
                    return
                except ActionRefused as e:
                    await self._fail(ws, CloseCode.INTERNAL_ERROR,
                                     f"vls serve: actions refused, {e}", rid)
                    return
                except Exception:
                    log.exception("request %s failed", rid)
                    await self._fail(ws, CloseCode.INTERNAL_ERROR, "vls serve: internal error "
                                     "(the server's log has the details)", rid)
                    return
                await ws.send(reply)
                self.served += 1
                prev_total_ms = 1000.0 * (time.monotonic() - start)
        except websockets.ConnectionClosed:
            log.info("connection %s closed", cid)
        finally:
            session.cancel()  # a request still running stops at its next step
            closed.cancel()
            self.clients -= 1

    @staticmethod
    async def _fail(ws: ws_server.ServerConnection, code: CloseCode, message: str,
                    rid: str) -> None:
        message = f"{message} [request {rid}]"
        log.warning("closing %s: %s", ws.remote_address, message)
        try:
            await ws.send(message)
            await ws.close(code, message.encode()[:120].decode(errors="ignore"))
        except websockets.ConnectionClosed:
            pass


def _retrieve(job: asyncio.Future) -> None:
    """A request whose client left ends unobserved; take its outcome so asyncio does not log
    it as never retrieved."""
    if not job.cancelled():
        job.exception()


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


