"""`vls serve`: a steered policy behind openpi's websocket protocol (protocol.py says the fields),
one controller per connection; `vls robot`: a simulated robot as its client."""

from vls.serve.config import Engine, ServeConfig
from vls.serve.protocol import ProtocolError, Request, decode, encode, parse
from vls.serve.server import BackgroundServer, PolicyServer
from vls.serve.session import Session
from vls.serve.synthesis import ServeConfigError, synthesize_program

__all__ = [
    "BackgroundServer",
    "Engine",
    "PolicyServer",
    "ProtocolError",
    "Request",
    "ServeConfig",
    "ServeConfigError",
    "Session",
    "decode",
    "encode",
    "parse",
    "synthesize_program",
]
