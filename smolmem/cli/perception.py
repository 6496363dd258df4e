"""`smolmem perception train`: a layout perception from twin renders (where the named object and its goal are)."""

from __future__ import annotations

from pathlib import Path

from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    p = sub.add_parser("perception", help="layout perception: see where the object and goal are (twin-trained)")
    s = p.add_subparsers(dest="perception_command", required=True, metavar="SUBCOMMAND")
    tr = s.add_parser("train", help="render labelled first frames of a twin task and train a layout perception",
                      description="Resets the twin on --layouts seeds, renders the first frame, labels it with the "
                                  "simulator's layout (the named object's position and yaw, the goal's position) "
                                  "and trains a small CNN to predict it from the cameras and the instruction. "
                                  "Writes OUTPUT/model (safetensors) and OUTPUT/perception_report.json (held-out "
                                  "RMS error in cm). `smolmem eval --perception OUTPUT/model` then feeds its "
                                  "prediction to a policy trained with --policy.use_environment_state=true.")
    tr.add_argument("--robot", default="so101", help="so101 or so100 (default so101)")
    tr.add_argument("--task", default="PickPlace", help="PickPlace, CueRecall or Conveyor (default PickPlace)")
    tr.add_argument("--layouts", type=int, default=8000, help="training layouts (default 8000)")
    tr.add_argument("--val-layouts", type=int, default=200, help="held-out layouts measured (default 200)")
    tr.add_argument("--steps", type=int, default=3000, help="training steps (default 3000)")
    tr.add_argument("--batch-size", type=int, default=32, help="default 32")
    tr.add_argument("--lr", type=float, default=3e-3, help="peak learning rate (default 3e-3)")
    tr.add_argument("--cameras", default="top,wrist", help="comma-separated twin cameras (default top,wrist)")
    tr.add_argument("--image-size", type=int, default=128, help="twin camera resolution (default 128)")
    tr.add_argument("--output", type=Path, required=True, help="output folder")
    tr.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    from smolmem.perception.train import PerceptionTrainSpec, train_layout_perception
    from smolmem.sim.tasks import TASKS

    if args.task not in TASKS:
        raise SmolMemError(f"unknown task {args.task!r}: choose one of {sorted(TASKS)}")
    for name in ("layouts", "val_layouts", "steps", "batch_size"):
        if getattr(args, name) < 1:
            raise SmolMemError(f"--{name.replace('_', '-')} must be at least 1")
    spec = PerceptionTrainSpec(output_dir=args.output, task=args.task, robot=args.robot.lower(),
                               layouts=args.layouts, val_layouts=args.val_layouts, steps=args.steps,
                               batch_size=args.batch_size, lr=args.lr, cameras=args.cameras.split(","),
                               image_size=args.image_size, eval_every=max(1, min(250, args.steps)))
    report = train_layout_perception(spec)
    print(f"{'held-out RMS':<22}{'object x / y (cm)':>20}{'yaw (deg)':>11}{'goal x / y (cm)':>18}")
    for name in ("held_out", "training_fit", "predicting_the_mean"):
        e = report[name]
        print(f"{name.replace('_', ' '):<22}{e['object_x_cm']:>11.2f} / {e['object_y_cm']:<6.2f}"
              f"{e['object_yaw_deg']:>11.1f}{e['goal_x_cm']:>10.2f} / {e['goal_y_cm']:<6.2f}")
    print(f"model: {report['model']}  ({report['parameters'] / 1e3:.0f} k parameters, "
          f"{report['train_s'] / 60:.1f} min training)")
    print(f"report: {Path(args.output) / 'perception_report.json'}")
    return 0
