"""`smolmem sim ...`: record expert datasets in the twins, check the experts, view and export episodes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from smolmem.errors import SmolMemError
from smolmem.schema import ENVIRONMENT_STATE_KINDS, LAYOUT


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="MuJoCo twins of the SO100/SO101: record, check experts, view, export")
    s = p.add_subparsers(dest="sim_command", required=True, metavar="SUBCOMMAND")

    rec = s.add_parser("record", help="record scripted-expert episodes into a LeRobotDataset v3",
                       description="Record scripted-expert demonstrations in a twin into a LeRobot dataset "
                                   "(observation.state, action, observation.images.<camera> as video, fps 30). "
                                   "Interrupting keeps every finished episode; --resume continues.")
    _add_twin_args(rec)
    rec.add_argument("--episodes", type=int, default=10, help="episodes the dataset should hold (default 10)")
    rec.add_argument("--repo-id", required=True, help="dataset id, USER/NAME (used for the Hub and the cache path)")
    rec.add_argument("--root", type=Path, default=None,
                     help="dataset folder (default: $HF_LEROBOT_HOME/USER/NAME, as LeRobot)")
    rec.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED+i (default 0)")
    rec.add_argument("--resume", action="store_true", help="add episodes to an existing dataset at --root")
    rec.add_argument("--commit-every", type=int, default=10,
                     help="episodes between commits to disk (default 10; Ctrl-C always keeps finished episodes)")
    rec.add_argument("--cue-cycle", action="store_true",
                     help="CueRecall: record each layout K times, cueing each spot once, so only the cue tells the "
                          "target (layouts use seeds SEED, SEED+1, ...)")
    rec.add_argument("--environment-state", nargs="?", const=LAYOUT, choices=ENVIRONMENT_STATE_KINDS, default=None,
                     help="also record the sim's privileged observation.environment_state (object and goal "
                          "position): 'layout' (the default: held from the first frame; a policy's upper bound) or "
                          "'live' (every frame; labels for perception). LeRobot's ACT and Diffusion take it as an "
                          "input when present, so baselines on it are privileged too")
    rec.add_argument("--push", action="store_true", help="push the dataset to the Hugging Face Hub when done")
    rec.add_argument("--private", action="store_true", help="with --push: create a private dataset repo")
    rec.set_defaults(func=cmd_record)

    ex = s.add_parser("experts", help="measure the scripted experts' success rate")
    _add_twin_args(ex)
    ex.add_argument("--episodes", type=int, default=100)
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--json", type=Path, default=None, help="also write the result here")
    ex.set_defaults(func=cmd_experts)

    view = s.add_parser("view", help="show a dataset episode in Rerun (or save an .rrd)")
    _add_dataset_args(view)
    view.add_argument("--save", type=Path, default=None, help="write an .rrd file instead of spawning a viewer")
    view.set_defaults(func=cmd_view)

    export = s.add_parser("export-video", help="write a dataset episode's cameras, side by side, to an MP4")
    _add_dataset_args(export)
    export.add_argument("--out", type=Path, required=True, help="output .mp4 path")
    export.set_defaults(func=cmd_export_video)


def _add_twin_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="so101", help="so101 or so100 (default so101)")
    p.add_argument("--task", default="CueRecall",
                   help="PickPlace, CueRecall or Conveyor (default CueRecall); record: several, comma-separated, "
                        "take turns episode by episode in one multi-task dataset; TASK:N gives a task N turns "
                        "per round (CueRecall:3,PickPlace)")
    p.add_argument("--image-size", type=int, default=128, help="camera resolution, square (default 128; 256 ok)")
    p.add_argument("--cameras", default="top,wrist", help="comma-separated cameras (default top,wrist)")
    p.add_argument("--no-randomization", action="store_true", help="switch domain randomisation off")
    p.add_argument("--num-spots", type=int, default=None, help="CueRecall: number of spots K (default 3)")
    p.add_argument("--cue-steps", type=int, default=None, help="CueRecall: frames the cue is shown (default 10)")
    p.add_argument("--delay-steps", type=int, default=None,
                   help="CueRecall: frames between cue end and release (default 60, > one 50-action chunk)")


def _add_dataset_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repo-id", required=True, help="dataset id, USER/NAME")
    p.add_argument("--root", type=Path, default=None, help="dataset folder (default: LeRobot's cache)")
    p.add_argument("--episode", type=int, default=0, help="episode index (default 0)")


def _task_kwargs(args) -> dict:
    kwargs = {"num_spots": args.num_spots, "cue_steps": args.cue_steps, "delay_steps": args.delay_steps}
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    if kwargs and "CueRecall" not in args.task.split(","):
        raise SmolMemError(f"--num-spots/--cue-steps/--delay-steps only apply to CueRecall, not {args.task}")
    return kwargs


def _cameras(args) -> tuple[str, ...]:
    return tuple(c.strip() for c in args.cameras.split(",") if c.strip())


def _default_root(repo_id: str) -> Path:
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / repo_id


def _check_repo_id(repo_id: str) -> None:
    parts = repo_id.split("/")
    if len(parts) != 2 or not all(parts):
        raise SmolMemError(f"--repo-id must look like USER/NAME, got '{repo_id}'")
    if parts[1].startswith("eval_"):
        raise SmolMemError("dataset names starting with 'eval_' are reserved by LeRobot for evaluation runs")


def _validate_twin(args) -> None:
    from smolmem.sim.arms import get_arm
    from smolmem.sim.env import CAMERAS, IMAGE_SIZES
    from smolmem.sim.tasks import TASKS

    get_arm(args.robot)
    tasks = [t.split(":")[0].strip() for t in args.task.split(",")]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown or not tasks:
        raise SmolMemError(f"unknown task(s) {unknown or args.task!r}: choose from {', '.join(TASKS)} "
                           "(several, comma-separated, record a multi-task dataset)")
    if args.image_size not in IMAGE_SIZES:
        raise SmolMemError(f"--image-size {args.image_size} is not supported: choose one of {IMAGE_SIZES}")
    bad = [c for c in _cameras(args) if c not in CAMERAS]
    if bad or not _cameras(args):
        raise SmolMemError(f"camera(s) {bad or args.cameras!r} do not exist on the twin: choose from {','.join(CAMERAS)}")
    if getattr(args, "episodes", 1) < 1:
        raise SmolMemError("--episodes must be at least 1")
    if "CueRecall" in tasks:
        TASKS["CueRecall"](**_task_kwargs(args))  # validates K, cue and delay


def cmd_record(args) -> int:
    from tqdm import tqdm

    from smolmem.sim.record import RecordConfig, check_output_root, record_dataset

    _check_repo_id(args.repo_id)
    _validate_twin(args)
    root = args.root or _default_root(args.repo_id)
    check_output_root(root, args.resume)
    cfg = RecordConfig(
        repo_id=args.repo_id, root=root, robot=args.robot, task=args.task, episodes=args.episodes,
        image_size=args.image_size, cameras=_cameras(args), seed=args.seed,
        domain_randomization=not args.no_randomization, resume=args.resume, task_kwargs=_task_kwargs(args),
        commit_every=max(1, args.commit_every), cue_cycle=args.cue_cycle,
        environment_state=args.environment_state,
    )
    bar = tqdm(total=args.episodes, desc=f"recording {args.robot} {args.task}", unit="ep")
    skipped = 0

    def progress(done: int, total: int, kept: bool) -> None:
        nonlocal skipped
        skipped += not kept
        bar.n = done
        bar.set_postfix(skipped=skipped)
        bar.refresh()

    try:
        ds = record_dataset(cfg, progress=progress)
    finally:
        bar.close()
    print(f"dataset {args.repo_id}: {ds.meta.total_episodes} episodes, {ds.meta.total_frames} frames at {root}")
    if args.push:
        _push(ds, args.private)
    return 0


def _push(ds, private: bool) -> None:
    try:
        ds.push_to_hub(private=private, tags=["smolmem", "so101", "mujoco-twin"])
    except Exception as err:  # network or auth: the local dataset is complete either way
        raise SmolMemError(
            f"could not push to the Hub ({type(err).__name__}: {str(err).splitlines()[0][:160]}); the dataset is "
            f"complete at {ds.root}: run `huggingface-cli login` and retry with --resume --push"
        ) from err
    print(f"pushed to https://huggingface.co/datasets/{ds.repo_id}")


def cmd_experts(args) -> int:
    import gymnasium as gym
    from tqdm import tqdm

    from smolmem.sim import env_id
    from smolmem.sim.experts import run_expert_episode

    _validate_twin(args)
    if "," in args.task:
        raise SmolMemError("sim experts measures one task at a time: pass a single --task")
    env = gym.make(env_id(args.robot, args.task), image_size=args.image_size, cameras=_cameras(args),
                   domain_randomization=not args.no_randomization, **_task_kwargs(args))
    wins = 0
    for i in tqdm(range(args.episodes), desc=f"expert {args.robot} {args.task}", unit="ep"):
        wins += run_expert_episode(env, seed=args.seed + i)
    env.close()
    result = {"robot": args.robot, "task": args.task, "episodes": args.episodes, "successes": wins,
              "success_rate": wins / args.episodes}
    print(json.dumps(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def _load_dataset(args):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = args.root or _default_root(args.repo_id)
    if not (Path(root) / "meta" / "info.json").is_file():
        raise SmolMemError(f"no LeRobot dataset at {root}: pass --root, or record one with `smolmem sim record`")
    ds = LeRobotDataset(args.repo_id, root=root)
    if not 0 <= args.episode < ds.meta.total_episodes:
        raise SmolMemError(f"episode {args.episode} does not exist: the dataset has {ds.meta.total_episodes}")
    return ds


def cmd_view(args) -> int:
    from smolmem.viz.rerun_view import log_episode

    ds = _load_dataset(args)
    path = log_episode(ds, args.episode, save_path=args.save, spawn=args.save is None)
    if path:
        print(f"saved {path} (open it with `rerun {path}`)")
    return 0


def cmd_export_video(args) -> int:
    from smolmem.viz.video import episode_camera_frames, write_mp4

    ds = _load_dataset(args)
    path = write_mp4(episode_camera_frames(ds, args.episode), args.out, fps=ds.meta.fps)
    print(f"wrote {path}")
    return 0
