"""PickPlace success by how far the named cube is turned: does a policy (told, or through a perception) lose
the turned cubes? Reads `smolmem eval` results, re-creates each seed's layout; prints a table, writes JSON.

    .venv/bin/python benchmarks/success_by_yaw.py told=outputs/eval_told/eval_info.json \\
        seen=outputs/eval_seen/eval_info.json [--perception outputs/demo/<date>/perception/model]

Each LABEL=FILE is one `smolmem eval` run on SO101PickPlace (or SO100); a label given twice joins the files'
episodes. The cube's yaw is drawn within ±45° (`smolmem/sim/tasks/pick_place.py`); the bins are its |yaw|.
With --perception the table also gives that perception's yaw error (RMS, mod 90°) per bin, on the same seeds'
first frames.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

BINS_DEG = (0, 15, 30, 45)


def layouts(task: str, seeds: list[int], perception: str | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The true cube yaw of each seed (radians) and, with a perception, what it sees there."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym

    import smolmem.sim  # noqa: F401  (registers the twins)
    from smolmem.perception import LayoutPerception

    model = LayoutPerception.load(perception) if perception else None
    env = gym.make(f"smolmem/{task}", image_size=model.config.image_size if model else 64,
                   cameras=tuple(model.config.cameras) if model else ("top",), environment_state="layout")
    true, seen = [], []
    try:
        for seed in seeds:
            obs, _ = env.reset(seed=int(seed))
            true.append(obs["environment_state"][3])
            if model:
                seen.append(model.predict(obs["pixels"], env.unwrapped.instruction)[3])
    finally:
        env.close()
    return np.array(true), (np.array(seen) if model else None)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=EVAL_INFO_JSON")
    p.add_argument("--perception", default=None, help="a layout perception folder: also its yaw error per bin")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/success_by_yaw.json"))
    args = p.parse_args()
    runs = {}
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep:
            p.error(f"{item!r}: give LABEL=PATH/eval_info.json")
        run = json.loads(Path(path).read_text())
        if label in runs:  # the same label again: more seeds of one run (e.g. a demo's 30 and 70 more)
            runs[label]["per_episode"] += run["per_episode"]
        else:
            runs[label] = run
    tasks = {r["task"] for r in runs.values()}
    if len(tasks) != 1 or "PickPlace" not in next(iter(tasks)):
        p.error(f"the runs must all be of one PickPlace task; they are {sorted(tasks)}")
    seeds = sorted({e["seed"] for r in runs.values() for e in r["per_episode"]})
    yaw, seen = layouts(next(iter(tasks)), seeds, args.perception)
    by_seed = dict(zip(seeds, np.degrees(np.abs(yaw)), strict=True))
    edges = list(zip(BINS_DEG[:-1], BINS_DEG[1:], strict=True))
    names = [f"{lo}-{hi} deg" for lo, hi in edges]

    def bin_of(deg: float) -> int:
        return min(len(edges) - 1, int(np.searchsorted(BINS_DEG[1:], deg, side="right")))

    table = {}
    for label, run in runs.items():
        counts = [[0, 0] for _ in edges]
        for e in run["per_episode"]:
            c = counts[bin_of(by_seed[e["seed"]])]
            c[0] += bool(e["success"])
            c[1] += 1
        table[label] = {name: {"successes": k, "n": n} for name, (k, n) in zip(names, counts, strict=True)}
    perception_err = None
    if seen is not None:
        err = np.degrees((seen - yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
        bins = np.array([bin_of(d) for d in np.degrees(np.abs(yaw))])
        perception_err = {name: float(np.sqrt(np.mean(err[bins == i] ** 2))) if (bins == i).any() else None
                          for i, name in enumerate(names)}
    w = max(16, *(len(k) + 2 for k in table))
    print(f"{'run':<{w}}" + "".join(f"{n:>14}" for n in names) + f"{'all':>10}")
    for label, row in table.items():
        k, n = sum(c["successes"] for c in row.values()), sum(c["n"] for c in row.values())
        print(f"{label:<{w}}" + "".join(f"{c['successes']:>9}/{c['n']:<4}" for c in row.values()) + f"{k:>6}/{n}")
    if perception_err:
        print(f"{'perception RMS':<{w}}" + "".join(f"{'-' if v is None else f'{v:.1f} deg':>14}"
                                                 for v in perception_err.values()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"runs": args.runs,
                               "bins_deg": BINS_DEG, "table": table, "perception": args.perception,
                               "perception_yaw_rms_deg": perception_err}, indent=1) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
