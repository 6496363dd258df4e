"""`smolmem perception label | train | attach`: a layout perception (where the named object and its goal are),
learnt from a recording's own kinematics or from twin renders, and made part of a policy's checkpoint."""

from __future__ import annotations

import argparse
from pathlib import Path

from smolmem.errors import SmolMemError
from smolmem.perception import tuned


def add_parser(sub) -> None:
    p = sub.add_parser("perception", help="layout perception: see where the object and goal are")
    s = p.add_subparsers(dest="perception_command", required=True, metavar="SUBCOMMAND")
    lb = s.add_parser("label", help="label a pick-and-place recording with where the gripper closed and opened",
                      description="Reads each episode's joints and gripper command, finds where the gripper closed on "
                                  "the object and opened over the goal, and writes a copy of the dataset whose "
                                  "observation.environment_state holds those points (forward kinematics of the "
                                  "arm: no simulator state; any the dataset had is dropped).")
    _dataset_args(lb)
    lb.add_argument("--out-root", type=Path, required=True, help="folder of the labelled copy (must not exist)")
    lb.set_defaults(func=cmd_label)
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
    tr.add_argument("--seed", type=int, default=0, help="initialisation, batches, augmentation and the held-out "
                                                        "episodes (default 0)")
    tr.add_argument("--dataset-root", type=Path, default=None,
                    help="learn from this recording's first frames, labelled by the arm's kinematics, instead of "
                         "twin renders labelled by the simulator")
    tr.add_argument("--repo-id", default=None, help="with --dataset-root: the dataset's id (informative)")
    tr.add_argument("--calibrated", action="store_true",
                    help="with --dataset-root: the cameras' poses are known (the twin's rig), so the keypoints are "
                         "taught where the grasp and release points appear and the top camera places them by "
                         "geometry")
    tr.add_argument("--frames-per-episode", type=int, default=tuned.RECORDING_FRAMES_PER_EPISODE,
                    help=f"with --dataset-root: frames read before each grasp (default {tuned.RECORDING_FRAMES_PER_EPISODE}, "
                         "every 4th)")
    tr.add_argument("--shift-px", type=int, default=None,
                    help="with --calibrated: shift augmentation of the top image, in pixels (default "
                         f"{tuned.RECORDING_SHIFT_PX} at 128 px, scaled with --image-size)")
    tr.add_argument("--relocate", type=float, default=None,
                    help="with --calibrated: share of top images whose object is moved to another spot of the "
                         f"table, its label with it (default {tuned.RECORDING_RELOCATE}; 0: off)")
    tr.add_argument("--locate-px", type=int, default=None,
                    help="with --calibrated: side in pixels of the full-resolution window the object is found again "
                         f"in before its ray is cast (default {tuned.RECORDING_LOCATE_PX} at 128 px, scaled with "
                         "--image-size; 0: the coarse peak alone)")
    tr.add_argument("--find-object", action=argparse.BooleanOptionalAction, default=None,
                    help="with --calibrated: the keypoints find the object itself, where it sat between the open "
                         "jaws, and the grasp point is placed from it (default "
                         f"{'on' if tuned.RECORDING_FIND_OBJECT else 'off'}; --no-find-object: they find the grasp point)")
    tr.add_argument("--arm-reference", action=argparse.BooleanOptionalAction, default=None,
                    help="with --calibrated: find the arm's tool in the top image and correct the camera's "
                         "calibration by how far off it appears, at each episode's first frame (default "
                         f"{'on' if tuned.RECORDING_ARM_REFERENCE else 'off'})")
    tr.add_argument("--test-shift-px", type=int, default=None,
                    help="with --calibrated: at run time the top image is also read moved by this many pixels each "
                         f"way and the nine readings averaged (default {tuned.RECORDING_TEST_SHIFT_PX}; 0: read once)")
    tr.add_argument("--wrist-pool", type=int, default=None,
                    help="with --calibrated: the wrist camera's stem reads its image averaged over N x N pixels "
                         f"(default {tuned.RECORDING_STEM_POOL['wrist']}; 1: full resolution). Every output comes "
                         "from the top camera; the wrist only teaches the shared instruction encoder")
    tr.add_argument("--heatmap-weight", type=float, default=None,
                    help=f"weight of the keypoint targets' loss (default {tuned.RENDER_HEATMAP_WEIGHT} on renders, "
                         f"{tuned.RECORDING_HEATMAP_WEIGHT} with --calibrated)")
    tr.set_defaults(func=cmd_train)
    at = s.add_parser("attach", help="make a perception part of a policy told the layout: one checkpoint on pixels",
                      description="Writes a copy of a SmolMem checkpoint trained with --policy.use_environment_state"
                                  "=true that carries the perception: when no environment state is given (lerobot-"
                                  "eval on a twin that renders pixels only, a real arm), it perceives the layout "
                                  "in the first frame of each episode.")
    at.add_argument("--policy", type=Path, required=True, help="the policy's pretrained_model folder")
    at.add_argument("--perception", type=Path, required=True, help="a perception's model folder")
    at.add_argument("--output", type=Path, required=True, help="the new checkpoint folder (must not exist)")
    at.add_argument("--test-shift-px", type=int, default=None,
                    help="override the perception's test-time shifts (pixels each way; 0: read once)")
    at.set_defaults(func=cmd_attach)


def _dataset_args(p) -> None:
    p.add_argument("--repo-id", default="local/dataset", help="dataset id, USER/NAME")
    p.add_argument("--root", type=Path, required=True, help="dataset folder")
    p.add_argument("--robot", default="so101", help="the arm that recorded it: so101 or so100 (default so101)")


def cmd_label(args) -> int:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.perception.kinematic import write_kinematic_dataset

    if not (args.root / "meta" / "info.json").is_file():
        raise SmolMemError(f"{args.root} is not a LeRobot dataset (no meta/info.json)")
    out = write_kinematic_dataset(LeRobotDataset(args.repo_id, root=args.root), args.out_root, args.robot.lower())
    print(f"labelled {out.meta.total_episodes} episodes: {args.out_root}")
    return 0


def _check_test_shift(px: int | None) -> None:
    if px is not None and not 0 <= px <= 4:
        raise SmolMemError(f"--test-shift-px must be 0 (off) to 4 pixels (got {px})")


def cmd_attach(args) -> int:
    from smolmem.perception.attach import attach_to_checkpoint

    _check_test_shift(args.test_shift_px)
    out = attach_to_checkpoint(args.policy, args.perception, args.output, test_shift_px=args.test_shift_px)
    print(f"checkpoint with its own perception: {out}")
    print(f"  lerobot-eval --policy.path={out} --env.type=smolmem --env.task=SO101PickPlace-v0")
    return 0


def cmd_train(args) -> int:
    from smolmem.perception.train import PerceptionTrainSpec, recording_spec, train_layout_perception
    from smolmem.sim.tasks import TASKS

    if args.task not in TASKS:
        raise SmolMemError(f"unknown task {args.task!r}: choose one of {sorted(TASKS)}")
    if args.calibrated and args.dataset_root is None:
        raise SmolMemError("--calibrated labels a recording's frames: it needs --dataset-root (renders are labelled "
                           "in every camera already)")
    calibrated = args.calibrated and args.dataset_root is not None
    for name in ("layouts", "val_layouts", "steps", "batch_size", "frames_per_episode"):
        if getattr(args, name) < 1:
            raise SmolMemError(f"--{name.replace('_', '-')} must be at least 1")
    if args.relocate is not None and not 0 <= args.relocate <= 1:
        raise SmolMemError(f"--relocate is a share of the images, 0 to 1 (got {args.relocate})")
    if args.locate_px is not None and args.locate_px != 0 and not 8 <= args.locate_px <= args.image_size // 2:
        raise SmolMemError(f"--locate-px must be 0 (off) or 8 to {args.image_size // 2} pixels (got {args.locate_px})")
    _check_test_shift(args.test_shift_px)
    if args.wrist_pool is not None and not 1 <= args.wrist_pool <= 8:
        raise SmolMemError(f"--wrist-pool must be 1 (full resolution) to 8 (got {args.wrist_pool})")
    common = {"task": args.task, "seed": args.seed, "steps": args.steps, "batch_size": args.batch_size,
              "lr": args.lr, "cameras": args.cameras.split(","), "eval_every": max(1, min(250, args.steps))}
    if args.dataset_root is None:
        spec = PerceptionTrainSpec(output_dir=args.output, robot=args.robot.lower(), layouts=args.layouts,
                                   val_layouts=args.val_layouts, image_size=args.image_size,
                                   heatmap_weight=tuned.RENDER_HEATMAP_WEIGHT if args.heatmap_weight is None
                                   else args.heatmap_weight, **common)
    else:
        chosen = {"shift_px": args.shift_px, "relocate": args.relocate, "find_object": args.find_object,
                  "arm_reference": args.arm_reference, "locate_px": args.locate_px,
                  "test_shift_px": args.test_shift_px,
                  "stem_pool": None if args.wrist_pool is None else {"wrist": args.wrist_pool}} if calibrated else {}
        spec = recording_spec(args.output, args.dataset_root, repo_id=args.repo_id, robot=args.robot.lower(),
                              image_size=args.image_size, calibrated=calibrated,
                              frames_per_episode=args.frames_per_episode, heatmap_weight=args.heatmap_weight,
                              **chosen, **common)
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
