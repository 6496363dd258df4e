"""Dynamic int8 of the frozen backbone (`--policy.inference_dtype=int8`) against float32 on this CPU.

    .venv/bin/python benchmarks/int8_inference.py --policy nano=PATH --policy full=PATH [--eval nano]

For each checkpoint: the latency of a fresh 50-action chunk through `smolmem serve`'s engine on frames of a
twin episode (median of 5 after a warm-up), at 10 and 5 Euler steps, and how far int8's actions are from
float32's for the same frames and noise (mean absolute difference over the actions' spread, and the
largest difference in degrees). With `--eval NAME`, that checkpoint also runs CueRecall on the validation
seeds 400000.. in both dtypes (paired: same seeds, same noise). Writes benchmarks/results/int8_inference.json
with the CPU and its numeric path.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from smolmem.numerics import machine_record

SMOLMEM = str(Path(sys.executable).parent / "smolmem")


def twin_frames(size: int, n: int = 30) -> list[dict]:
    from smolmem.lerobot_plugins.twin_robot import SO101Twin, SO101TwinConfig
    from smolmem.serve.control import robot_frame

    twin = SO101Twin(SO101TwinConfig(task="CueRecall", image_size=size, seed=400_000))
    twin.connect()
    frames = []
    for k in range(n):
        frames.append(robot_frame(twin, twin.get_observation()))
        goal = frames[-1]["observation.state"] + np.float32(np.sin(k / 4))
        twin.send_action(dict(zip(twin.action_features, map(float, goal), strict=True)))
    twin.disconnect()
    return frames


def chunks(path: str, frames: list[dict], dtype: str, steps: int) -> tuple[np.ndarray, list[float]]:
    import torch

    from smolmem.serve.engine import PolicyEngine
    from smolmem.serve.sessions import Session

    torch.manual_seed(0)  # a checkpoint built without VLM weights (load_vlm_weights=false) draws them at load
    engine = PolicyEngine(path, overrides={"n_action_steps": 50, "num_steps": steps, "inference_dtype": dtype})
    session, out, times = Session(dtype), [], []
    for i, frame in enumerate(frames[::5]):
        start = time.perf_counter()
        out.append(engine.act(session, frame, 5 * i, episode_start=i == 0, seed=1).actions)
        times.append(time.perf_counter() - start)
    return np.array(out), times[1:]


def paired_eval(path: str, episodes: int) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for dtype in ("float32", "int8"):
            subprocess.run([SMOLMEM, "eval", "--policy", path, "--task", "CueRecall", "--episodes", str(episodes),
                            "--seed", "400000", "--workers", "2", "--videos", "0", "--dtype", dtype, "--output",
                            f"{tmp}/{dtype}"], check=True, capture_output=True, text=True)
            out[dtype] = json.loads(Path(f"{tmp}/{dtype}/eval_info.json").read_text())["per_episode"]
    wins = {d: sum(e["success"] for e in eps) for d, eps in out.items()}
    differ = sum(a["success"] != b["success"] for a, b in zip(out["float32"], out["int8"], strict=True))
    return {"task": "CueRecall", "seeds": f"400000-{400000 + episodes - 1} (validation)", "episodes": episodes,
            "by_dtype": {d: {"successes": w, "n": episodes} for d, w in wins.items()}, "episodes_that_differ": differ}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", required=True, help="NAME=PATH (repeatable)")
    p.add_argument("--eval", action="append", default=[], help="NAME of a --policy to evaluate in both dtypes")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/int8_inference.json"))
    args = p.parse_args()
    import torch

    torch.set_num_threads(2)
    rows = []
    for spec in args.policy:
        name, path = spec.split("=", 1)
        cfg = json.loads((Path(path) / "config.json").read_text())
        size = next(f["shape"][-1] for k, f in cfg["input_features"].items() if k.startswith("observation.images."))
        frames = twin_frames(size)
        for steps in (10, 5):
            ref, t32 = chunks(path, frames, "float32", steps)
            got, t8 = chunks(path, frames, "int8", steps)
            spread = float(ref.std(axis=(0, 1)).mean())
            row = {"policy": name, "backbone": cfg.get("backbone"), "image_size": size, "euler_steps": steps,
                   "fp32_chunk_s": round(statistics.median(t32), 3), "int8_chunk_s": round(statistics.median(t8), 3),
                   "int8_speedup": round(statistics.median(t32) / statistics.median(t8), 2),
                   "action_diff_over_spread": round(float(np.abs(got - ref).mean()) / max(spread, 1e-6), 4),
                   "action_max_diff_deg": round(float(np.abs(got - ref).max()), 3)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    evals = {name: paired_eval(dict(s.split("=", 1) for s in args.policy)[name], args.episodes) for name in args.eval}
    for name, e in evals.items():
        print(f"{name}: {e}")
    print(f"\n{'policy':8s} {'steps':>5s} {'fp32 s':>7s} {'int8 s':>7s} {'x':>5s} {'diff/spread':>11s} {'max deg':>8s}")
    for r in rows:
        print(f"{r['policy']:8s} {r['euler_steps']:5d} {r['fp32_chunk_s']:7.3f} {r['int8_chunk_s']:7.3f} "
              f"{r['int8_speedup']:5.2f} {r['action_diff_over_spread']:11.4f} {r['action_max_diff_deg']:8.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {**machine_record(), "cpus": os.cpu_count(), "load_avg": os.getloadavg(),
            "policies": dict(s.split("=", 1) for s in args.policy)}
    args.out.write_text(json.dumps({"meta": meta, "rows": rows, "paired_eval": evals}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
