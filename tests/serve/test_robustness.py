"""Untrusted clients: malformed frames, disconnects, slow and idle clients, too many clients.
After each, the server must still serve a well-behaved client correctly."""

from __future__ import annotations

import dataclasses
import socket
import time
import urllib.request

import msgpack
import numpy as np
import pytest
from openpi_client import msgpack_numpy
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect as ws_connect

from tests.serve.conftest import reference
from vls.control import StateKeypoints
from vls.envs.tabletop.env import TabletopEnv
from vls.serve import BackgroundServer, PolicyServer, encode
from vls.serve.robot import close, connect, keypoint_field, run_robot_episode

OBJECT_ARRAY = {b"__ndarray__": True, b"data": b"\x01" * 64, b"dtype": "|O", b"shape": [8]}


def _still_correct(port: int) -> None:
    policy = connect(f"ws://127.0.0.1:{port}")
    got = run_robot_episode(policy, "tabletop", "lift-red", "position", 3, max_steps=16)
    close(policy)
    assert np.array_equal(got["actions"], reference("lift-red", "position", 3, 24)
                          ["actions"][:16])


def _eventually(check, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not check() and time.monotonic() < end:
        time.sleep(0.05)
    assert check()


@pytest.mark.parametrize("obs, message", [
    ({"prompt": "pick up the red block"}, "the observation has no 'state'"),
    ({"state": np.zeros(40), "prompt": "x"}, r"state must have shape \[41\]"),
    ({"state": np.zeros(41, np.int32), "prompt": "x"},
     "state must be a floating-point array, got dtype int32"),
])
def test_invalid_observations_raise_in_the_openpi_client(server, obs, message):
    _, port = server
    policy = connect(f"ws://127.0.0.1:{port}")
    with pytest.raises(RuntimeError, match="Error in inference server:\nvls serve: invalid "
                                           "observation: " + message):
        policy.infer(obs)
    with pytest.raises(ConnectionClosed):  # the server closed this connection after saying why
        policy.infer(obs)
    close(policy)


@pytest.mark.parametrize("frame, code, message", [
    (b"\xc1 not msgpack", 1008, "not a msgpack-numpy message"),
    (msgpack.packb({"state": OBJECT_ARRAY, "prompt": "x"}), 1008, "dtype object"),
    ("a text frame", 1003, "expected a binary msgpack-numpy frame"),
])
def test_malformed_frames_close_only_their_connection(server, frame, code, message):
    _, port = server
    with ws_connect(f"ws://127.0.0.1:{port}", max_size=None) as ws:
        assert msgpack.unpackb(ws.recv())["server"] == "vls"
        ws.send(frame)
        reply = ws.recv()
        assert isinstance(reply, str) and message in reply
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv()
        assert closed.value.rcvd.code == code
    _still_correct(port)


def test_clients_that_leave_mid_episode_are_cleaned_up(engine):
    # a server of its own: the shared one's count also moves when an earlier test's client is
    # garbage-collected, which made this test flaky
    srv = PolicyServer(engine)
    with BackgroundServer(srv) as port:
        base = srv.clients
        policy = connect(f"ws://127.0.0.1:{port}")
        run_robot_episode(policy, "tabletop", "lift-red", "none", 0, max_steps=8)
        close(policy)  # after one chunk
        with ws_connect(f"ws://127.0.0.1:{port}") as ws:  # sends a request, leaves unread
            ws.recv()
            ws.send(encode({"state": np.zeros(41), "prompt": "pick up the red block",
                            "keypoints": {"labels": ["a"], "xyz": np.zeros((1, 3))}}))
        _eventually(lambda: srv.clients == base)
        served = srv.served
        _still_correct(port)
        _eventually(lambda: srv.served == served + 2)
        _eventually(lambda: srv.clients == base)


def test_slow_and_silent_clients_do_not_hold_up_others(server):
    _, port = server
    raw = socket.create_connection(("127.0.0.1", port))  # never finishes the handshake
    with ws_connect(f"ws://127.0.0.1:{port}") as silent:
        silent.recv()
        _still_correct(port)  # while both wait
        # the silent client speaks late and is served as if it had not waited
        ref = reference("lift-red", "position", 3, 24)
        env = TabletopEnv("lift-red", "position")
        obs, info = env.reset(seed=3)
        source = StateKeypoints(env)
        source.table()
        silent.send(encode({"state": obs[None], "prompt": info["instruction"], "reset": True,
                            "seed": 3, "keypoints": keypoint_field(source)}))
        reply = msgpack_numpy.unpackb(silent.recv())
        assert np.array_equal(reply["actions"], ref["actions"][:8])
    raw.close()


def test_idle_and_surplus_connections_are_refused_or_closed(engine):
    # idle timeout long enough that the surplus client's refusal comes first on a loaded machine
    config = dataclasses.replace(engine.config, idle_timeout_s=4.0, max_clients=1,
                                 max_message_bytes=4096)
    srv = PolicyServer(dataclasses.replace(engine, config=config))
    with BackgroundServer(srv) as port:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as health:
            assert health.status == 200
        with ws_connect(f"ws://127.0.0.1:{port}") as first:
            first.recv()
            with pytest.raises(InvalidStatus) as refused:
                ws_connect(f"ws://127.0.0.1:{port}", open_timeout=10)
            assert refused.value.response.status_code == 503
            with pytest.raises(ConnectionClosed) as closed:
                first.recv(timeout=30)
            assert closed.value.rcvd.code == 1000 and closed.value.rcvd.reason == "idle timeout"
        with ws_connect(f"ws://127.0.0.1:{port}", open_timeout=10) as big:
            big.recv()
            big.send(encode({"state": np.zeros((100, 41))}))  # 32 kB > 4 kB
            with pytest.raises(ConnectionClosed) as closed:
                big.recv(timeout=10)
            assert closed.value.rcvd.code == 1009  # message too big
