"""A scripted model server on 127.0.0.1 over a real socket, speaking enough of OpenAI's
`/v1/chat/completions` and Anthropic's `/v1/messages` for the real SDKs as clients.

`server.push(Reply(...), ...)` queues answers, served in order; with the queue empty the
`responder(route, body)` answers (default: an HTTP 500, so an unscripted request fails loudly).
Every request is recorded as `(route, headers, body)`.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass
class Reply:
    text: str | None = None  # the answer's text
    status: int = 200
    delay_s: float = 0.0  # wait before answering (time-out tests)
    raw: bytes | None = None  # a body sent as it is


def _body(route: str, model: str, text: str) -> dict:
    if route == "openai":
        return {"id": "chatcmpl-1", "object": "chat.completion", "created": 0, "model": model,
                "choices": [{"index": 0, "finish_reason": "stop",
                             "message": {"role": "assistant", "content": text}}],
                "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}
    return {"id": "msg_1", "type": "message", "role": "assistant", "model": model,
            "stop_reason": "end_turn", "stop_sequence": None,
            "content": [{"type": "text", "text": text}],
            "usage": {"input_tokens": 1, "output_tokens": 1}}


def _error(route: str, status: int) -> dict:
    if route == "openai":
        return {"error": {"message": f"scripted {status}", "type": "server_error", "code": None}}
    return {"type": "error", "error": {"type": "api_error", "message": f"scripted {status}"}}


class FakeVLMServer:
    def __init__(self, responder: Callable[[str, dict], Reply] | None = None) -> None:
        self.script: list[Reply] = []
        self.requests: list[tuple[str, dict, dict]] = []
        self.responder = responder or (lambda route, body: Reply(status=500))
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                n = int(self.headers.get("content-length", 0))
                body = json.loads(self.rfile.read(n) or b"{}")
                route = ("openai" if self.path.endswith("/chat/completions")
                         else "anthropic" if self.path.endswith("/messages") else "unknown")
                with outer.lock:
                    outer.requests.append((route, {k.lower(): v for k, v in self.headers.items()},
                                           body))
                    reply = outer.script.pop(0) if outer.script else None
                if reply is None:
                    reply = outer.responder(route, body)
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                if reply.raw is not None:
                    data = reply.raw
                elif reply.status != 200 or route == "unknown":
                    data = json.dumps(_error(route, reply.status)).encode()
                else:
                    data = json.dumps(_body(route, body.get("model", "m"), reply.text)).encode()
                try:
                    self.send_response(reply.status if route != "unknown" else 404)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (time-out test)

            def log_message(self, *args: object) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.httpd.block_on_close = False
        self.url = f"http://127.0.0.1:{self.httpd.server_port}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.02,), daemon=True)
        self.thread.start()

    def push(self, *replies: Reply | str) -> None:
        with self.lock:
            self.script += [Reply(r) if isinstance(r, str) else r for r in replies]

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
