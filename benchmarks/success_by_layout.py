"""PickPlace success by where the named cube lies and how it is turned: which layouts does a policy (told, or
through a perception) lose? Reads `smolmem eval` results, re-creates each seed's layout; prints a table per
measure, writes JSON. Diagnosis only: the layouts come from the simulator.

    .venv/bin/python benchmarks/success_by_layout.py told=outputs/eval_told/eval_info.json \\
        seen=outputs/eval_seen/eval_info.json [--by yaw,reach,bearing] [--perception <perception/model>]

Each LABEL=FILE is one `smolmem eval` run on SO101PickPlace (or SO100); a label given twice joins the files'
episodes. Measures: `yaw`, the cube's |yaw| (drawn within ±45°, `smolmem/sim/tasks/pick_place.py`); `reach`, its
distance from the arm's base in the table plane (cm); `bearing`, its direction from the base (degrees, 0 straight
ahead, positive to the arm's left). With --perception the yaw table also gives that perception's yaw error (RMS,
mod 90°) per bin, on the same seeds' first frames.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

BINS = {"yaw": (0, 15, 30, 45), "reach": (0, 17, 19, 21, 23, 30), "bearing": (-90, -20, -10, 0, 10, 20, 90)}
UNITS = {"yaw": "deg", "reach": "cm", "bearing": "deg"}


def layouts(task: str, seeds: list[int], perception: str | None) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Each seed's cube |yaw| (degrees), reach (cm) and bearing (degrees), its true yaw (radians) and, with a
    perception, the yaw it sees there."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym

    import smolmem.sim  # noqa: F401  (registers the twins)
    from smolmem.perception import LayoutPerception
    from smolmem.schema import OBJECT_X, OBJECT_Y, OBJECT_YAW

    x, y, yaw = OBJECT_X, OBJECT_Y, OBJECT_YAW
    model = LayoutPerception.load(perception) if perception else None
    env = gym.make(f"smolmem/{task}", image_size=model.config.image_size if model else 64,
                   cameras=tuple(model.config.cameras) if model else ("top",), environment_state="layout")
    states, seen = [], []
    try:
        for seed in seeds:
            obs, _ = env.reset(seed=int(seed))
            states.append(obs["environment_state"])
            if model:
                seen.append(model.predict(obs["pixels"], env.unwrapped.instruction)[yaw])
    finally:
        env.close()
    s = np.array(states)
    measures = {"yaw": np.degrees(np.abs(s[:, yaw])), "reach": 100 * np.hypot(s[:, x], s[:, y]),
                "bearing": np.degrees(np.arctan2(s[:, y], s[:, x])), "yaw_rad": s[:, yaw]}
    return measures, (np.array(seen) if model else None)


def bin_of(value: float, edges: tuple[float, ...]) -> int:
    return int(np.clip(np.searchsorted(edges[1:], value, side="right"), 0, len(edges) - 2))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=EVAL_INFO_JSON")
    p.add_argument("--by", default="yaw", help=f"comma-separated measures of {sorted(BINS)} (default yaw)")
    p.add_argument("--perception", default=None, help="a layout perception folder: also its yaw error per bin")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/success_by_layout.json"))
    args = p.parse_args()
    by = [m.strip() for m in args.by.split(",") if m.strip()]
    if not by or any(m not in BINS for m in by):
        p.error(f"--by takes measures of {sorted(BINS)}, got {args.by!r}")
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
    measures, seen = layouts(next(iter(tasks)), seeds, args.perception)
    index = {seed: i for i, seed in enumerate(seeds)}
    tables, perception_err = {}, None
    w = max(16, *(len(k) + 2 for k in runs))
    for measure in by:
        edges = BINS[measure]
        names = [f"{lo}-{hi} {UNITS[measure]}" for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
        table = {}
        for label, run in runs.items():
            counts = [[0, 0] for _ in names]
            for e in run["per_episode"]:
                c = counts[bin_of(measures[measure][index[e["seed"]]], edges)]
                c[0] += bool(e["success"])
                c[1] += 1
            table[label] = {name: {"successes": k, "n": n} for name, (k, n) in zip(names, counts, strict=True)}
        tables[measure] = table
        print(f"\nby {measure}\n{'run':<{w}}" + "".join(f"{n:>14}" for n in names) + f"{'all':>10}")
        for label, row in table.items():
            k, n = sum(c["successes"] for c in row.values()), sum(c["n"] for c in row.values())
            print(f"{label:<{w}}" + "".join(f"{c['successes']:>9}/{c['n']:<4}" for c in row.values()) + f"{k:>6}/{n}")
        if measure == "yaw" and seen is not None:
            yaw = measures["yaw_rad"]
            err = np.degrees((seen - yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
            bins = np.array([bin_of(d, edges) for d in measures["yaw"]])
            perception_err = {name: float(np.sqrt(np.mean(err[bins == i] ** 2))) if (bins == i).any() else None
                              for i, name in enumerate(names)}
            print(f"{'perception RMS':<{w}}" + "".join(f"{'-' if v is None else f'{v:.1f} deg':>14}"
                                                     for v in perception_err.values()))
    from smolmem.paths import write_atomic

    write_atomic(args.out, json.dumps({"runs": args.runs, "bins": {m: BINS[m] for m in by}, "tables": tables,
                                       "perception": args.perception, "perception_yaw_rms_deg": perception_err},
                                      indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
