"""Control at 30 fps on this CPU: in one process and through a real `smolmem serve` process, sync and async,
and four robots against one server.

    .venv/bin/python benchmarks/serving.py --policy nano=PATH [--policy full=PATH] [--episodes 4]

Each `--policy NAME=PATH` is a LeRobot checkpoint (e.g. the demo's memory-on CueRecall policy, or a full-size
SmolVLM2 one) served with 50-action chunks; the twin runs CueRecall at the checkpoint's image size, in real
time, on seeds SEED.. (default 300000: a block no setting was tuned on). Rows:

- `inproc-sync`: `smolmem run --policy` (the baseline: the arm waits for every chunk),
- `served-sync`, `served-async`: this process as the robot, the policy in a `smolmem serve` subprocess,
- `served-async-x4`: four `smolmem run --server` processes at once against one server,
- `lerobot-async` (with `--lerobot-smolvla PATH`): the reference, LeRobot 0.6.1's own async policy server
  and robot client (`lerobot.async_inference`) with a SmolVLA checkpoint, driving the same twin for
  `--reference-seconds`; it reports no latencies, so its row has the action rate only.

Reported per row: the fraction of control ticks with an empty queue (after the first chunk), the action rate
actually achieved (actions executed per second after the first chunk, 30 at best), chunk latency percentiles
as the robot sees it, wall seconds per episode and per successful episode, success, and for x4 the server's
throughput in chunks per second. Ratios compare each row with `inproc-sync` of the same policy in the same
run, and the action rate with LeRobot's reference. The JSON records the CPU and the numeric path.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from smolmem.numerics import machine_record

SMOLMEM = str(Path(sys.executable).parent / "smolmem")
ENV = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "TQDM_DISABLE": "1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _accepts(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def image_size(path: str) -> int:
    cfg = json.loads((Path(path) / "config.json").read_text())
    shapes = [f["shape"] for k, f in cfg["input_features"].items() if k.startswith("observation.images.")]
    return int(shapes[0][-1])


def twin(seed: int, size: int):
    from smolmem.lerobot_plugins.twin_robot import SO101Twin, SO101TwinConfig

    robot = SO101Twin(SO101TwinConfig(task="CueRecall", image_size=size, seed=seed))
    robot.connect()
    return robot


def run_episodes(policy, size: int, mode: str, seeds: list[int]) -> list[dict]:
    from smolmem.serve.control import ControlLoop, LoopConfig

    out = []
    for seed in seeds:
        robot = twin(seed, size)
        try:
            loop = ControlLoop(robot, policy, LoopConfig(mode=mode, realtime=True, fps=30), task=robot.task_instruction)
            result = loop.run_episode(0, seed)
        finally:
            robot.disconnect()
        summary = result.summary()
        summary["latencies"] = result.chunk_latency_s
        first = result.chunk_latency_s[0] if result.chunk_latency_s else 0.0
        # policy actions executed per second after the first chunk (held ticks do not count), as LeRobot's row
        summary["action_rate"] = round((result.steps - result.empty_ticks) / max(1e-6, result.seconds - first), 2)
        out.append(summary)
        print(f"  {mode:5s} seed {seed}: {summary['steps']} steps {summary['seconds']:.1f} s "
              f"success={summary['success']} empty={summary['empty_tick_fraction']:.3f} "
              f"p50={summary['chunk_latency_p50_s']:.3f} s", flush=True)
    return out


def row(name: str, policy: str, episodes: list[dict], wall_s: float | None = None) -> dict:
    lat = np.concatenate([e.pop("latencies") for e in episodes if "latencies" in e] or [np.zeros(0)])
    steps = sum(e["steps"] for e in episodes)
    empty = sum(e["empty_tick_fraction"] * e["steps"] for e in episodes)
    wins = [e for e in episodes if e["success"]]
    r = {"row": name, "policy": policy, "episodes": len(episodes), "successes": len(wins),
         "empty_tick_fraction": round(empty / max(1, steps), 4),
         "seconds_per_episode": round(float(np.mean([e["seconds"] for e in episodes])), 3),
         "seconds_per_success": round(float(np.mean([e["seconds"] for e in wins])), 3) if wins else None,
         "chunks": sum(e["chunks"] for e in episodes), "per_episode": episodes}
    if all("action_rate" in e for e in episodes):
        r["action_rate"] = round(float(np.mean([e["action_rate"] for e in episodes])), 2)
    if lat.size:
        r.update({f"chunk_latency_p{q}_s": round(float(np.percentile(lat, q)), 4) for q in (50, 90, 99)})
    else:  # from `smolmem run` processes: their per-episode percentiles
        r["chunk_latency_p50_s"] = round(float(np.median([e["chunk_latency_p50_s"] for e in episodes])), 4)
    if wall_s is not None:
        r["wall_s"] = round(wall_s, 2)
        r["server_chunks_per_s"] = round(r["chunks"] / wall_s, 2)
    return r


class Server:
    def __init__(self, path: str, extra: list[str]):
        self.port = free_port()
        self.proc = subprocess.Popen([SMOLMEM, "serve", "--policy", path, "--port", str(self.port),
                                      "--n-action-steps", "50", *extra], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=ENV)
        for line in self.proc.stdout:
            if "Ctrl-C stops" in line:
                return
        raise RuntimeError(f"smolmem serve did not start: {self.proc.stderr.read()[-2000:]}")

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=60)


def four_clients(server: Server, size: int, seeds: list[int]) -> tuple[list[dict], float]:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        procs = [subprocess.Popen([SMOLMEM, "run", "--server", server.address, "--robot", "so101_twin",
                                   "--robot.task=CueRecall", f"--robot.image_size={size}", f"--robot.seed={seed}",
                                   "--output", f"{tmp}/{k}"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, env=ENV)
                 for k, seed in enumerate(seeds)]
        errors = [p.communicate()[1] for p in procs]
        wall = time.perf_counter() - start
        episodes = []
        for k, p in enumerate(procs):
            if p.returncode != 0:
                raise RuntimeError(f"client {k} failed: {errors[k][-2000:]}")
            episodes += json.loads(Path(f"{tmp}/{k}/run.json").read_text())["episodes"]
    return episodes, wall


def lerobot_reference(path: str, size: int, seconds: float) -> dict:
    """LeRobot's async server (a subprocess) and robot client (here) with SmolVLA on the twin. Both write log files
    under ./logs at import, so both run in a temporary folder."""
    import threading

    path = str(Path(path).resolve()) if Path(path).exists() else path  # both run in another folder
    logs = tempfile.mkdtemp(prefix="lerobot-async-")
    here = os.getcwd()
    os.chdir(logs)
    try:
        from lerobot.async_inference.configs import RobotClientConfig
        from lerobot.async_inference.robot_client import RobotClient
    finally:
        os.chdir(here)

    from smolmem.lerobot_plugins.twin_robot import SO101TwinConfig

    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "lerobot.async_inference.policy_server", "--host=127.0.0.1",
                               f"--port={port}", "--fps=30"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True, env=ENV, cwd=logs)
    try:
        deadline = time.monotonic() + 120
        while not _accepts(port) and time.monotonic() < deadline:
            time.sleep(0.5)
        cfg = RobotClientConfig(policy_type="smolvla", pretrained_name_or_path=path,
                                robot=SO101TwinConfig(task="CueRecall", image_size=size, seed=300_000),
                                actions_per_chunk=50, task="point at the spot that was marked",
                                server_address=f"127.0.0.1:{port}", chunk_size_threshold=0.5, fps=30)
        client = RobotClient(cfg)
        if not client.start():
            raise RuntimeError("LeRobot's robot client could not reach its server")
        receiver = threading.Thread(target=client.receive_actions, daemon=True)
        receiver.start()
        times = {}

        def stop_later() -> None:  # the control loop runs in this thread: the twin renders where it was made
            times["start"] = time.perf_counter()
            while not client.action_queue_size and time.perf_counter() - times["start"] < 600:
                time.sleep(0.01)
            times["first"] = time.perf_counter()
            time.sleep(seconds)
            times["performed"] = len(client.action_queue_size)
            times["end"] = time.perf_counter()
            client.shutdown_event.set()
            server.terminate()  # the client can be blocked sending an observation the server has not taken

        timer = threading.Thread(target=stop_later, daemon=True)
        timer.start()
        client.control_loop(task=cfg.task)
        timer.join()
        client.stop()
        start, first, performed, elapsed = times["start"], times["first"], times["performed"], times["end"] - times["first"]
    finally:
        server.terminate()
        server.wait(timeout=60)
    return {"row": "lerobot-async", "policy": "smolvla", "episodes": 0, "successes": 0, "chunks": None,
            "first_chunk_s": round(first - start, 2), "seconds": round(elapsed, 2), "actions": performed,
            "action_rate": round(performed / elapsed, 2),
            "empty_tick_fraction": round(max(0.0, 1 - performed / (elapsed * 30)), 4)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", required=True,
                   help="NAME=PATH of a checkpoint, optionally NAME=PATH,dtype=int8,denoise=5 (repeatable)")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--seed", type=int, default=300_000)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--lerobot-smolvla", default=None, help="a SmolVLA checkpoint for LeRobot's own async stack")
    p.add_argument("--reference-seconds", type=float, default=30.0)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/serving.json"))
    args = p.parse_args()
    import torch

    from smolmem.serve.engine import PolicyEngine
    from smolmem.serve.link import LocalPolicy, RemotePolicy

    torch.set_num_threads(args.threads)
    seeds = list(range(args.seed, args.seed + args.episodes))
    rows = []
    for spec in args.policy:
        name, rest = spec.split("=", 1)
        path, *options = rest.split(",")
        options = dict(o.split("=", 1) for o in options)
        overrides, extra = {"n_action_steps": 50}, []
        if "dtype" in options:
            overrides["inference_dtype"] = options["dtype"]
            extra += ["--dtype", options["dtype"]]
        if "denoise" in options:
            overrides["num_steps"] = int(options["denoise"])
            extra += ["--denoise-steps", options["denoise"]]
        size = image_size(path)
        print(f"{name}: {path} {options} ({size} px)", flush=True)
        engine = PolicyEngine(path, overrides=overrides)
        rows.append(row("inproc-sync", name, run_episodes(LocalPolicy(engine, "so101_twin"), size, "sync", seeds)))
        del engine
        server = Server(path, extra)
        try:
            for mode in ("sync", "async"):
                client = RemotePolicy(server.address, robot_type="so101_twin")
                rows.append(row(f"served-{mode}", name, run_episodes(client, size, mode, seeds)))
                client.close()
            episodes, wall = four_clients(server, size, seeds[:4])
            rows.append(row("served-async-x4", name, episodes, wall))
        finally:
            server.stop()
    reference = None
    if args.lerobot_smolvla:
        print(f"reference: LeRobot's async server with {args.lerobot_smolvla}", flush=True)
        reference = lerobot_reference(args.lerobot_smolvla, image_size(args.lerobot_smolvla), args.reference_seconds)
        print(f"  {reference}", flush=True)
    for r in rows:
        base = next(b for b in rows if b["policy"] == r["policy"] and b["row"] == "inproc-sync")
        r["seconds_per_episode_vs_inproc_sync"] = round(r["seconds_per_episode"] / base["seconds_per_episode"], 3)
        if reference is not None and r.get("action_rate"):
            r["action_rate_vs_lerobot_smolvla"] = round(r["action_rate"] / max(1e-6, reference["action_rate"]), 2)
    nan = float("nan")
    print(f"\n{'policy':8s} {'row':16s} {'ok':>5s} {'empty %':>8s} {'act/s':>6s} {'x LR':>5s} {'p50 s':>7s} "
          f"{'p90 s':>7s} {'s/ep':>6s} {'x sync':>6s} {'s/success':>9s} {'chunks/s':>8s}")
    for r in rows + ([reference] if reference else []):
        print(f"{r['policy']:8s} {r['row']:16s} {r['successes']:>2d}/{r['episodes']:<2d} "
              f"{100 * r['empty_tick_fraction']:8.2f} {r.get('action_rate', nan):6.1f} "
              f"{r.get('action_rate_vs_lerobot_smolvla', nan):5.2f} {r.get('chunk_latency_p50_s', nan):7.3f} "
              f"{r.get('chunk_latency_p90_s', nan):7.3f} {r.get('seconds_per_episode', nan):6.2f} "
              f"{r.get('seconds_per_episode_vs_inproc_sync', nan):6.2f} "
              f"{r.get('seconds_per_success') or nan:9.2f} {r.get('server_chunks_per_s', nan):8.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {**machine_record(), "cpus": os.cpu_count(), "load_avg": os.getloadavg(), "fps": 30, "chunk": 50,
            "seeds": seeds, "policies": dict(s.split("=", 1) for s in args.policy),
            "lerobot_smolvla": args.lerobot_smolvla}
    args.out.write_text(json.dumps({"meta": meta, "rows": rows, "reference": reference}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
