"""`smolmem demo`: the main job on an embedded default (no network, no GPU).

Until the policy lands, it records a scripted-expert CueRecall dataset in the SO-101 twin and writes an
MP4 of an episode beside it, so a newcomer sees the whole data path work end to end.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="record a demo dataset in the SO-101 twin and write a video of it")
    p.add_argument("--output", type=Path, default=None, help="output folder (default outputs/demo/<date-time>)")
    p.add_argument("--episodes", type=int, default=5, help="episodes to record (default 5)")
    p.add_argument("--task", default="CueRecall", help="twin task (default CueRecall)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from tqdm import tqdm

    from smolmem.sim.record import RecordConfig, check_output_root, record_dataset
    from smolmem.viz.video import episode_camera_frames, write_mp4

    out = args.output or Path("outputs/demo") / dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    root = out / "dataset"
    check_output_root(root, resume=root.exists())
    bar = tqdm(total=args.episodes, desc=f"1/2 recording so101 {args.task}", unit="ep")
    cfg = RecordConfig(repo_id="smolmem/demo_so101", root=root, task=args.task, episodes=args.episodes,
                       resume=root.exists())
    ds = record_dataset(cfg, progress=lambda done, total, kept: bar.update(done - bar.n))
    bar.close()
    video = write_mp4(tqdm(episode_camera_frames(ds, 0), desc="2/2 writing video", unit="frame",
                           total=ds.meta.episodes[0]["length"]), out / "episode_0.mp4", fps=ds.meta.fps)
    print(f"dataset: {root} ({ds.meta.total_episodes} episodes, {ds.meta.total_frames} frames)")
    print(f"video:   {video}")
    print(f"view in Rerun: smolmem sim view --repo-id smolmem/demo_so101 --root {root}")
    return 0
