"""The guards of issue 24, one test each (loopback only, bounded in time): what leaves the server
(finite actions inside the action space), what a request may cost (states, keypoints, grounding
work, frames queued, the event loop), clients that leave, browsers, and what errors reveal.
Each test fails when its guard is removed."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
import torch
from openpi_client import msgpack_numpy
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect as ws_connect

from tests.serve.conftest import lift_red_views
from vls.control import StateKeypoints
from vls.envs.tabletop.env import TabletopEnv
from vls.serve import BackgroundServer, PolicyServer, ProtocolError, Session, encode, parse
from vls.serve import keypoints as kp_module
from vls.serve import server as server_module
from vls.serve import session as session_module
from vls.serve.config import ActionRefused, ServeConfig
from vls.serve.keypoints import grounding_field
from vls.serve.robot import close, connect, keypoint_field
from vls.training.runner import PolicyRunner

S = 41
UNCOMPILABLE = "dance a little jig"  # the compiler refuses it: the episode runs unsteered


@pytest.fixture(scope="module")
def episode():
    env = TabletopEnv("lift-red")
    obs, info = env.reset(seed=0)
    source = StateKeypoints(env)
    source.table()
    return obs, keypoint_field(source), info["instruction"]


def _eventually(check, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while not check() and time.monotonic() < end:
        time.sleep(0.02)
    return bool(check())


def _with(engine, **config):
    return dataclasses.replace(engine, config=dataclasses.replace(engine.config, **config))


def _chunk_of(monkeypatch, value: float) -> None:
    """Unsteered chunks become `value` everywhere (normalised units)."""
    def sample(self, condition):
        return torch.full((self.cfg.horizon, self.cfg.action_dim), value)

    monkeypatch.setattr(PolicyRunner, "sample_chunk", sample)


# -- what leaves the server -------------------------------------------------------------------
@pytest.mark.parametrize("value", [1e20, 1e38])
def test_states_the_normaliser_cannot_take_are_refused_naming_the_field(engine, episode, value):
    obs, kp, _ = episode
    state = obs.copy()
    state[7] = value
    with pytest.raises(ProtocolError, match=rf"state\[7\] = {value:.6g}".replace("+", r"\+")):
        Session(engine).infer(parse({"state": state, "prompt": UNCOMPILABLE, "keypoints": kp},
                                    S))
    rows = np.stack([obs, state])
    with pytest.raises(ProtocolError, match=r"state\[1, 7\] .* outside the range the policy's "
                                            "normaliser takes"):
        Session(engine).infer(parse({"state": rows, "prompt": UNCOMPILABLE, "keypoints": kp}, S))


def test_non_finite_actions_never_leave_the_server(engine, server, episode, monkeypatch):
    obs, kp, _ = episode
    _chunk_of(monkeypatch, float("nan"))
    session = Session(engine)
    with pytest.raises(ActionRefused, match=r"episode 0: the chunk's actions are not finite "
                                            r"\(rows \[0, 1, 2, 3, 4, 5, 6, 7\] of 8\)"):
        session.infer(parse({"state": obs, "prompt": UNCOMPILABLE, "keypoints": kp}, S))
    assert session.runner is None and "not finite" in session.refused  # the episode ended
    _, port = server
    policy = connect(f"ws://127.0.0.1:{port}")
    with pytest.raises(RuntimeError, match="vls serve: actions refused, episode 0: the chunk's "
                                           "actions are not finite"):
        policy.infer({"state": obs, "prompt": UNCOMPILABLE, "keypoints": kp})
    close(policy)
    monkeypatch.undo()
    out = session.infer(parse({"state": obs, "prompt": UNCOMPILABLE, "keypoints": kp}, S))
    assert out["steering"]["episode"] == 1 and np.isfinite(out["actions"]).all()


def test_actions_outside_the_action_space_are_clipped_or_refused(engine, episode, monkeypatch):
    obs, kp, _ = episode
    _chunk_of(monkeypatch, 3.0)  # unnormalised: 3.0 on the tabletop's [-1, 1] actions
    out = Session(engine).infer(parse({"state": obs, "prompt": UNCOMPILABLE, "keypoints": kp},
                                      S))
    assert engine.action_bounds == ((-1.0,) * 4, (1.0,) * 4)
    assert np.array_equal(out["actions"], np.ones((8, 4), np.float32))
    assert out["steering"]["clipped"] == 32
    with pytest.raises(ActionRefused, match="32 action values lie outside the action space"):
        Session(_with(engine, actions="refuse")).infer(
            parse({"state": obs, "prompt": UNCOMPILABLE, "keypoints": kp}, S))


# -- what a request may cost ------------------------------------------------------------------
def test_keypoints_outside_the_workspace_are_refused(engine, episode):
    obs, kp, instruction = episode
    far = {**kp, "xyz": kp["xyz"].copy()}
    far["xyz"][1, 0] = 50.0  # 50 m away
    with pytest.raises(ProtocolError, match=r"keypoints xyz\[1\] = \[50\.0, .* outside the "
                                            r"server's workspace"):
        Session(engine).infer(parse({"state": obs, "prompt": instruction, "keypoints": far}, S))
    session = Session(engine)
    session.infer(parse({"state": obs, "prompt": instruction, "keypoints": kp}, S))
    with pytest.raises(ProtocolError, match="outside the server's workspace"):
        session.infer(parse({"state": obs, "keypoints": far}, S))
    assert session.runner.chunk_index == 1 and len(session.runner.queue) == 7  # unchanged
    wide = dataclasses.replace(engine, workspace=((-100.0,) * 3, (100.0,) * 3))  # --workspace
    Session(wide).infer(parse({"state": obs, "prompt": instruction, "keypoints": far}, S))

    obs, info, payload = lift_red_views()
    moved = dict(payload["views"][0])
    moved["cam_to_world"] = moved["cam_to_world"].copy()
    moved["cam_to_world"][0, 3] += 50.0  # a camera pose 50 m off: every keypoint moves with it
    with pytest.raises(ProtocolError, match=r"grounded keypoint\[0\] .* outside the server's "
                                            "workspace"):
        Session(engine).infer(parse({"state": obs, "prompt": info["instruction"],
                                     "grounding": {**payload, "views": [moved]}}, S))


def test_grounding_work_is_bounded_before_it_starts(monkeypatch):
    _, _, payload = lift_red_views(("front", "side"))
    many = {"grounding": {**payload, "objects": payload["objects"] * 300}}  # 3600 entries
    _, _, objects = grounding_field(many)
    assert objects == payload["objects"]  # duplicates merged: one mask per object and view
    distinct = {**payload, "objects": [f"object {i}" for i in range(kp_module.MAX_OBJECTS + 1)]}
    with pytest.raises(ProtocolError, match="33 distinct labels; at most 32"):
        grounding_field({"grounding": distinct})
    ids = {**payload, "labels": {str(i): "red cube" for i in range(kp_module.MAX_SEGMENT_IDS + 1)}}
    with pytest.raises(ProtocolError, match="1025 ids; at most 1024"):
        grounding_field({"grounding": ids})
    views = {**payload, "views": payload["views"] * 5}
    with pytest.raises(ProtocolError, match="list of 1-8 views"):
        grounding_field({"grounding": views})
    monkeypatch.setattr(kp_module, "MAX_PIXELS", 224 * 224)  # two 224 x 224 views are twice that
    with pytest.raises(ProtocolError, match="100352 pixels in all; at most 50176"):
        grounding_field({"grounding": payload})


def test_decoding_runs_off_the_event_loop(engine, episode, monkeypatch):
    obs, kp, instruction = episode
    entered, release = threading.Event(), threading.Event()
    decode = server_module.decode

    def slow_decode(frame):  # a frame that takes long to decode (e.g. 16 MiB of nested lists)
        entered.set()
        release.wait(30)
        return decode(frame)

    monkeypatch.setattr(server_module, "decode", slow_decode)
    srv = PolicyServer(engine)
    with BackgroundServer(srv) as port, ws_connect(f"ws://127.0.0.1:{port}") as slow:
        slow.recv()
        slow.send(encode({"state": obs, "prompt": instruction, "keypoints": kp}))
        try:
            assert entered.wait(20)
            # while that frame decodes, others still connect (the loop is free)
            with ws_connect(f"ws://127.0.0.1:{port}", open_timeout=10) as other:
                assert msgpack_numpy.unpackb(other.recv(timeout=10))["server"] == "vls"
        finally:
            release.set()
        assert msgpack_numpy.unpackb(slow.recv(timeout=60))["actions"].shape == (8, 4)


@pytest.fixture()
def blocked_synthesis(monkeypatch):
    """Requests stop inside reward synthesis (after grounding, before sampling) until
    `release` is set; `entered` is set when one gets there. Counts sampled chunks."""
    entered, release = threading.Event(), threading.Event()
    synthesize = session_module.synthesize_program
    sampled: list[int] = []

    def blocked(*args, **kwargs):
        entered.set()
        release.wait(30)
        return synthesize(*args, **kwargs)

    def counted(self, state):
        sampled.append(1)
        return act(self, state)

    act = PolicyRunner.act
    monkeypatch.setattr(session_module, "synthesize_program", blocked)
    monkeypatch.setattr(PolicyRunner, "act", counted)
    yield entered, release, sampled
    release.set()


def test_a_client_that_leaves_frees_its_slot_and_cancels_its_work(engine, episode,
                                                                  blocked_synthesis,
                                                                  monkeypatch):
    obs, kp, instruction = episode
    entered, release, sampled = blocked_synthesis
    outcomes: list[str] = []
    infer = Session.infer

    def recorded(self, req):
        try:
            out = infer(self, req)
        except BaseException as e:
            outcomes.append(type(e).__name__)
            raise
        outcomes.append("ok")
        return out

    monkeypatch.setattr(Session, "infer", recorded)
    srv = PolicyServer(dataclasses.replace(engine, config=dataclasses.replace(
        engine.config, max_clients=1)))
    with BackgroundServer(srv) as port:
        with ws_connect(f"ws://127.0.0.1:{port}") as leaving:
            leaving.recv()
            leaving.send(encode({"state": obs, "prompt": instruction, "keypoints": kp}))
            assert entered.wait(20)
        # its request is still inside synthesis, yet the slot is free for the next client
        assert _eventually(lambda: srv.clients == 0, 10) and srv.cancelled == 1
        with ws_connect(f"ws://127.0.0.1:{port}", open_timeout=10) as next_client:
            assert msgpack_numpy.unpackb(next_client.recv(timeout=10))["server"] == "vls"
        release.set()
        assert _eventually(lambda: outcomes, 20)
        assert outcomes == ["Cancelled"] and sampled == []  # stopped before sampling


def test_frames_pipelined_by_one_client_are_not_buffered_without_bound(engine, episode,
                                                                      blocked_synthesis):
    obs, kp, instruction = episode
    entered, release, _ = blocked_synthesis
    srv = PolicyServer(engine)
    queued: list[int] = []
    with BackgroundServer(srv) as port, ws_connect(f"ws://127.0.0.1:{port}",
                                                   close_timeout=5) as greedy:
        greedy.recv()
        greedy.send(encode({"state": obs, "prompt": instruction, "keypoints": kp}))
        assert entered.wait(20)
        pad = encode({"pad": np.zeros(2 ** 20, np.uint8)})  # 1 MiB frames, never read

        def pipeline() -> None:
            try:
                for _ in range(12):
                    greedy.send(pad)
            except (ConnectionClosed, OSError):
                pass

        sender = threading.Thread(target=pipeline, daemon=True)
        sender.start()
        conn = next(iter(srv.ws_server.connections))
        end = time.monotonic() + 3.0
        while time.monotonic() < end and max(queued, default=0) <= engine.config.max_queue + 1:
            queued.append(len(conn.recv_messages.frames))  # websockets' frame buffer
            time.sleep(0.01)
        release.set()
    assert engine.config.max_queue == 2
    assert 1 <= max(queued) <= engine.config.max_queue + 1  # the rest waits in TCP, unread


# -- browsers and what errors say -------------------------------------------------------------
def test_browser_origins_are_refused_unless_allowed(engine, server):
    _, port = server
    with pytest.raises(InvalidStatus) as refused:
        ws_connect(f"ws://127.0.0.1:{port}", origin="https://evil.example", open_timeout=10)
    assert refused.value.response.status_code == 403
    srv = PolicyServer(_with(engine, allowed_origins=("https://console.example",)))
    with BackgroundServer(srv) as port:
        with ws_connect(f"ws://127.0.0.1:{port}", origin="https://console.example") as ws:
            assert msgpack_numpy.unpackb(ws.recv(timeout=10))["server"] == "vls"
        with pytest.raises(InvalidStatus):
            ws_connect(f"ws://127.0.0.1:{port}", origin="https://evil.example", open_timeout=10)
        with ws_connect(f"ws://127.0.0.1:{port}") as robot:  # no Origin: not a browser
            robot.recv(timeout=10)


def test_internal_errors_send_a_request_id_not_a_traceback(server, episode, monkeypatch, caplog):
    obs, kp, instruction = episode

    def broken(self, req):
        raise RuntimeError("boom in /opt/secret/site-packages/vls")

    monkeypatch.setattr(Session, "infer", broken)
    _, port = server
    policy = connect(f"ws://127.0.0.1:{port}")
    with pytest.raises(RuntimeError) as err:
        policy.infer({"state": obs, "prompt": instruction, "keypoints": kp})
    close(policy)
    text = str(err.value)
    assert "vls serve: internal error (the server's log has the details) [request " in text
    assert "Traceback" not in text and "secret" not in text and "boom" not in text
    rid = text.rsplit("[request ", 1)[1].rstrip("]")
    logged = [r for r in caplog.records if r.getMessage() == f"request {rid} failed"]
    assert logged and "boom in /opt/secret" in str(logged[0].exc_info[1])


def test_defaults_close_idle_connections_within_a_minute():
    config = ServeConfig("tabletop-play-diffusion")
    assert config.idle_timeout_s == 60.0 and config.max_queue == 2
    assert config.allowed_origins == () and config.actions == "clip"
