"""One connection's controller state: episodes, the observation replay, the steering state.

A `Session` belongs to one connection and is only ever used by that connection's handler, one
request at a time (a guard raises if that is broken), so no controller, generator or keypoint
table is shared. Episodes are set up as `run_episode` sets them up (same seed, program, runner),
and each state the robot observed goes through `runner.act` as in-process, so the chunks, the
executed-action events and the observation history match an in-process run exactly.

Every request is checked before the episode changes (states the normaliser can take, keypoints
inside the workspace, bounded grounding work) and every chunk after it is sampled: actions that
are not finite never leave (`ActionRefused`; the episode ends and `refused` says why). A
connection that closes calls `cancel()`: its request in flight stops at its next step.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from vls.control import VLSController
from vls.envs.suites import get_suite
from vls.evaluation.episode import target_program
from vls.evaluation.methods import unlearned_prior
from vls.rewards.compiler import CompileError
from vls.rewards.program import compile_program
from vls.rewards.sandbox import RewardProgramError
from vls.serve.config import ActionRefused, Engine
from vls.serve.keypoints import MessageKeypoints, ServerGrounding, grounding_field
from vls.serve.protocol import ProtocolError, Request
from vls.serve.synthesis import image_png, synthesize_program
from vls.training.runner import PolicyRunner
from vls.vlm import VLMError


class Cancelled(Exception):
    """The connection that sent this request has closed; its work stopped."""


class Session:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.runner: PolicyRunner | None = None
        self.instruction: str | None = None
        self.source: MessageKeypoints | ServerGrounding | None = None
        self.program_error: str | None = None
        self.episode = -1  # index of the current episode on this connection
        self.sent = 0  # rows of the last response (actions the robot may have executed since)
        self.image: bytes | None = None  # the latest observation image (PNG), for the VLM
        self.refused: str | None = None  # why the server ended the last episode, if it did
        self.clipped = 0  # action values clipped into the action space in the last response
        self._guard = threading.Lock()
        self._cancelled = threading.Event()

    def cancel(self) -> None:
        """Called from the event loop when the connection closes (any thread may call it)."""
        self._cancelled.set()

    def checkpoint(self) -> None:
        """Raise Cancelled if the connection has closed (between the steps of a request)."""
        if self._cancelled.is_set():
            raise Cancelled("the client closed the connection")

    # -- one request ------------------------------------------------------------------------
    def infer(self, req: Request) -> dict[str, Any]:
        """`{"actions": float32 [n_action_steps, A], "steering": {...}}` for one observation."""
        if not self._guard.acquire(blocking=False):
            raise RuntimeError("a session served two requests at once (one connection only)")
        try:
            self.checkpoint()
            t0 = time.perf_counter()
            self.engine.check_state(req.states, req.flat)
            if req.keypoint_xyz is not None:
                self.engine.check_keypoints(req.keypoint_xyz)
            new = (self.runner is None or req.reset
                   or (req.prompt is not None and req.prompt != self.instruction))
            actions = self._begin(req) if new else self._continue(req)
            try:
                out, self.clipped = self.engine.checked_actions(np.stack(actions))
            except ActionRefused as e:  # the episode ends here; the next request starts one
                where = f"episode {self.episode}"
                if isinstance(self.runner, VLSController):
                    where += f", chunk {self.runner.chunk_index - 1}"
                self.refused = f"{where}: {e}"
                self.runner, self.sent = None, 0
                raise ActionRefused(self.refused) from None
            self.sent = len(out)
            return {"actions": out, "steering": self.steering_state(),
                    "infer_ms": 1000.0 * (time.perf_counter() - t0)}
        finally:
            self._guard.release()

    def _begin(self, req: Request) -> list[np.ndarray]:
        """A new episode whose first state is the request's last row (as run_episode)."""
        e = self.engine
        steered, horizon = e.method.steered, e.ckpt.config.horizon
        if steered and req.prompt is None:
            raise ProtocolError("an episode's first observation needs 'prompt' (the instruction)")
        source: MessageKeypoints | ServerGrounding | None = None
        if steered and req.keypoint_xyz is None:  # RGB-D views: grounded here
            # every grounded keypoint, for the compiler as for a model (episode._reasoning)
            source = ServerGrounding(*grounding_field(req.raw), kinds=("centre", "surface"),
                                     check=e.check_keypoints)
        elif steered:  # everything is validated before the session changes
            labels, xyz = req.keypoint_labels, req.keypoint_xyz
            if labels is None:
                raise ProtocolError("an episode's first observation needs keypoint 'labels'")
            source = MessageKeypoints(labels, xyz)
        seed = e.config.seed if req.seed is None else req.seed
        program = fallback = error = manager = None
        image = image_png(req.raw.get("image"))
        self.checkpoint()
        if source is not None:
            try:
                program, fallback = synthesize_program(
                    e.vlm, req.prompt, source.table(), horizon, image,
                    get_suite(e.config.suite).compiler_frame())
                if e.method.program == "target":
                    program = target_program(program, horizon)
            except (CompileError, RewardProgramError, VLMError) as err:
                error = str(err)  # e.g. a replay folder without this request: run unsteered
        self.checkpoint()
        self.image = image
        if program is not None:
            prior = unlearned_prior(e.ckpt, e.method.controller.steer_eta) \
                if e.method.prior else None
            if e.vlm is not None and e.method.program == "stages":
                from vls.vlm import VLMStageManager

                manager = VLMStageManager(e.vlm, image=lambda: self.image)
            runner: PolicyRunner = VLSController(
                e.ckpt, e.method.steering, e.space, e.method.controller, manager=manager,
                seed=seed, prior=prior, tcp_offset=e.tcp_offset)
            runner.begin(program, source, fallback=fallback, seed=seed)
        else:
            runner = PolicyRunner(e.ckpt, seed)
            runner.reset(seed)
        runner.set_instruction(req.prompt)  # what a language-conditioned policy reads
        self.runner, self.source, self.program_error = runner, source, error
        self.instruction, self.episode, self.refused = req.prompt, self.episode + 1, None
        return self._chunk(req.states[-1])

    def _continue(self, req: Request) -> list[np.ndarray]:
        """Replay the states observed since the last response, then the next chunk."""
        runner = self.runner
        if not req.flat and len(req.states) > self.sent:
            raise ProtocolError(f"state has {len(req.states)} rows, but the last response had "
                                f"{self.sent} actions (one row per executed action)")
        image = image_png(req.raw["image"]) if "image" in req.raw else self.image
        if isinstance(self.source, ServerGrounding):
            frames, id_labels, _ = grounding_field(req.raw)
            self.source.update(frames, id_labels)
        elif self.source is not None:
            if req.keypoint_xyz is None:
                raise ProtocolError("this episode's keypoints come in 'keypoints'; send them")
            labels, xyz = req.keypoint_labels, req.keypoint_xyz
            self.source.check(labels, xyz)
            self.source.update(xyz)
        self.checkpoint()
        self.image = image
        if req.flat:  # all of the last response executed; the history restarts here
            if isinstance(runner, VLSController):
                runner.executed.extend(runner.queue)
            runner.history.clear()
        else:
            for row in req.states[:-1]:  # pops the queued actions the robot executed
                runner.act(row)
        runner.queue.clear()  # rows the robot did not execute are dropped
        return self._chunk(req.states[-1])

    def _chunk(self, state: np.ndarray) -> list[np.ndarray]:
        runner = self.runner
        first = runner.act(state)  # the queue is empty: a new chunk is sampled
        return [first, *runner.queue]

    # -- what the response says -------------------------------------------------------------
    def steering_state(self) -> dict[str, Any]:
        """`episode` (index on this connection), `instruction`, `steered`, `program_error`,
        `clipped` (action values of this response clipped into the action space), and
        for steered chunks the controller's row: `chunk`, `stage` (0-based, when the chunk was
        sampled), `stage_name`, `stages`, `lambda` (the guidance strength used), `reward` (the
        chosen particle's R_s in [0, 1], NaN when the program failed), `next_stage`,
        `next_lambda` (after the feedback) and `events` (trigger / execution events)."""
        out: dict[str, Any] = {"episode": self.episode, "instruction": self.instruction,
                               "method": self.engine.method.name, "program_error":
                               self.program_error, "steered": False, "clipped": self.clipped}
        runner = self.runner
        if isinstance(runner, VLSController) and runner.trace:
            row = runner.trace[-1]
            out.update(steered=True, chunk=row["chunk"], stage=row["stage"],
                       stage_name=row["stage_name"], stages=len(runner.program.stages),
                       reward=float(row["reward"]), next_stage=row["next_stage"],
                       next_lambda=float(row["next_lambda"]), events=list(row["events"]),
                       **{"lambda": float(row["lambda"])})
        return out


def warm_up(engine: Engine) -> float:
    """Sample one steered chunk on a dummy state (torch's first-call costs, the reward checker's
    start-up) so the first robot does not wait for them; seconds taken. Touches no session."""
    t0 = time.perf_counter()
    c, m = engine.ckpt.config, engine.method
    program = compile_program({"task": "warm-up", "keypoints": [
        {"id": 0, "label": "target", "xyz": [0.0, 0.6, 0.1]}], "stages": [
        {"name": "reach", "source": "def reward(traj, kp):\n"
                                    "    return reach(traj, kp[0], scale=0.05)\n"}]}, c.horizon)
    runner = VLSController(engine.ckpt, m.steering, engine.space, m.controller,
                           tcp_offset=engine.tcp_offset)
    runner.begin(program, MessageKeypoints(["target"], np.array([[0.0, 0.6, 0.1]])))
    runner.act(np.zeros(c.obs_dim, dtype=np.float32))
    return time.perf_counter() - t0
