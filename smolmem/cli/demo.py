"""`smolmem demo`: the main job on an embedded default (no network, no GPU): record, train, evaluate, report."""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="record -> train (memory on/off) -> evaluate -> report, on a CPU",
                       description="Records scripted CueRecall and PickPlace demonstrations in the SO-101 twin, "
                                   "trains the nano SmolMem policy with memory on and off under the same budget "
                                   "on CueRecall, and for PickPlace one checkpoint that sees: learnt from the "
                                   "PickPlace recording alone (cameras, joints, actions, task strings, and where "
                                   "the gripper closed and opened by the arm's kinematics), with no simulator "
                                   "state. Evaluates them on held-out seeds and writes report.md with plots, "
                                   "videos and a Rerun recording. Re-running the same command resumes an "
                                   "interrupted demo.")
    p.add_argument("--output", type=Path, default=None,
                   help="output folder (default outputs/demo/<date>; an existing demo folder is resumed)")
    p.add_argument("--quick", action="store_true", help="a few-minute smoke run (tiny data and training)")
    p.add_argument("--budget-minutes", type=float, default=None,
                   help="scale data, training and evaluation to about this many minutes (the default plan prints its "
                        "estimate for this CPU first)")
    p.add_argument("--steps", type=int, default=None,
                   help="training steps of the memory-on and memory-off policies, keeping the default data "
                        "(default 800, or 1300 with --no-seeing; notes/results-history.md has other step counts)")
    p.add_argument("--seeing", action=argparse.BooleanOptionalAction, default=True,
                   help="PickPlace on pixels by the route a real arm's recording allows (default). --no-seeing: the "
                        "memory-on and memory-off policies learn PickPlace from the images beside CueRecall "
                        "instead, and get 0%% on it (notes/results-history.md)")
    p.add_argument("--world-model", action="store_true",
                   help="also train the world model and use its imagination (~60%% slower policy steps on a CPU)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from smolmem.demo.pipeline import Demo
    from smolmem.demo.plan import plan_for
    from smolmem.errors import SmolMemError

    out = args.output or Path("outputs/demo") / dt.date.today().isoformat()
    plan = plan_for(out, budget_minutes=args.budget_minutes, quick=args.quick, world_model=args.world_model,
                    seeing=args.seeing)
    if args.steps is not None:
        if args.steps < 1:
            raise SmolMemError(f"--steps must be at least 1 (got {args.steps})")
        plan.steps = args.steps
    Demo(plan, say=print).run()
    return 0
