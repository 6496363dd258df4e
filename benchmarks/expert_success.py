"""Scripted-expert success rate per task and arm over seeded episodes; prints a table and writes JSON.

    .venv/bin/python benchmarks/expert_success.py --episodes 100
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import gymnasium as gym

import smolmem.sim  # noqa: F401
from smolmem.numerics.cpu import machine_record
from smolmem.sim.experts import run_expert_episode


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/expert_success.json"))
    args = p.parse_args()
    rows = []
    for robot in ("SO101", "SO100"):
        for task in ("PickPlace", "CueRecall", "Conveyor"):
            env = gym.make(f"smolmem/{robot}{task}-v0", image_size=64, cameras=("top",))
            t0 = time.perf_counter()
            failed = [s for s in range(args.episodes) if not run_expert_episode(env, seed=s)]
            env.close()
            rows.append({"robot": robot, "task": task, "episodes": args.episodes, "n": args.episodes,
                         "successes": args.episodes - len(failed), "failed_seeds": failed,
                         "seconds": round(time.perf_counter() - t0, 1)})
            r = rows[-1]
            print(f"{robot:6s} {task:10s} {r['successes']:4d}/{args.episodes}  ({r['seconds']} s)", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": platform.platform(), "meta": machine_record(), "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
