"""`smolmem curate inspect | validate | repair | cameras | units | caption | merge | resample | push`: LeRobot dataset curation.

Every subcommand names its dataset as `smolmem sim record` does (--repo-id, --root); one that writes takes
--out-root DIR (a new dataset) or --in-place (atomic, with a backup until it succeeds), and --dry-run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    p = sub.add_parser("curate", help="inspect, validate, repair, rename cameras, convert units, caption, merge, push",
                       description="Curation of LeRobot v3 datasets. A source is never left half-modified: results "
                                   "are written beside it and checked to load with LeRobotDataset first.")
    s = p.add_subparsers(dest="curate_command", required=True, metavar="SUBCOMMAND")

    c = s.add_parser("inspect", help="features, cameras, fps, tasks, joint units and every problem found")
    _source(c)
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.add_argument("--roles", type=Path, default=None, help="camera role table (default datasets/camera_roles.toml)")
    c.set_defaults(func=cmd_inspect)

    c = s.add_parser("validate", help="find empty, short, NaN, out-of-range, jumpy, idle, black or frozen episodes")
    _source(c)
    _validate_args(c)
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=cmd_validate)

    c = s.add_parser("repair", help="remove the episodes `validate` finds errors in; recompute stats")
    _source(c)
    _validate_args(c)
    _target(c)
    c.add_argument("--also", default="", help="also remove episodes with these warnings: jump, idle (comma-separated)")
    c.set_defaults(func=cmd_repair)

    c = s.add_parser("cameras", help="rename camera keys to roles (top, front, side, wrist) or camera1..N, on disk",
                     description="Renames observation.images.<name> in meta/info.json, stats, episode metadata and "
                                 "the video folders (no re-encoding). Roles come from --map or are inferred from "
                                 "datasets/camera_roles.toml.")
    _source(c)
    _target(c)
    c.add_argument("--map", default=None, help="explicit renames OLD=NEW[,OLD=NEW]; the others are inferred")
    c.add_argument("--style", default="roles", choices=["roles", "numbered", "smolvla"],
                   help="roles (top, front, side, wrist), numbered (camera1..N in that order) or smolvla (camera1..N "
                        "as SmolVLA's pretraining named them: top, wrist, side, then front)")
    c.add_argument("--accept-guesses", action="store_true", help="apply low-confidence roles too (e.g. laptop -> front)")
    c.add_argument("--roles", type=Path, default=None, help="camera role table (default datasets/camera_roles.toml)")
    c.set_defaults(func=cmd_cameras)

    c = s.add_parser("units", help="declare or convert the body joints' units (degrees or -100..100)",
                     description="LeRobot 0.6.1 records SO arms' body joints in degrees; older versions wrote "
                                 "-100..100 under the same names. --declare stamps what a dataset holds; --to "
                                 "converts it with the arm's LeRobot calibration file.")
    _source(c)
    _target(c)
    c.add_argument("--to", default=None, choices=["degrees", "range_m100_100"], help="convert to this convention")
    c.add_argument("--calibration", type=Path, default=None, help="the recording arm's LeRobot calibration .json")
    c.add_argument("--from", dest="assume", default=None, choices=["degrees", "range_m100_100"],
                   help="what the dataset holds, when it cannot be inferred")
    c.add_argument("--declare", default=None, choices=["degrees", "range_m100_100"],
                   help="only record the convention in meta/info.json")
    c.set_defaults(func=cmd_units)

    c = s.add_parser("caption", help="write short instructions for episodes whose task is missing or a placeholder",
                     description="Shows a few key frames of each such episode to an image-text-to-text model in "
                                 "process (CPU) and writes its one-sentence answer as the episode's task. Answers "
                                 "are cached per episode: a rerun, or the real run after --dry-run, is free.")
    _source(c)
    _target(c)
    c.add_argument("--model", default=None, help="Hub id or local folder (default HuggingFaceTB/SmolVLM2-500M-Video-Instruct)")
    c.add_argument("--camera", default=None, help="camera to look through (default the first)")
    c.add_argument("--frames", type=int, default=3, help="key frames per episode (default 3)")
    c.add_argument("--batch-size", type=int, default=4, help="episodes per model call (default 4)")
    c.add_argument("--all", action="store_true", help="caption every episode, not only those that need it")
    c.set_defaults(func=cmd_caption)

    c = s.add_parser("merge", help="merge datasets that differ in camera names, robot type (SO-100/101) or units")
    c.add_argument("--dataset", action="append", required=True, metavar="REPO_ID=ROOT[@CALIBRATION]",
                   help="a source (repeat); @CALIBRATION converts its joint units when they differ")
    c.add_argument("--repo-id", required=True, help="id of the merged dataset")
    c.add_argument("--out-root", type=Path, required=True, help="folder of the merged dataset (must not exist)")
    c.add_argument("--units", default="degrees", choices=["degrees", "range_m100_100"], help="default degrees")
    c.add_argument("--robot-type", default=None, help="robot_type of the result (default the first dataset's)")
    c.add_argument("--roles", type=Path, default=None, help="camera role table (default datasets/camera_roles.toml)")
    c.add_argument("--dry-run", action="store_true", help="print the plan, write nothing")
    c.add_argument("--resample", action="store_true",
                   help="resample faster recordings to the slowest fps (whole ratios: keeps every k-th frame)")
    c.set_defaults(func=cmd_merge)

    c = s.add_parser("align", help="put a real arm's dataset in the twin's frame (its `smolmem hw align` file)")
    _source(c)
    _target(c)
    c.add_argument("--alignment", type=Path, required=True, help="the arm's <id>.twin_alignment.json")
    c.set_defaults(func=cmd_align)

    c = s.add_parser("resample", help="lower the frame rate by a whole ratio (keeps every k-th frame)",
                     description="Writes a new dataset at --fps, keeping every k-th recorded frame with its state, "
                                 "action and images; videos are encoded anew.")
    _source(c)
    _target(c)
    c.add_argument("--fps", type=int, required=True, help="the new frame rate (the old one divided by a whole number)")
    c.set_defaults(func=cmd_resample)

    c = s.add_parser("push", help="upload to the Hub with a dataset card (robot, cameras, tasks, curation steps)")
    _source(c)
    c.add_argument("--private", action="store_true", help="create the Hub repository private")
    c.add_argument("--tags", default="", help="extra tags, comma-separated")
    c.add_argument("--card-only", action="store_true", help="print the card's description, upload nothing")
    c.set_defaults(func=cmd_push)


def _quiet(args) -> None:
    """LeRobot's editing functions draw a bar per video file and per table: the console shows smolmem's lines."""
    if not getattr(args, "verbose", False):
        os.environ.setdefault("TQDM_DISABLE", "1")


def _source(p) -> None:
    p.add_argument("--repo-id", default="local/dataset", help="dataset id, USER/NAME")
    p.add_argument("--root", type=Path, default=None, help="local dataset folder (default: LeRobot's cache of the id)")


def _target(p) -> None:
    p.add_argument("--out-root", type=Path, default=None, help="write the result as a new dataset here")
    p.add_argument("--in-place", action="store_true", help="replace the source (atomically, with a backup)")
    p.add_argument("--dry-run", action="store_true", help="print what would change, write nothing")


def _validate_args(p) -> None:
    p.add_argument("--no-videos", action="store_true", help="check the frame tables only (no video decoding)")
    p.add_argument("--min-seconds", type=float, default=1.0, help="shorter episodes are errors (default 1)")
    p.add_argument("--max-jump", type=float, default=30.0, help="action change per frame reported as a jump (default 30)")
    p.add_argument("--idle-seconds", type=float, default=2.0, help="idle start/end longer than this is reported (default 2)")


def _settings(args):
    from smolmem.curate.validation import ValidateSettings

    return ValidateSettings(min_seconds=args.min_seconds, max_jump=args.max_jump, idle_seconds=args.idle_seconds,
                            videos=not args.no_videos)


def _target_of(args):
    from smolmem.curate.operations import Target

    if not args.dry_run and args.in_place == (args.out_root is not None):
        raise SmolMemError("say where the result goes: --out-root DIR (a new dataset) or --in-place (or --dry-run)")
    return Target(out_root=args.out_root, in_place=args.in_place, dry_run=args.dry_run)


def _where(args) -> str:
    return "(dry run: nothing written)" if args.dry_run else f"-> {args.out_root or args.root or args.repo_id}"


class _Bar:
    """A progress bar that appears with the first progress report (not before a model has loaded)."""

    def __init__(self, desc: str, unit: str):
        self.desc, self.unit, self.bar = desc, unit, None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(desc=self.desc, unit=self.unit, total=total, disable=False)  # LeRobot's bars are off
        self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _bar(desc: str, unit: str) -> tuple[_Bar, _Bar]:
    bar = _Bar(desc, unit)
    return bar, bar


def cmd_inspect(args) -> int:
    _quiet(args)
    from smolmem.curate.inspection import format_report
    from smolmem.curate.operations import inspect

    report = inspect(args.repo_id, args.root, args.roles)
    print(json.dumps(report.to_dict(), indent=2, default=str) if args.json else format_report(report))
    return 0


def cmd_validate(args) -> int:
    _quiet(args)
    from smolmem.curate.operations import validate
    from smolmem.curate.validation import format_validation

    bar, progress = _bar("decoding videos", "file")
    report = validate(args.repo_id, args.root, _settings(args), progress)
    bar.close()
    print(json.dumps(report.to_dict(), indent=2) if args.json else format_validation(report))
    return 1 if report.bad_episodes else 0


def cmd_repair(args) -> int:
    _quiet(args)
    from smolmem.curate.operations import repair
    from smolmem.curate.validation import KINDS, format_validation

    also = tuple(filter(None, (a.strip() for a in args.also.split(","))))
    unknown = [a for a in also if a not in KINDS]
    if unknown:
        raise SmolMemError(f"--also takes jump, idle; not {', '.join(unknown)}")
    bar, progress = _bar("decoding videos", "file")
    report, removed = repair(args.repo_id, args.root, _target_of(args), _settings(args), also, progress)
    bar.close()
    print(format_validation(report))
    if not removed:
        print("nothing to remove")
    else:
        print(f"{'would remove' if args.dry_run else 'removed'} {len(removed)} episodes: {removed} {_where(args)}")
    return 0


def cmd_cameras(args) -> int:
    _quiet(args)
    from smolmem.curate.cameras import parse_map
    from smolmem.curate.operations import rename_cameras

    plan = rename_cameras(args.repo_id, args.root, _target_of(args), parse_map(args.map), args.style,
                          args.accept_guesses, args.roles)
    for p in plan:
        print(f"  {p.old:<24} -> {p.new:<10} ({p.confidence}{f', role {p.role}' if p.role and p.role != p.new else ''})")
    print("nothing to rename" if all(p.old == p.new for p in plan) else f"cameras renamed {_where(args)}")
    return 0


def cmd_units(args) -> int:
    _quiet(args)
    from smolmem.curate.operations import units

    finding, done = units(args.repo_id, args.root, _target_of(args), args.to, args.calibration, args.declare, args.assume)
    print(f"joint units found: {finding.convention} ({'; '.join(finding.evidence)})")
    print(f"{done} {_where(args)}")
    return 0


def cmd_caption(args) -> int:
    _quiet(args)
    from smolmem.curate import captions
    from smolmem.curate.operations import caption

    bar, progress = _bar("captioning", "ep")
    changes = caption(args.repo_id, args.root, _target_of(args), model=args.model or captions.DEFAULT_MODEL,
                      camera=args.camera, frames=args.frames, batch_size=args.batch_size, all_episodes=args.all,
                      progress=progress)
    bar.close()
    if not changes:
        print("every episode has a usable task: nothing to caption (--all captions them anyway)")
    for c in changes:
        new = c.new if c.new else "(no usable answer: kept)"
        print(f"  episode {c.episode:>4}: {c.old!r} -> {new!r}{' (cached)' if c.cached else ''}")
    if changes:
        print(f"{sum(1 for c in changes if c.new)} tasks {_where(args)}")
    return 0


def cmd_merge(args) -> int:
    _quiet(args)
    from smolmem.curate.merge import Source
    from smolmem.curate.operations import merge

    sources = []
    for item in args.dataset:
        if "=" not in item:
            raise SmolMemError(f"--dataset {item!r} is not REPO_ID=ROOT[@CALIBRATION]")
        repo, rest = item.split("=", 1)
        root, _, cal = rest.partition("@")
        sources.append(Source(repo, Path(root), Path(cal) if cal else None))
    plans = merge(sources, args.repo_id, args.out_root, args.units, args.robot_type, args.roles, args.dry_run,
                  args.resample)
    for p in plans:
        renames = ", ".join(f"{r.old}->{r.new}" for r in p["renames"] if r.old != r.new) or "cameras as they are"
        print(f"  {p['source'].repo_id}: {p['meta'].total_episodes} episodes, {p['meta'].robot_type}, {renames}, "
              f"units {p['units']} ({p['unit_action']})"
              + (f", {p['meta'].fps} -> {p['resample_to']} fps" if p["resample_to"] else ""))
    print("(dry run: nothing written)" if args.dry_run else f"merged -> {args.out_root}")
    return 0


def cmd_align(args) -> int:
    from smolmem.curate.operations import align_to_twin

    offsets = align_to_twin(args.repo_id, args.root, _target_of(args), args.alignment)
    print("offsets: " + ", ".join(f"{m} {o:+.1f}" for m, o in offsets.items()) + f" {_where(args)}")
    return 0


def cmd_resample(args) -> int:
    from smolmem.curate.operations import resample

    bar, progress = _bar("resampling", "ep")
    kept = resample(args.repo_id, args.root, _target_of(args), args.fps, progress)
    bar.close()
    print(f"{kept} frames at {args.fps} fps {_where(args)}")
    return 0


def cmd_push(args) -> int:
    _quiet(args)
    from smolmem.curate.push import push_dataset, render_description
    from smolmem.curate.store import open_dataset, open_meta

    if args.card_only:
        print(render_description(open_meta(args.repo_id, args.root)))
        return 0
    url = push_dataset(open_dataset(args.repo_id, args.root), private=args.private,
                       tags=[t for t in args.tags.split(",") if t])
    print(f"pushed: {url}")
    return 0
