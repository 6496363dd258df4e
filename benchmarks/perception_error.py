"""How far a layout perception's cube and goal are from the twin's truth on fresh layouts, read once, read with
test-time shifts, or as the average of several perceptions. Diagnosis only: the truth comes from the simulator,
which no training or evaluation of the product route sees. Prints a table, writes JSON.

    .venv/bin/python benchmarks/perception_error.py outputs/recipes/so101_pixels_from_recording/perception/model \\
        [more perception folders: also their average] --shifts 0,1,2 --seed 100000 --layouts 200

With --eval (a `smolmem eval` of a checkpoint carrying the first perception, on the same seeds) it also gives
that run's success by how far off the perception put the cube: how much a better perception would buy.

The truth is moved to what the perception predicts: the grasp point, `object_ahead` behind the cube along its
heading (a recording's labels are where the gripper closed). Use the validation seed block (100000, …) to choose a
setting; the test block is for reporting a policy's success, not for this.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def errors(pred: np.ndarray, true: np.ndarray) -> dict[str, float]:
    from smolmem.perception.model import position_error_cm
    from smolmem.schema import OBJECT_XY

    cube = 100 * np.linalg.norm(pred[:, OBJECT_XY] - true[:, OBJECT_XY], axis=1)
    rms = position_error_cm(pred, true)
    return {"cube_median_cm": round(float(np.median(cube)), 3), "cube_p90_cm": round(float(np.quantile(cube, 0.9)), 3),
            "within_1cm_pc": round(100 * float(np.mean(cube <= 1.0)), 1),
            "goal_xy_rms_cm": round(rms["goal_xy_cm"], 3), "yaw_rms_deg": round(rms["object_yaw_deg"], 2)}


def success_by_error(pred: np.ndarray, true: np.ndarray, eval_info: Path, seed: int,
                     edges: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 100.0)) -> dict:
    """Episodes of a `smolmem eval` run binned by the perception's cube error on their seeds, with successes."""
    from smolmem.schema import OBJECT_XY

    cube = 100 * np.linalg.norm(pred[:, OBJECT_XY] - true[:, OBJECT_XY], axis=1)
    episodes = json.loads(eval_info.read_text())["per_episode"]
    error, success = [], []
    for e in episodes:
        if seed <= e["seed"] < seed + len(cube):
            error.append(cube[e["seed"] - seed])
            success.append(bool(e["success"]))
    if not error:
        raise SystemExit(f"{eval_info} has no episode on seeds {seed}-{seed + len(cube) - 1}")
    error, success = np.array(error), np.array(success)
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        k = (error >= lo) & (error < hi)
        bins.append({"cube_error_cm": [lo, hi], "n": int(k.sum()), "successes": int(success[k].sum())})
    return {"eval": str(eval_info), "bins": bins}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("perceptions", nargs="+", type=Path, help="layout perception model folders")
    p.add_argument("--robot", default="so101")
    p.add_argument("--task", default="PickPlace")
    p.add_argument("--seed", type=int, default=100000, help="first layout seed (default: the validation block)")
    p.add_argument("--layouts", type=int, default=200)
    p.add_argument("--shifts", default="0,1,2", help="test_shift_px values to compare (comma-separated)")
    p.add_argument("--eval", type=Path, default=None,
                   help="eval_info.json of a run of the first perception's checkpoint on these seeds: success by "
                        "cube error (at the first --shifts value)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/perception_error.json"))
    args = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from smolmem.numerics.cpu import machine_record
    from smolmem.perception.data import render_layouts
    from smolmem.perception.model import LayoutPerception, decode_targets
    from smolmem.perception.train import predict_targets
    from smolmem.schema import OBJECT_XY, OBJECT_YAW

    torch.set_num_threads(os.cpu_count() or 1)
    models = [LayoutPerception.load(f) for f in args.perceptions]
    first = models[0].config
    frames = render_layouts(args.task, args.robot, list(range(args.seed, args.seed + args.layouts)), first.cameras,
                            first.image_size, desc="render layouts")
    truth = frames.states.copy()
    yaw = truth[:, OBJECT_YAW]
    truth[:, OBJECT_XY] -= first.object_ahead * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)

    def state(model: LayoutPerception, targets: np.ndarray) -> np.ndarray:
        return model.config.fix_constants(decode_targets(targets))

    rows, by_error = [], None
    for shift in [int(s) for s in args.shifts.split(",")]:
        for m in models:
            m.config.test_shift_px = shift
        outs = [predict_targets(m, frames) for m in models]
        if args.eval is not None and by_error is None:
            by_error = {**success_by_error(state(models[0], outs[0]), truth, args.eval, args.seed),
                        "test_shift_px": shift}
        for folder, model, out in zip(args.perceptions, models, outs, strict=True):
            rows.append({"perception": str(folder), "test_shift_px": shift, **errors(state(model, out), truth)})
        if len(models) > 1:
            rows.append({"perception": f"average of {len(models)}", "test_shift_px": shift,
                         **errors(state(models[0], np.mean(outs, axis=0)), truth)})
    print(f"{'perception':<60} {'shift':>5} {'cube med':>8} {'p90':>6} {'<=1cm':>6} {'goal':>6} {'yaw':>6}")
    for r in rows:
        print(f"{r['perception'][-60:]:<60} {r['test_shift_px']:>5} {r['cube_median_cm']:>8.2f} "
              f"{r['cube_p90_cm']:>6.2f} {r['within_1cm_pc']:>5.0f}% {r['goal_xy_rms_cm']:>6.2f} {r['yaw_rms_deg']:>6.1f}")
    if by_error is not None:
        print(f"\nsuccess by cube error ({args.eval}, test_shift_px {by_error['test_shift_px']})")
        for b in by_error["bins"]:
            print(f"  {b['cube_error_cm'][0]:>4.1f}-{b['cube_error_cm'][1]:<4.1f} cm {b['n']:>4} episodes  "
                  f"{b['successes']:>4} succeed")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": {**machine_record(), "task": args.task, "robot": args.robot,
                                             "seeds": [args.seed, args.seed + args.layouts],
                                             "what": "layout perception error against the twin's truth "
                                                     "(grasp point), diagnosis only"},
                                    "rows": rows, **({"success_by_cube_error": by_error} if by_error else {})},
                                   indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
