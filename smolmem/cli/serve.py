"""`smolmem serve` (a policy on a socket) and `smolmem run` (a robot's control loop, in-process or against a
server)."""

from __future__ import annotations

import contextlib
import json
import signal
import threading
from pathlib import Path

from smolmem.cli.eval import noise_scale_override
from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    s = sub.add_parser("serve", help="serve a policy to robots over gRPC (per-robot memory sessions, token auth)",
                       description="Loads a LeRobot policy checkpoint (SmolMem or any type LeRobot loads) and answers "
                                   "robots' chunk and memory requests. Loopback only unless --host and --token-file "
                                   "are given. Stop with Ctrl-C.")
    s.add_argument("--policy", required=True, help="pretrained_model folder or Hub model id")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, this machine only)")
    s.add_argument("--port", type=int, default=8765, help="port (default 8765)")
    s.add_argument("--token-file", type=Path, default=None,
                   help="robots must send this file's token (written with a random one if missing); required "
                        "for any --host other than loopback")
    _policy_options(s, "actions per chunk sent to robots")
    s.add_argument("--rename-map", default="{}", help="JSON map of robot keys to the policy's keys")
    s.add_argument("--session-timeout", type=float, default=60.0,
                   help="seconds an idle robot session is kept for a reconnect (default 60)")
    s.add_argument("--max-sessions", type=int, default=16, help="robots served at once (default 16)")
    s.set_defaults(func=cmd_serve)

    r = sub.add_parser("run", help="run a policy on a robot or twin: in this process, or against smolmem serve",
                       description="The robot's control loop at its fps from a queue of action chunks. "
                                   "--robot so101_twin needs no arm; a real arm takes LeRobot's robot arguments, "
                                   "e.g. --robot.type=so101_follower --robot.port=/dev/ttyACM0 --robot.id=my_arm "
                                   "(or smolmem_so101_follower for the safe driver).",
                       epilog="Extra --robot.<field>=<value> arguments configure the robot, as in lerobot-record.")
    r.add_argument("--policy", default=None, help="pretrained_model folder or Hub model id (in-process)")
    r.add_argument("--server", default=None, help="HOST:PORT of a smolmem serve server instead of --policy")
    r.add_argument("--token-file", type=Path, default=None, help="the server's token file")
    r.add_argument("--robot", default=None, help="robot type, e.g. so101_twin, so101_follower")
    r.add_argument("--episodes", type=int, default=1, help="episodes (default 1)")
    r.add_argument("--seed", type=int, default=None, help="first episode seed (a twin: default its --robot.seed)")
    r.add_argument("--task", default=None, help="instruction (a twin: default its task's)")
    r.add_argument("--mode", choices=("sync", "async"), default=None,
                   help="async: predict the next chunk while acting (default with --server); sync: wait for each "
                        "chunk (default in-process)")
    r.add_argument("--fps", type=float, default=30.0, help="control rate (default 30)")
    r.add_argument("--chunk-threshold", type=float, default=0.5,
                   help="async: ask for a chunk when the queue is at most this fraction of one (default 0.5)")
    r.add_argument("--aggregate", default="weighted_average",
                   choices=("weighted_average", "latest_only", "average", "conservative"),
                   help="how overlapping chunks combine (default weighted_average: 0.3 old + 0.7 new)")
    r.add_argument("--no-skip-similar", action="store_true", help="send every chunk request, even of a frame that "
                                                                 "barely changed")
    r.add_argument("--episode-time-s", type=float, default=None,
                   help="episode length (required for a real arm; a twin ends its episodes itself)")
    r.add_argument("--no-realtime", action="store_true", help="a twin: run as fast as possible, not at --fps")
    r.add_argument("--reconnect-s", type=float, default=30.0,
                   help="how long to keep trying an unreachable server before giving up (default 30)")
    r.add_argument("--image-encoding", choices=("raw", "png", "jpeg"), default="raw",
                   help="how camera frames travel to a server (default raw)")
    _policy_options(r, "in-process: actions per chunk")
    r.add_argument("--rerun", type=Path, default=None, help="write a Rerun recording (.rrd) of the run")
    r.add_argument("--output", type=Path, default=None, help="write run.json (per-episode results) here")
    r.set_defaults(func=cmd_run, wants_extra=True)


def _policy_options(p, n_action_steps_help: str) -> None:
    """How the policy runs, in `serve` and in `run --policy`."""
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads for the policy (default: PyTorch's; on a small machine that also renders a "
                        "twin or reads cameras, leave it a core)")
    p.add_argument("--dtype", choices=("auto", "float32", "bfloat16", "int8"), default=None,
                   help="SmolMem inference dtype (default: the checkpoint's; int8: the frozen backbone's linear "
                        "layers in dynamic int8 on the CPU, benchmarks/results/int8_inference.json)")
    p.add_argument("--denoise-steps", type=int, default=None,
                   help="flow-matching Euler steps per chunk for SmolMem/SmolVLA (default: the checkpoint's, "
                        "10); fewer is faster")
    p.add_argument("--n-action-steps", type=int, default=None,
                   help=f"{n_action_steps_help} (default: the checkpoint's n_action_steps; at most its chunk_size)")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="SmolMem: each chunk's flow starts from the episode's noise times this, 0 to 1 (default: the "
                        "checkpoint's inference_noise_scale)")


def _rename_map(text: str) -> dict[str, str]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SmolMemError(f"--rename-map is not JSON ({exc}): e.g. '{{\"observation.images.front\": "
                           f"\"observation.images.top\"}}'") from exc
    if not isinstance(value, dict):
        raise SmolMemError("--rename-map must be a JSON object of robot keys to policy keys")
    return value


def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)


def _overrides(args) -> dict:
    out = {"n_action_steps": args.n_action_steps} if args.n_action_steps else {}
    if args.denoise_steps:
        out["num_steps"] = args.denoise_steps
    if args.dtype:
        out["inference_dtype"] = args.dtype
    return out | noise_scale_override(args.noise_scale)


def cmd_serve(args) -> int:
    from smolmem.serve.engine import PolicyEngine
    from smolmem.serve.server import PolicyServer, read_token, require_token_off_loopback

    require_token_off_loopback(args.host, args.token_file is not None)  # before the minutes a policy may take to load
    token = read_token(args.token_file, create=True) if args.token_file else None
    _set_threads(args.threads)
    print(f"loading {args.policy} ...", flush=True)
    engine = PolicyEngine(args.policy, device=args.device, rename_map=_rename_map(args.rename_map),
                          overrides=_overrides(args))
    server = PolicyServer(engine, host=args.host, port=args.port, token=token, session_timeout_s=args.session_timeout,
                          max_sessions=args.max_sessions).start()
    spec = engine.spec
    print(f"serving {spec.policy_type} on {server.address}{' (token required)' if token else ''}: "
          f"{len(spec.cameras)} camera(s) {spec.cameras}, chunks of {spec.chunk_size}"
          f"{f', memory every {spec.observe_every} steps' if spec.observe_every else ''}. Ctrl-C stops.", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with contextlib.suppress(KeyboardInterrupt):
        done.wait()
    server.stop()
    print("server stopped")
    return 0


def cmd_run(args) -> int:
    from smolmem.serve.control import ControlLoop, LoopConfig
    from smolmem.serve.robots import is_twin, make_robot, robot_config

    if (args.policy is None) == (args.server is None):
        raise SmolMemError("give --policy PATH (run it here) or --server HOST:PORT (a smolmem serve server), not both")
    config = robot_config(args.robot, getattr(args, "extra", []))
    robot = make_robot(config)
    twin = is_twin(robot)
    if not twin and not args.episode_time_s:
        raise SmolMemError("a real arm needs --episode-time-s (how long each episode runs)")
    if twin and args.seed is not None:
        raise SmolMemError("a twin seeds its scenes itself: pass --robot.seed instead of --seed")
    mode = args.mode or ("async" if args.server else "sync")
    loop_cfg = LoopConfig(fps=args.fps, mode=mode, chunk_threshold=args.chunk_threshold, aggregate=args.aggregate,
                          skip_similar=not args.no_skip_similar, realtime=not (args.no_realtime and twin),
                          max_steps=int(round(args.episode_time_s * args.fps)) if args.episode_time_s else 0)
    try:
        robot.connect()
    except (ConnectionError, OSError) as exc:
        raise SmolMemError(f"cannot connect to {getattr(robot, 'name', config)}: {str(exc).splitlines()[0]} (find the "
                           "arm's port with `smolmem hw find`; check it with `smolmem hw doctor --port PORT`)") from exc
    policy = None
    view = None
    try:
        task = args.task or getattr(robot, "task_instruction", "") or ""
        robot_type = getattr(robot, "name", "")
        if args.server:
            from smolmem.serve.link import RemotePolicy
            from smolmem.serve.server import read_token

            token = read_token(args.token_file) if args.token_file else None
            policy = RemotePolicy(args.server, token=token, robot_type=robot_type, task=task,
                                  image_encoding=args.image_encoding, reconnect_s=args.reconnect_s)
        else:
            from smolmem.serve.engine import PolicyEngine
            from smolmem.serve.link import LocalPolicy

            print(f"loading {args.policy} ...", flush=True)
            _set_threads(args.threads)
            policy = LocalPolicy(PolicyEngine(args.policy, device=args.device, overrides=_overrides(args)),
                                 robot_type=robot_type, task=task)
        on_tick = None
        if args.rerun is not None:
            view, on_tick = _rerun_view(args.rerun, robot, f"{robot_type} {mode}")
        loop = ControlLoop(robot, policy, loop_cfg, task=task, on_tick=on_tick)
        seed = args.seed if args.seed is not None else int(getattr(config, "seed", 0) or 0)
        print(f"{robot_type}: {args.episodes} episode(s), {mode} at {args.fps:g} fps, task {task!r}", flush=True)

        def progress(res) -> None:
            s = res.summary()
            outcome = "" if res.success is None else ("  success" if res.success else "  fail")
            print(f"episode {res.episode}  seed {res.seed}  {res.steps} steps  {res.seconds:.1f} s{outcome}  "
                  f"chunk p50 {s['chunk_latency_p50_s'] * 1000:.0f} ms  empty ticks "
                  f"{100 * s['empty_tick_fraction']:.1f}%", flush=True)

        results = loop.run(args.episodes, seed=seed, progress=progress)
    finally:
        if policy is not None:
            policy.close()
        if view is not None:
            print(f"Rerun recording: {view.close()}")
        robot.disconnect()
    if twin:
        wins = sum(bool(r.success) for r in results)
        print(f"{wins}/{len(results)} episodes succeeded")
    if args.output is not None:
        args.output.mkdir(parents=True, exist_ok=True)
        out = {"mode": mode, "fps": args.fps, "episodes": [r.summary() for r in results]}
        (args.output / "run.json").write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.output / 'run.json'}")
    return 0


def _rerun_view(path: Path, robot, label: str):
    import numpy as np

    from smolmem.viz.rerun_view import RolloutRecording

    view = RolloutRecording(path, label)
    cams = [k for k, v in robot.observation_features.items() if isinstance(v, tuple)]
    joints = [k for k, v in robot.observation_features.items() if v is float]

    def on_tick(step: int, obs: dict, control: dict) -> None:
        view.log(step, {c: obs[c] for c in cams}, np.array([obs[j] for j in joints]), control["gate"])
        view.log_control(step, control["queue"], control["latency_s"])

    return view, on_tick

