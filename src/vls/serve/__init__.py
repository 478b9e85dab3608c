"""`vls serve`: a steered policy behind openpi's websocket protocol (protocol.py says the fields),
one controller per connection; `vls robot`: a simulated robot as its client.

Names are imported on first use, so that `vls --help` and the other commands work where the
`serve` extra (websockets, msgpack, openpi-client) is not installed.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "ActionRefused": "config", "Engine": "config", "ServeConfig": "config",
    "ProtocolError": "protocol", "Request": "protocol", "decode": "protocol",
    "encode": "protocol", "parse": "protocol",
    "BackgroundServer": "server", "PolicyServer": "server",
    "Session": "session",
    "ServeConfigError": "synthesis", "synthesize_program": "synthesis",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'vls.serve' has no attribute {name!r}")
    return getattr(importlib.import_module(f"vls.serve.{_WHERE[name]}"), name)
