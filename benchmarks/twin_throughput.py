"""Twin speed: physics steps/s without rendering, and expert data-generation frames/s with two cameras.

    .venv/bin/python benchmarks/twin_throughput.py [--image-size 128] [--frames 600]

"Data generation" is what `smolmem sim record` does per frame minus video encoding: expert IK, 16
physics substeps and rendering both cameras. A second row includes writing the LeRobot dataset.
Numbers vary with machine load; run it on an otherwise idle machine and compare rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import mujoco  # noqa: E402

from smolmem.numerics import machine_record
from smolmem.sim.env import TwinEnv  # noqa: E402
from smolmem.sim.experts import make_expert  # noqa: E402


def physics_steps_per_second(robot: str, seconds: float = 2.0) -> float:
    env = TwinEnv("PickPlace", robot=robot, image_size=64, cameras=("top",))
    env.reset(seed=0)
    m, d = env.model, env.data
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        mujoco.mj_step(m, d, nstep=1000)
        n += 1000
    return n / (time.perf_counter() - t0)


def expert_frames_per_second(robot: str, task: str, image_size: int, frames: int) -> float:
    env = TwinEnv(task, robot=robot, image_size=image_size, cameras=("top", "wrist"))
    env.reset(seed=0)
    expert = make_expert(env)
    env.step(expert.act())  # warm-up: GL context creation
    n, seed, t0 = 0, 1, time.perf_counter()
    while n < frames:
        _, _, term, trunc, _ = env.step(expert.act())
        n += 1
        if term or trunc:
            env.reset(seed=seed)
            expert = make_expert(env)
            seed += 1
    return n / (time.perf_counter() - t0)


def recording_frames_per_second(image_size: int, episodes: int = 6) -> float:
    import lerobot.datasets.compute_stats  # noqa: F401  (import cost is not per-frame cost)

    from smolmem.sim.record import RecordConfig, record_dataset

    tmp = Path(tempfile.mkdtemp())
    try:
        t0 = time.perf_counter()
        ds = record_dataset(RecordConfig(repo_id="bench/rec", root=tmp / "ds", task="PickPlace", episodes=episodes,
                                         image_size=image_size))
        return ds.meta.total_frames / (time.perf_counter() - t0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/twin_throughput.json"))
    args = p.parse_args()
    rows = []
    for robot in ("so101", "so100"):
        rows.append({"what": "physics steps/s (no rendering)", "robot": robot,
                     "value": round(physics_steps_per_second(robot))})
        for task in ("PickPlace", "CueRecall", "Conveyor"):
            rows.append({"what": f"expert frames/s, 2 x {args.image_size}px, {task}", "robot": robot,
                         "value": round(expert_frames_per_second(robot, task, args.image_size, args.frames), 1)})
    rows.append({"what": f"recorded frames/s incl. LeRobot dataset + AV1 video, 2 x {args.image_size}px",
                 "robot": "so101", "value": round(recording_frames_per_second(args.image_size), 1)})
    print(f"{'measure':62s} {'robot':6s} {'value':>10s}")
    for r in rows:
        print(f"{r['what']:62s} {r['robot']:6s} {r['value']:>10}")
    meta = {**machine_record(), "cpus": os.cpu_count(), "mujoco": mujoco.__version__,
            "MUJOCO_GL": os.environ.get("MUJOCO_GL"), "load_avg": os.getloadavg()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
