"""`vls eval`: many episodes, in parallel, appended to a JSONL file as they finish, resumable.

Jobs are (method, task, seed) for seeds `seed .. seed + episodes - 1` of every task. Results go to
`OUT/episodes.jsonl`, one line per finished episode, written and flushed by the parent process
only, so a run killed half-way leaves whole lines (a torn last line is dropped on reading) and a
rerun skips every episode already on file: none is repeated or lost. Each episode is a pure
function of its spec, so the backends (in-process, a process pool, Ray) give identical records
up to timings. Each record also carries the code it ran on: `"commit"` (the git commit of the
`vls` source, or "unknown" outside a checkout) and `"dirty"` (uncommitted changes in the tree;
null when unknown), so that `vls report` can flag a table that mixes code.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

from vls.evaluation.episode import EpisodeSpec, run_episode

BACKENDS = ("process", "ray")


def read_records(path: str | Path) -> list[dict]:
    """The whole lines of an episodes file (a torn or corrupt line is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and "method" in rec:
            out.append(rec)
    return out


def record_key(rec: dict) -> tuple:
    """The record's `EpisodeSpec.key()` (methods that read no keypoints record none)."""
    return (rec["method"], rec["task"], rec["ood"], rec["seed"], rec.get("requested") or "",
            rec["policy"], rec.get("max_steps") or 0, rec.get("vlm") or "offline",
            rec.get("keypoints") or "state")


def plan(suite: str, tasks: list[str], ood: str, methods: list[str], episodes: int, seed: int,
         policy: str, instruction: str | None = None, max_steps: int | None = None,
         vlm: str = "offline", keypoints: str = "state") -> list[EpisodeSpec]:
    return [EpisodeSpec(suite, t, ood, seed + i, m, policy, instruction, max_steps, vlm,
                        keypoints=keypoints)
            for m in methods for t in tasks for i in range(episodes)]


def _run(spec: EpisodeSpec) -> dict:
    return run_episode(spec)


def code_version() -> dict[str, Any]:
    """`{"commit", "dirty"}` of the source tree this `vls` runs from (git, if it is a checkout)."""
    src = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            run = subprocess.run(["git", "-C", str(src), *args], capture_output=True, text=True,
                                 timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return run.stdout if run.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": "unknown", "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit.strip(), "dirty": None if status is None else status.strip() != ""}


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one episode per worker process: no oversubscription


def _run_in_worker(spec: EpisodeSpec) -> dict:
    _worker_init()
    return _run(spec)


def _ray_map(specs: list[EpisodeSpec], workers: int) -> Iterable[dict]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--backend ray needs Ray: pip install 'vls[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(_run_in_worker)
        pending = [remote.remote(s) for s in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def evaluate(specs: list[EpisodeSpec], out: str | Path, workers: int = 1,
             backend: str = "process", progress: bool = True,
             on_record: Callable[[dict], None] | None = None) -> list[dict]:
    """Run the specs not already in `out/episodes.jsonl`; returns all records for the specs.
    Model requests (specs with a `vlm` other than offline or replay) are cached in
    `out/vlm-cache`, which `--vlm replay:out/vlm-cache` reruns from."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {BACKENDS}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "episodes.jsonl"
    done = {record_key(r) for r in read_records(path)}
    todo = [with_vlm_cache(s, out) for s in specs if s.key() not in done]
    _repair_tail(path)
    from tqdm import tqdm

    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="eval", unit="episode",
               disable=not progress)
    if backend == "ray":
        results: Iterable[dict] = _ray_map(todo, workers)
    elif workers <= 1:
        results = (_run(s) for s in todo)
    else:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(workers, initializer=_worker_init,
                                            maxtasksperchild=50)
        results = pool.imap_unordered(_run, todo)
    version = code_version()
    try:
        with path.open("a") as f:
            for rec in results:
                rec = {**rec, **version}
                f.write(json.dumps(rec) + "\n")
                f.flush()
                os.fsync(f.fileno())
                bar.update(1)
                if on_record is not None:
                    on_record(rec)
    finally:
        bar.close()
        if backend == "process" and workers > 1:
            pool.terminate()
    wanted = {s.key() for s in specs}
    return [r for r in read_records(path) if record_key(r) in wanted]


def with_vlm_cache(spec: EpisodeSpec, out: str | Path) -> EpisodeSpec:
    """The spec with its model requests cached under the run folder `out/vlm-cache`."""
    if spec.vlm == "offline" or spec.vlm.startswith("replay:") or spec.vlm_cache:
        return spec
    return replace(spec, vlm_cache=str(Path(out) / "vlm-cache"))


def _repair_tail(path: Path) -> None:
    """End the file with a newline, so that a line torn by a kill is not glued to the next."""
    if path.exists() and path.stat().st_size:
        with path.open("rb+") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")


def _median(v: list[float]) -> float | None:
    if not v:
        return None
    v = sorted(v)
    n = len(v)
    return float(v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))


def summarize(records: list[dict], suite: str, ood: str) -> dict[str, Any]:
    """`{"suite", "ood", "methods": {M: {"episodes", "success", "by_task", "by_group",
    "chunk_ms_median"}}}`, rates in [0, 1]."""
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        by_method[r["method"]].append(r)
    methods = {}
    for m, recs in by_method.items():
        def rate(rs: list[dict]) -> float:
            return sum(bool(r["success"]) for r in rs) / len(rs)

        tasks: dict[str, list] = defaultdict(list)
        groups: dict[str, list] = defaultdict(list)
        for r in recs:
            tasks[r["task"]].append(r)
            groups[r["group"]].append(r)
        methods[m] = {"episodes": len(recs), "success": rate(recs),
                      "by_task": {t: rate(v) for t, v in sorted(tasks.items())},
                      "by_group": {g: rate(v) for g, v in sorted(groups.items())},
                      "chunk_ms_median": _median([x for r in recs for x in r["chunk_ms"]])}
    return {"suite": suite, "ood": ood, "methods": methods}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))
