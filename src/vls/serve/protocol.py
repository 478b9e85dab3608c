"""The wire protocol of `vls serve`: openpi's websocket policy protocol, with vls's fields.

Transport (as openpi's `WebsocketPolicyServer` / `openpi_client.WebsocketClientPolicy`): on
connect the server sends one binary frame, the msgpack-numpy packed metadata dict (`metadata()`
in server.py). Then each binary frame from the client is one observation dict and is answered by
one binary frame, the response dict. An error is answered by one *text* frame (the client raises
`RuntimeError("Error in inference server: ...")`) and the connection is closed: code 1008 for an
invalid observation, 1003 for a text frame, 1011 for actions the server refuses to send (not
finite, or outside the action space with `--actions refuse`) and for a failure inside the
server. Every error names its request id (`connection-request`, hex); for internal failures the
traceback goes to the server's log under that id, never to the client.

Limits on one frame (each refused with a message saying which): `--max-message-mb` bytes,
MAX_ELEMENTS msgpack list / map entries in all (arrays travel as bytes and count by the frame
size), arrays of bool / int / float only, at most MAX_STATE_ROWS state rows, states the policy's
normaliser can take (finite, |normalised| <= `max_state_z`), keypoints inside the workspace
(`--workspace`), and for "grounding" at most MAX_VIEWS views, MAX_PIXELS pixels in all,
MAX_OBJECTS distinct objects (duplicates are merged) and MAX_SEGMENT_IDS labelled ids.

Observation (keys are str; other keys are ignored):
  "state"     float [S] or [m, S] (S = metadata "obs_dim"; float16/32/64, finite, m <=
              MAX_STATE_ROWS, within what the policy's normaliser takes). [m, S]: the
              states observed since the last response, oldest first, one after each executed
              action of that response (so m <= its length), the last row the current state; the
              server replays them through the controller exactly as an in-process run would.
              [S]: the current state only; all actions of the last response count as executed
              and the policy's observation history restarts from this state (inexact when
              n_obs > 1). At an episode's start only the last row is used.
  "prompt"    str, the instruction (openpi's field). Required at an episode's start; a prompt
              that differs from the current one starts a new episode.
  "reset"     bool, optional: True starts a new episode at this observation (openpi-client's
              reset() sends nothing, so robots send this instead).
  "seed"      int >= 0, optional, read at an episode's start: the controller's RNG seed
              (default: the server's --seed).
  "keypoints" {"xyz": float [K, 3] metres (world frame, K <= 256, inside the server's workspace:
              metadata "workspace" [[x, y, z] low, [x, y, z] high]), "labels": [K str]}, the
              robot's keypoint table now, in a fixed order. Labels are required at an episode's
              start (they name the keypoints for reward synthesis) and, when sent later, must
              equal the table's. Steered methods need it or "grounding".
  "grounding" {"views": [{"rgb" uint8 [H, W, 3], "depth" float [H, W] metres (0 = missing),
              "intrinsics" [3, 3], "cam_to_world" [4, 4] (OpenCV frame; grounding/camera.py),
              "segmentation" int [H, W] ids (-1 background), "name"}, ... (<= MAX_VIEWS,
              <= MAX_PIXELS pixels in all)], "labels": {id: object label} (<= MAX_SEGMENT_IDS),
              "objects": [labels, in the table's order] (<= MAX_OBJECTS distinct)}: the
              server grounds the keypoints from these views (keypoints.py) at an episode's start
              and re-grounds them every chunk, instead of "keypoints".
  "image"     uint8 [H, W, 3] (H * W <= MAX_PIXELS), optional: the view a VLM (`--vlm`) reads
              when it writes the
              episode's program and decides stages (draw the keypoint ids on it).
Response:
  "actions"        float32 [n, A], n = metadata "n_action_steps": the rows the controller
                   executes of this chunk, unnormalised (the env's action units), finite and
                   inside the action space (metadata "action_low" / "action_high"; values
                   outside it are clipped, and counted in steering "clipped", or refused
                   with `--actions refuse`).
  "server_timing"  {"infer_ms": float, "prev_total_ms": float (from the second response)}, as
                   openpi's server: compute time of this chunk; the previous request's total.
  "steering"       see Session.steering_state (session.py): episode, steered, stage, lambda, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
from openpi_client import msgpack_numpy

MAX_KEYPOINTS = 256
MAX_PROMPT = 2000
MAX_ELEMENTS = 100_000  # msgpack array / map entries in one frame, all containers together
MAX_STATE_ROWS = 1024  # rows of "state" (a response has n_action_steps rows)
MAX_VIEWS = 8  # grounding views in one observation
MAX_PIXELS = 2 ** 21  # pixels of all grounding views together (~2 Mpx), and of "image"
MAX_OBJECTS = 32  # distinct grounding objects (one mask per object and view)
MAX_SEGMENT_IDS = 1024  # entries of grounding "labels"
FLOAT_KINDS = "f"
ARRAY_KINDS = "biuf"  # never "O" (object arrays from a buffer dereference raw pointers), "V", "c"


class ProtocolError(ValueError):
    """The client sent something this protocol does not accept (the message says what)."""


@dataclass(frozen=True)
class Request:
    states: np.ndarray  # [m, S] float64, oldest first, last = current
    flat: bool  # True: the client sent one state [S] (see the module doc)
    prompt: str | None
    reset: bool
    seed: int | None
    keypoint_xyz: np.ndarray | None  # [K, 3] float64 metres
    keypoint_labels: list[str] | None
    raw: dict  # the decoded observation (for grounding from images)


class _Budget:
    """Counts msgpack list and map entries as they are built; past MAX_ELEMENTS the frame is
    refused (nested lists of numbers decode slowly and take ~30 bytes of memory per entry)."""

    def __init__(self) -> None:
        self.left = MAX_ELEMENTS

    def spend(self, n: int) -> None:
        self.left -= n
        if self.left < 0:
            raise ProtocolError(f"more than {MAX_ELEMENTS} list / map entries in one frame "
                                "(send numbers as numpy arrays)")

    def on_list(self, items: list) -> list:
        self.spend(len(items))
        return items

    def on_map(self, obj: dict) -> Any:
        self.spend(len(obj))
        return _safe_array(obj)


def _safe_array(obj: dict) -> Any:
    """msgpack-numpy's object hook, refusing dtypes and sizes that untrusted input must not set."""
    if b"__ndarray__" in obj or b"__npgeneric__" in obj:
        try:
            dtype = np.dtype(obj[b"dtype"])
        except Exception:
            raise ProtocolError(f"bad array dtype {obj.get(b'dtype')!r}") from None
        if dtype.kind not in ARRAY_KINDS or dtype.fields is not None:
            raise ProtocolError(f"array dtype {dtype} is not accepted (bool, int or float only)")
        if b"__ndarray__" in obj:
            shape, data = obj.get(b"shape"), obj.get(b"data")
            if not (isinstance(shape, list | tuple) and len(shape) <= 8
                    and all(isinstance(n, int) and n >= 0 for n in shape)):
                raise ProtocolError(f"bad array shape {shape!r}")
            if not isinstance(data, bytes) or len(data) != math.prod(shape) * dtype.itemsize:
                raise ProtocolError(f"array data does not match shape {tuple(shape)} of {dtype}")
    return msgpack_numpy.unpack_array(obj)


def decode(frame: bytes) -> dict:
    """One binary frame -> the observation dict, or ProtocolError. CPU-bound (up to ~0.1 s for
    a large frame): the server runs it in a worker thread, off the event loop."""
    budget = _Budget()
    try:
        obj = msgpack.unpackb(frame, object_hook=budget.on_map, list_hook=budget.on_list,
                              max_array_len=MAX_ELEMENTS, max_map_len=MAX_ELEMENTS)
    except ProtocolError:
        raise
    except Exception as e:
        raise ProtocolError(f"not a msgpack-numpy message ({type(e).__name__}: "
                            f"{str(e)[:200]})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"an observation must be a dict, got {type(obj).__name__}")
    return obj


def encode(obj: dict) -> bytes:
    return msgpack_numpy.packb(obj)


def _floats(value: Any, name: str) -> np.ndarray:
    if isinstance(value, list | tuple):
        try:
            value = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ProtocolError(f"{name} must be numbers") from None
    if not isinstance(value, np.ndarray):
        raise ProtocolError(f"{name} must be a float array, got {type(value).__name__}")
    if value.dtype.kind not in FLOAT_KINDS:
        raise ProtocolError(f"{name} must be a floating-point array, got dtype {value.dtype}")
    if not np.isfinite(value).all():
        raise ProtocolError(f"{name} has NaN or infinite values")
    return value.astype(np.float64)


def parse(obs: dict, obs_dim: int) -> Request:
    """Validate one decoded observation (shapes, dtypes, types) -> Request, or ProtocolError."""
    if "state" not in obs:
        raise ProtocolError(f"the observation has no 'state' (keys: {sorted(map(str, obs))[:20]})")
    states = _floats(obs["state"], "state")
    flat = states.ndim == 1
    states = states[None] if flat else states
    if states.ndim != 2 or states.shape[1] != obs_dim or not 0 < len(states) <= MAX_STATE_ROWS:
        raise ProtocolError(f"state must have shape [{obs_dim}] or [m, {obs_dim}] with 0 < m <= "
                            f"{MAX_STATE_ROWS}, got {tuple(np.shape(obs['state']))}")
    prompt = obs.get("prompt")
    if prompt is not None and not (isinstance(prompt, str) and 0 < len(prompt) <= MAX_PROMPT):
        raise ProtocolError(f"prompt must be a non-empty str of at most {MAX_PROMPT} characters")
    reset = obs.get("reset", False)
    if not isinstance(reset, bool | np.bool_):
        raise ProtocolError(f"reset must be a bool, got {type(reset).__name__}")
    seed = obs.get("seed")
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) \
                or not 0 <= int(seed) < 2 ** 63:
            raise ProtocolError(f"seed must be an int in [0, 2**63), got {seed!r}")
        seed = int(seed)
    xyz, labels = None, None
    if obs.get("keypoints") is not None:
        kp = obs["keypoints"]
        if not isinstance(kp, dict) or "xyz" not in kp:
            raise ProtocolError("keypoints must be a dict {'xyz': [K, 3], 'labels': [K str]}")
        xyz = _floats(kp["xyz"], "keypoints xyz")
        if xyz.ndim != 2 or xyz.shape[1] != 3 or not 0 < len(xyz) <= MAX_KEYPOINTS:
            raise ProtocolError(f"keypoints xyz must have shape [K, 3], 0 < K <= "
                                f"{MAX_KEYPOINTS}, got {xyz.shape}")
        labels = kp.get("labels")
        if labels is not None:
            if not (isinstance(labels, list) and len(labels) == len(xyz)
                    and all(isinstance(s, str) and 0 < len(s) <= 200 for s in labels)):
                raise ProtocolError(f"keypoint labels must be {len(xyz)} non-empty str")
            if len(set(labels)) != len(labels):
                raise ProtocolError(f"keypoint labels must be unique, got {labels}")
    return Request(states, flat, prompt, bool(reset), seed, xyz, labels, obs)
