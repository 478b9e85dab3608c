"""Decoding and validation of untrusted observations (no server)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from openpi_client import msgpack_numpy

from vls.serve.protocol import ProtocolError, decode, encode, parse

S = 41


def ok_obs(**extra) -> dict:
    return {"state": np.zeros(S), "prompt": "pick up the red block",
            "keypoints": {"labels": ["a", "b"], "xyz": np.zeros((2, 3))}, **extra}


def test_a_valid_observation_round_trips_through_openpi_packing():
    frame = msgpack_numpy.Packer().pack(ok_obs(seed=np.int64(3), reset=True))
    req = parse(decode(frame), S)
    assert req.states.shape == (1, S) and req.flat and req.seed == 3 and req.reset
    assert req.keypoint_labels == ["a", "b"] and req.keypoint_xyz.shape == (2, 3)
    assert req.prompt == "pick up the red block"
    many = parse(decode(encode(ok_obs(state=np.ones((3, S), np.float32)))), S)
    assert many.states.shape == (3, S) and not many.flat and many.states.dtype == np.float64


@pytest.mark.parametrize("frame, message", [
    (b"\xc1garbage", "not a msgpack-numpy message"),
    (msgpack.packb([1, 2, 3]), "must be a dict"),
    (b"\x91" * 5000 + b"\x90", "not a msgpack-numpy message"),  # nesting too deep
    (msgpack.packb({b"__ndarray__": True, b"data": b"\x00" * 8, b"dtype": "|O",
                    b"shape": [1]}), "dtype object is not accepted"),
    (msgpack.packb({b"__ndarray__": True, b"data": b"\x00" * 8, b"dtype": "<f8",
                    b"shape": [1000, 1000]}), "does not match shape"),
    (msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": "nonsense",
                    b"shape": [0]}), "bad array dtype"),
    (msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": "<f8",
                    b"shape": [-1]}), "bad array shape"),
])
def test_bad_frames_raise_protocol_errors(frame, message):
    with pytest.raises(ProtocolError, match=message):
        decode(frame)


@pytest.mark.parametrize("obs, message", [
    ({"prompt": "x"}, "has no 'state'"),
    (ok_obs(state=np.zeros(S - 1)), r"state must have shape \[41\]"),
    (ok_obs(state=np.zeros((2, 3, S))), "state must have shape"),
    (ok_obs(state=np.zeros(S, dtype=np.int64)), "floating-point array, got dtype int64"),
    (ok_obs(state="hello"), "state must be a float array"),
    (ok_obs(state=np.full(S, np.nan)), "NaN or infinite"),
    (ok_obs(prompt=""), "prompt must be a non-empty str"),
    (ok_obs(prompt=b"bytes"), "prompt must be a non-empty str"),
    (ok_obs(reset="yes"), "reset must be a bool"),
    (ok_obs(seed=-1), "seed must be an int"),
    (ok_obs(seed=1.5), "seed must be an int"),
    (ok_obs(keypoints=[1, 2]), "keypoints must be a dict"),
    (ok_obs(keypoints={"xyz": np.zeros((2, 2))}), r"shape \[K, 3\]"),
    (ok_obs(keypoints={"xyz": np.zeros((2, 3)), "labels": ["a"]}), "labels must be 2"),
    (ok_obs(keypoints={"xyz": np.zeros((2, 3)), "labels": ["a", "a"]}), "must be unique"),
])
def test_invalid_observations_say_what_is_wrong(obs, message):
    with pytest.raises(ProtocolError, match=message):
        parse(obs, S)


def test_a_frame_s_list_and_map_entries_are_capped_in_all():
    # 3000 lists of 41 numbers: each list is small, together 123 000 entries (> MAX_ELEMENTS);
    # nested lists decode slowly, so the frame is refused while it is being decoded
    frame = msgpack.packb({"state": [[0.0] * S] * 3000})
    with pytest.raises(ProtocolError, match="more than 100000 list / map entries"):
        decode(frame)
    assert decode(msgpack.packb({"state": [[0.0] * S] * 8}))["state"][7] == [0.0] * S
    with pytest.raises(ProtocolError, match="0 < m <= 1024"):
        parse(ok_obs(state=np.zeros((1025, S))), S)
