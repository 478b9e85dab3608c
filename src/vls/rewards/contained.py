"""Run reward source on dummy inputs in a separate, time- and memory-bounded process.

`check_behaviour(source, keypoints, horizon, particles)` sends the source to a long-lived checker
process (started once, so a check costs milliseconds) whose address space is capped; it builds the
sandboxed function there and checks, on dummy trajectories around the keypoints, at B = 4 and at
the steering's particle count and at the policy's horizon, that it returns shape [B], finite,
within [0, 1], is differentiable in the path with a nonzero gradient somewhere, and is
deterministic. (The run-time bounds of `vls.rewards.runtime` hold at every size regardless; these
checks tell a model early that its program fails where it will run.) A hang is killed after
`timeout_s` (the checker restarts on the next call); a memory bomb fails inside the checker's
cap. Either way the calling process survives and gets a `RewardProgramError` saying what
happened.
"""

from __future__ import annotations

import json
import os
import resource
import select
import subprocess
import sys
import threading

import torch

from vls.rewards.runtime import SandboxedFunction
from vls.rewards.sandbox import RewardProgramError

TIMEOUT_S = 5.0
MEMORY_MB = 1024
BATCH = 4
TOLERANCE = 1e-5

def dummy_inputs(keypoints: torch.Tensor, horizon: int, seed: int, batch: int = BATCH
                 ) -> tuple[torch.Tensor, ...]:
    """Paths `[B, T + 1, 3]` that start near the scene and end near each keypoint in turn."""
    g = torch.Generator().manual_seed(seed)
    kp = keypoints.double()
    center = kp.mean(dim=0) if len(kp) else torch.zeros(3, dtype=torch.float64)
    start = center + 0.1 * torch.randn(batch, 3, generator=g, dtype=torch.float64)
    end = kp[seed % len(kp)] if len(kp) else center
    end = end + 0.02 * torch.randn(batch, 3, generator=g, dtype=torch.float64)
    w = torch.linspace(0, 1, horizon + 1, dtype=torch.float64)[None, :, None]
    wobble = 0.005 * torch.randn(batch, horizon + 1, 3, generator=g, dtype=torch.float64)
    path = (1 - w) * start[:, None] + w * end[:, None] + wobble
    grip = torch.rand(batch, horizon, generator=g, dtype=torch.float64) * 2 - 1
    return path.float(), grip.float()


def _reward_line(e: BaseException) -> str:
    """'line N: ' of the innermost frame of the reward source in e's traceback, or ''."""
    line, tb = None, e.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == "<reward>":
            line = tb.tb_lineno
        tb = tb.tb_next
    return f"line {line}: " if line else ""


def behaviour_errors(fn: SandboxedFunction, keypoints: torch.Tensor, horizon: int,
                     particles: int = BATCH) -> str | None:
    """The first failed check as a sentence, or None when all pass (runs in the caller)."""
    kp = keypoints.float()
    any_grad = False
    seeds = range(max(2, min(len(kp), 6)))
    for seed, batch in [(s, BATCH) for s in seeds] + [(s, particles) for s in seeds[:2]
                                                      if particles != BATCH]:
        path, grip = dummy_inputs(kp, horizon, seed, batch)
        path = path.requires_grad_(True)
        try:
            r = fn(path, kp, grip)
            again = fn(path.detach().clone(), kp.clone(), grip.clone())
        except RewardProgramError as e:
            return str(e)
        except MemoryError:
            return "the reward ran out of memory (the sandbox caps it)"
        except RecursionError:
            return "the reward recursed too deeply"
        except Exception as e:
            if "allocate" in str(e):
                return "the reward ran out of memory (the sandbox caps it)"
            return f"{_reward_line(e)}the reward raised {type(e).__name__}: {str(e)[:300]}"
        if not isinstance(r, torch.Tensor):
            return f"the reward must return a tensor of shape [B], got {type(r).__name__}"
        if tuple(r.shape) != (batch,):
            return (f"the reward must return shape [B] = [{batch}] (one value per trajectory), "
                    f"got {tuple(r.shape)}")
        if not r.is_floating_point():
            return f"the reward must be a float tensor, got {r.dtype}"
        if not torch.isfinite(r).all():
            return "the reward is NaN or infinite on a test trajectory"
        if (r < -TOLERANCE).any() or (r > 1 + TOLERANCE).any():
            lo, hi = float(r.min()), float(r.max())
            return (f"the reward must lie in [0, 1] (1 = satisfied), got values in "
                    f"[{lo:.3g}, {hi:.3g}]; map a raw cost c >= 0 with squash(c, scale) or "
                    "exp(-c / scale)")
        if not (isinstance(again, torch.Tensor) and again.shape == r.shape
                and torch.equal(again.detach(), r.detach())):
            return "the reward is not deterministic: two calls on the same input differ"
        if not r.requires_grad:
            return ("the reward is not differentiable with respect to the trajectory "
                    "(it must be computed from `traj` with torch operations)")
        (g,) = torch.autograd.grad(r.sum(), path, allow_unused=True)
        if g is not None and not torch.isfinite(g).all():
            return "the reward's gradient is NaN or infinite on a test trajectory"
        any_grad = any_grad or (g is not None and bool((g != 0).any()))
    if not any_grad:
        return "the reward's gradient is zero on every test trajectory: it cannot steer"
    return None


class _Worker:
    """One long-lived checker process (`python -m vls.rewards.contained`), restarted when it is
    killed for a time-out or dies; requests and answers are JSON lines over its stdin / stdout."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.lock = threading.Lock()

    def _start(self, memory_mb: int) -> subprocess.Popen:
        env = dict(os.environ, VLS_SANDBOX_MEMORY_MB=str(memory_mb), OMP_NUM_THREADS="1")
        return subprocess.Popen([sys.executable, "-m", "vls.rewards.contained"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, env=env, text=True, bufsize=1)

    def ask(self, request: dict, timeout_s: float, memory_mb: int) -> str | None:
        with self.lock:
            if self.proc is None or self.proc.poll() is not None:
                self.proc = self._start(memory_mb)
                ready = self._readline(timeout_s + STARTUP_S)
                if ready != "ready":
                    code = self.proc.poll()
                    self._kill()
                    said = "no answer in time" if ready is None else f"it said {ready[:200]!r}"
                    raise RewardProgramError("the sandbox's check process failed to start ("
                                             f"exit code {code}, {said})")
            assert self.proc.stdin is not None
            try:
                self.proc.stdin.write(json.dumps(request) + "\n")
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError):
                self._kill()
                raise RewardProgramError("the check process died: memory limit or a crash"
                                         ) from None
            line = self._readline(timeout_s)
            if line is None:
                died = self.proc.poll() is not None
                self._kill()
                if died:
                    return "the check process died: memory limit exceeded or a crash"
                return (f"the reward did not finish within {timeout_s:g} s on a test trajectory "
                        "(a loop that is too long, or a hang)")
            return json.loads(line)["error"]

    def _readline(self, timeout_s: float) -> str | None:
        assert self.proc is not None and self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        if not ready:
            return None
        line = self.proc.stdout.readline()
        return line.strip() if line else None

    def _kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


_WORKER = _Worker()
# s the checker may take to start (import torch) before it counts as failed: it runs our own
# code, not the program, so waiting is safe. 60 s ran out on a busy 2-core machine (a CI run
# with Ray workers beside two evaluation workers), and the episode lost its program
STARTUP_S = 180.0


def check_behaviour(source: str, keypoints: torch.Tensor, horizon: int, particles: int = BATCH,
                    timeout_s: float = TIMEOUT_S, memory_mb: int = MEMORY_MB) -> None:
    """Raise RewardProgramError unless the source passes every behavioural check, at B = 4 and
    at B = `particles`, over paths of `horizon` steps."""
    request = {"source": source, "keypoints": keypoints.tolist(), "horizon": int(horizon),
               "particles": int(particles)}
    error = _WORKER.ask(request, timeout_s, memory_mb)
    if error:
        raise RewardProgramError(error)


def _serve() -> None:
    """The worker's loop: cap memory, then answer one check per input line."""
    memory_mb = int(os.environ.get("VLS_SANDBOX_MEMORY_MB", MEMORY_MB))
    with open("/proc/self/statm") as f:  # pages of virtual memory in use now
        used = int(f.read().split()[0]) * resource.getpagesize()
    limit = used + memory_mb * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    torch.set_num_threads(1)
    out = sys.stdout
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 -- reward code must not write answers
    out.write("ready\n")
    out.flush()
    for line in sys.stdin:
        try:
            req = json.loads(line)
            kp = torch.tensor(req["keypoints"], dtype=torch.float32).reshape(-1, 3)
            error = behaviour_errors(SandboxedFunction(req["source"]), kp, req["horizon"],
                                     req.get("particles", BATCH))
        except RewardProgramError as e:
            error = str(e)
        except MemoryError:
            error = "the reward ran out of memory (the sandbox caps it)"
        except Exception as e:  # the worker reports everything and keeps serving
            error = f"the reward raised {type(e).__name__}: {e}"
        out.write(json.dumps({"error": error}) + "\n")
        out.flush()


if __name__ == "__main__":
    _serve()
