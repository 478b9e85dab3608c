"""`vls serve` (a steered policy behind openpi's websocket protocol) and `vls robot` (a simulated
robot as its client)."""

from __future__ import annotations

import argparse
import json
import logging
import sys


def _serve(args: argparse.Namespace) -> int:
    import asyncio

    from vls.serve.config import ServeConfig
    from vls.serve.server import PolicyServer
    from vls.serve.session import warm_up
    from vls.serve.synthesis import ServeConfigError

    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = ServeConfig(args.policy, method=args.method, steering=args.steering,
                             vlm=args.vlm, vlm_cache=args.vlm_cache, suite=args.suite,
                             seed=args.seed,
                             max_clients=args.max_clients,
                             max_message_bytes=int(args.max_message_mb * 2 ** 20),
                             max_queue=args.max_queue, idle_timeout_s=args.idle_timeout,
                             allowed_origins=tuple(args.allow_origin),
                             workspace=_workspace(args.workspace), actions=args.actions,
                             max_state_z=args.max_state_z)
        server = PolicyServer.from_config(config)
        logging.getLogger("vls.serve").info("warmed up in %.1f s", warm_up(server.engine))
    except ServeConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1

    def announce(port: int) -> None:  # one line on stdout: scripts read the bound port here
        print(f"vls serve: {config.method} on {config.policy} at ws://{args.host}:{port}",
              flush=True)

    try:
        asyncio.run(server.serve(args.host, args.port, announce=announce))
    except KeyboardInterrupt:
        pass
    except OSError as e:
        print(f"error: cannot listen on {args.host}:{args.port}: {e}", file=sys.stderr)
        return 1
    return 0


def _workspace(text: str | None) -> tuple | None:
    from vls.serve.synthesis import ServeConfigError

    if text is None:
        return None
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6:
        raise ServeConfigError(f"--workspace {text!r}: expected six numbers "
                               "x0,y0,z0,x1,y1,z1 (metres, low corner then high corner)")
    return tuple(v[:3]), tuple(v[3:])


def _robot(args: argparse.Namespace) -> int:
    from websockets.exceptions import WebSocketException

    from vls.serve.robot import close, connect, run_robot_episode

    episodes, policy = [], None
    try:
        policy = connect(args.server)
        for i in range(args.episodes):
            rec = run_robot_episode(policy, args.suite, args.task, args.ood, args.seed + i,
                                    args.max_steps, args.instruction, args.keypoints)
            rec.pop("actions")
            if not args.json:
                ms = sorted(rec["infer_ms"])
                print(f"seed {rec['seed']}: {'success' if rec['success'] else 'failure'} in "
                      f"{rec['steps']} steps, stage reached {rec['stage_reached']}, infer ms "
                      f"median {ms[len(ms) // 2]:.1f}", flush=True)
                rec.pop("steering")
            episodes.append(rec)
    except (OSError, RuntimeError, ValueError, WebSocketException) as e:
        print(f"error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        if policy is not None:
            close(policy)
    wins = sum(r["success"] for r in episodes)
    if args.json:
        print(json.dumps({"server": policy.get_server_metadata(), "task": args.task,
                          "ood": args.ood, "success": wins, "episodes": episodes}))
    else:
        print(f"{args.task} ({args.ood}): {wins}/{len(episodes)} successful")
    return 0


def add_parsers(sub: argparse._SubParsersAction, positive, non_negative) -> None:
    sv = sub.add_parser("serve", help="serve a steered policy over openpi's websocket protocol")
    sv.add_argument("--policy", required=True, help="checkpoint folder or bundled name")
    sv.add_argument("--method", default="vls",
                    help="a vls eval method: vls (default), base, no-prior, itps, vls-pN, ...")
    sv.add_argument("--steering", default=None,
                    help="steering preset replacing the method's: vls | no-grad | no-fk | no-rbf")
    sv.add_argument("--vlm", default="offline",
                    help="who writes the programs and decides stages: offline | openai:MODEL | "
                         "anthropic:MODEL | openai-compatible:BASE_URL,MODEL | replay:DIR")
    sv.add_argument("--vlm-cache", default=None,
                    help="folder caching the model's requests and answers (replay:DIR reads it)")
    sv.add_argument("--suite", choices=("tabletop", "metaworld"), default="tabletop",
                    help="the robot's action space (step size, gain, workspace)")
    sv.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (default 127.0.0.1: this machine only). There is "
                         "no authentication: anyone who reaches the port drives the policy; to "
                         "serve another machine use an SSH tunnel or an authenticating proxy "
                         "(README)")
    sv.add_argument("--port", type=non_negative, default=8000, help="0 = any free port")
    sv.add_argument("--seed", type=non_negative, default=0,
                    help="an episode's seed when its first observation sends none")
    sv.add_argument("--max-clients", type=positive, default=8)
    sv.add_argument("--max-message-mb", type=float, default=16.0)
    sv.add_argument("--max-queue", type=positive, default=2,
                    help="frames buffered per connection while one is served (default 2)")
    sv.add_argument("--idle-timeout", type=float, default=60.0,
                    help="seconds a silent connection stays open (default 60)")
    sv.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                    help="accept websocket handshakes from this browser Origin, e.g. "
                         "https://console.example (repeatable; default: refuse every Origin)")
    sv.add_argument("--workspace", default=None, metavar="X0,Y0,Z0,X1,Y1,Z1",
                    help="keypoints outside this box (metres) are refused (default: the "
                         "suite's workspace grown by 0.25 m)")
    sv.add_argument("--actions", choices=("clip", "refuse"), default="clip",
                    help="finite actions outside the action space: clip them into it (default; "
                         "counted in the reply) or refuse the request. Non-finite actions are "
                         "always refused")
    sv.add_argument("--max-state-z", type=float, default=1e4,
                    help="largest |normalised state| accepted (default 1e4)")
    sv.add_argument("--log-level", default="info", choices=("debug", "info", "warning"))
    sv.set_defaults(func=_serve)

    rb = sub.add_parser("robot", help="run a simulated robot as a client of vls serve")
    rb.add_argument("--suite", choices=("tabletop", "metaworld"), default="tabletop")
    rb.add_argument("--server", required=True, help="ws://HOST:PORT")
    rb.add_argument("--task", required=True)
    rb.add_argument("--ood", default="none")
    rb.add_argument("--seed", type=non_negative, default=0, help="first episode's seed")
    rb.add_argument("--episodes", type=positive, default=1)
    rb.add_argument("--max-steps", type=positive, default=None)
    rb.add_argument("--instruction", default=None, help="replaces the layout's instruction")
    rb.add_argument("--keypoints", choices=("state", "grounding"), default="state",
                    help="send the simulator's keypoints, or the RGB-D views for the server to "
                         "ground (tabletop)")
    rb.add_argument("--json", action="store_true")
    rb.set_defaults(func=_robot)
