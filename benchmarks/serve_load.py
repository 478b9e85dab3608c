"""Load check of `vls serve` (loopback only, bounded in count and time).

For K concurrent clients (default 1, 2, 4), each runs one episode of `--chunks` requests, and the
same work runs in-process side by side in the same run:
  in-process  K threads, each its own `Session` (the server's controller code), no network
  server      a `vls serve` process on 127.0.0.1; K threads, each an openpi-client
              `WebsocketClientPolicy` sending the same observations
Observations are recorded once from a tabletop episode (states after each executed action and
the simulator's keypoints), so both sides do identical controller work and the clients spend no
time simulating. Latency: per request, wall-clock ms (client round trip / Session.infer call).
Throughput: chunks per second over the K-client phase. Overhead: per request, the client's round
trip minus the server's own infer_ms (network, msgpack, event loop, thread hand-off). Ratios
server / in-process and the overhead are the result; absolute numbers depend on the machine and
its load.

  .venv/bin/python benchmarks/serve_load.py [--method vls] [--clients 1,2,4] [--chunks 10]
                                            [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time

import numpy as np

from vls.control import StateKeypoints
from vls.envs.tabletop.env import TabletopEnv
from vls.serve import Engine, ServeConfig, Session, parse
from vls.serve.robot import close, connect, keypoint_field
from vls.serve.session import warm_up


def record_messages(task: str, seed: int, chunks: int, n_steps: int) -> list[dict]:
    """`chunks` observation messages of one episode under a scripted expert (rows as the
    protocol sends them: the states after each executed action)."""
    env = TabletopEnv(task)
    obs, info = env.reset(seed=seed)
    expert = env.expert(seed)
    source = StateKeypoints(env)
    source.table()
    msgs = [{"state": obs[None], "prompt": info["instruction"], "reset": True, "seed": seed,
             "keypoints": keypoint_field(source)}]
    while len(msgs) < chunks:
        rows = [obs := env.step(expert.get_action(obs))[0] for _ in range(n_steps)]
        msgs.append({"state": np.stack(rows), "prompt": info["instruction"],
                     "keypoints": keypoint_field(source)})
    return msgs


def run_threads(k: int, work) -> tuple[list[float], float]:
    """Run `work(i) -> [latency ms]` in k threads at once -> (all latencies, wall seconds)."""
    out: list[list[float]] = [[] for _ in range(k)]
    errors: list[BaseException] = []
    barrier = threading.Barrier(k + 1)

    def target(i: int) -> None:
        try:
            out[i] = work(i, barrier)
        except BaseException as e:
            errors.append(e)
            barrier.abort()

    threads = [threading.Thread(target=target, args=(i,)) for i in range(k)]
    for t in threads:
        t.start()
    barrier.wait(120)
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return [v for lat in out for v in lat], time.perf_counter() - t0


def in_process(engine: Engine, msgs: list[dict], k: int) -> tuple[list[float], float]:
    obs_dim = engine.ckpt.config.obs_dim

    def work(i: int, barrier) -> list[float]:
        session, lat = Session(engine), []
        reqs = [parse({**m, "seed": 1000 + i} if "seed" in m else m, obs_dim) for m in msgs]
        barrier.wait()
        for r in reqs:
            t = time.perf_counter()
            session.infer(r)
            lat.append(1000.0 * (time.perf_counter() - t))
        return lat

    return run_threads(k, work)


def through_server(url: str, msgs: list[dict], k: int) -> tuple[list[float], float, list]:
    infer_ms: list[float] = []

    def work(i: int, barrier) -> list[float]:
        policy, lat = connect(url), []
        barrier.wait()
        for m in msgs:
            m = {**m, "seed": 1000 + i} if "seed" in m else m
            t = time.perf_counter()
            resp = policy.infer(m)
            lat.append(1000.0 * (time.perf_counter() - t))
            infer_ms.append((resp["server_timing"]["infer_ms"], lat[-1]))
        close(policy)
        return lat

    lat, wall = run_threads(k, work)
    return lat, wall, infer_ms


def start_server(policy: str, method: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "vls.cli", "serve", "--policy", policy,
                             "--method", method, "--port", "0", "--log-level", "warning",
                             "--max-clients", "16"], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()  # after the server's warm-up
    match = re.search(r"ws://[\d.]+:\d+", line)
    if not match:
        proc.kill()
        raise RuntimeError(f"vls serve did not start: {line!r}")
    return proc, match.group(0)


def stats(lat: list[float], wall: float) -> dict:
    return {"n": len(lat), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "chunks_per_s": len(lat) / wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="tabletop-play-diffusion")
    ap.add_argument("--method", default="vls")
    ap.add_argument("--task", default="lift-red")
    ap.add_argument("--clients", default="1,2,4")
    ap.add_argument("--chunks", type=int, default=10, help="requests per client (<= 50)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="alternating in-process / server phases per K (<= 5)")
    ap.add_argument("--time-limit", type=float, default=900.0,
                    help="stop starting new phases after this many seconds")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    clients = [int(c) for c in args.clients.split(",")]
    if not (1 <= args.chunks <= 50 and 1 <= args.repeat <= 5
            and all(1 <= c <= 8 for c in clients)):
        ap.error("--chunks must be in 1..50, --repeat in 1..5, each client count in 1..8")
    start = time.monotonic()
    engine = Engine.load(ServeConfig(args.policy, method=args.method))
    warm_up(engine)
    msgs = record_messages(args.task, 0, args.chunks, engine.ckpt.config.n_action_steps)
    proc, url = start_server(args.policy, args.method)
    rows = []
    try:
        for k in clients:
            if time.monotonic() - start > args.time_limit:
                print(f"time limit reached; skipping K={k}", file=sys.stderr)
                break
            pooled: dict[str, list] = {"ll": [], "lw": [], "rl": [], "rw": [], "ms": []}
            for _ in range(args.repeat):  # alternating, so drifting load hits both sides
                lat, wall = in_process(engine, msgs, k)
                pooled["ll"] += lat
                pooled["lw"].append(wall)
                lat, wall, infer_ms = through_server(url, msgs, k)
                pooled["rl"] += lat
                pooled["rw"].append(wall)
                pooled["ms"] += infer_ms
            local = stats(pooled["ll"], sum(pooled["lw"]))
            remote = stats(pooled["rl"], sum(pooled["rw"]))
            infer_ms = pooled["ms"]
            inf = np.array(infer_ms)  # [n, 2]: (server infer_ms, client round trip ms)
            rows.append({"clients": k, "in_process": local, "server": remote,
                         "server_infer_p50_ms": float(np.percentile(inf[:, 0], 50)),
                         "overhead_p50_ms": float(np.percentile(inf[:, 1] - inf[:, 0], 50)),
                         "overhead_p99_ms": float(np.percentile(inf[:, 1] - inf[:, 0], 99)),
                         "p50_ratio": remote["p50_ms"] / local["p50_ms"],
                         "p99_ratio": remote["p99_ms"] / local["p99_ms"],
                         "throughput_ratio": remote["chunks_per_s"] / local["chunks_per_s"]})
    finally:
        proc.terminate()
        proc.wait(30)
    result = {"policy": args.policy, "method": args.method, "chunks_per_client": args.chunks,
              "repeat": args.repeat,
              "cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0],
              "seconds": time.monotonic() - start, "rows": rows}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.method} on {args.policy}, {args.chunks} chunks per client x {args.repeat}, "
          f"{os.cpu_count()} CPUs, load average {result['load_avg_1m']:.1f}")
    print("| K | in-process p50 / p99 ms | chunks/s | server p50 / p99 ms | chunks/s | "
          "server infer_ms p50 | overhead p50 / p99 ms | p50 ratio | p99 ratio | "
          "throughput ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        a, b = r["in_process"], r["server"]
        print(f"| {r['clients']} | {a['p50_ms']:.0f} / {a['p99_ms']:.0f} | "
              f"{a['chunks_per_s']:.2f} | {b['p50_ms']:.0f} / {b['p99_ms']:.0f} | "
              f"{b['chunks_per_s']:.2f} | {r['server_infer_p50_ms']:.0f} | "
              f"{r['overhead_p50_ms']:.1f} / {r['overhead_p99_ms']:.1f} | "
              f"{r['p50_ratio']:.2f} | {r['p99_ratio']:.2f} | {r['throughput_ratio']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
