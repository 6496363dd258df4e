"""Curation speed: camera renaming against dataset size, validation's video decoding, captioning per episode.

    .venv/bin/python benchmarks/curation.py [--max-episodes 1280] [--vlm-arch ../shared/bench/smolvlm2-500m-arch]

1. `cameras` on twin datasets of 10 ... --max-episodes episodes (a recorded one, doubled by LeRobot's merge), to a
   new folder, with and without the final check that the result loads (LeRobot reads the frame tables there);
   reference: copying the dataset folder (what any rewrite of the videos costs at least).
2. `validate` (frame tables + every video frame decoded once); reference: reading the same frames through
   `LeRobotDataset[i]`, as a training loader does.
3. `caption` with SmolVLM2-500M's architecture at full size, random weights (captions are noise: speed only),
   3 key frames per episode, a fixed 16 new tokens, fp32, batch 4; reference: the episodes' own duration.

Prints a table and writes benchmarks/results/curation.json with the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

from smolmem.numerics import machine_record  # noqa: E402


def _size_mb(root: Path) -> float:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 2**20


def _datasets(work: Path, max_episodes: int):
    """(root, episodes) pairs: a recorded 10-episode twin dataset, then merged with itself."""
    from lerobot.datasets.dataset_tools import merge_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.sim.record import RecordConfig, record_dataset

    root = work / "d10"
    record_dataset(RecordConfig(repo_id="bench/d10", root=root, task="PickPlace", episodes=10, image_size=64))
    n = 10
    yield root, n
    while n * 2 <= max_episodes:
        ds = LeRobotDataset(f"bench/d{n}", root=root)
        nxt = work / f"d{n * 2}"
        merge_datasets([ds, ds], output_repo_id=f"bench/d{n * 2}", output_dir=nxt)
        shutil.rmtree(root) if n > 10 else None
        root, n = nxt, n * 2
        yield root, n


def bench_rename(work: Path, max_episodes: int) -> list[dict]:
    from smolmem.curate.cameras import CameraRoles, apply_renames, camera_names, plan_renames
    from smolmem.curate.operations import Target, rename_cameras
    from smolmem.curate.store import copy_tree, open_meta

    rows = []
    for root, n in _datasets(work, max_episodes):
        out = work / "renamed"
        t = time.perf_counter()
        rename_cameras(f"bench/d{n}", root, Target(out_root=out), style="numbered")
        rename_s = time.perf_counter() - t
        shutil.rmtree(out)
        # the same without the check that the result loads (LeRobot reads every frame-table row there)
        t = time.perf_counter()
        plan = plan_renames(camera_names(open_meta(f"bench/d{n}", root).features), CameraRoles.load(), style="numbered")
        copy_tree(root, out)
        apply_renames(out, plan)
        metadata_s = time.perf_counter() - t
        shutil.rmtree(out)
        t = time.perf_counter()
        shutil.copytree(root, work / "copy")
        copy_s = time.perf_counter() - t
        shutil.rmtree(work / "copy")
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(f"bench/d{n}", root=root)
        rows.append({"episodes": n, "frames": int(meta.total_frames), "video_mb": round(_size_mb(root / "videos"), 1),
                     "rename_s": round(rename_s, 2), "rename_without_load_check_s": round(metadata_s, 2),
                     "copy_s": round(copy_s, 2),
                     "rename_over_copy": round(rename_s / max(copy_s, 1e-6), 2)})
        print(f"  rename {n:>5} episodes {rows[-1]['frames']:>7} frames {rows[-1]['video_mb']:>7} MB video: "
              f"{rename_s:6.2f} s ({metadata_s:.2f} s without the load check; copy {copy_s:.2f} s)", flush=True)
    return rows


def bench_validate(root: Path, repo_id: str) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from smolmem.curate.operations import validate

    t = time.perf_counter()
    report = validate(repo_id, root)
    total = time.perf_counter() - t
    ds = LeRobotDataset(repo_id, root=root)
    n = min(len(ds), 600)
    t = time.perf_counter()
    for i in range(n):
        ds[i]
    loader_fps = n * len(ds.meta.video_keys) / (time.perf_counter() - t)
    return {"episodes": report.episodes, "video_frames": report.video_frames_decoded,
            "decode_fps": round(report.decode_fps, 1), "validate_total_s": round(total, 2),
            "lerobot_getitem_fps": round(loader_fps, 1), "ratio": round(report.decode_fps / loader_fps, 1)}


def bench_caption(root: Path, repo_id: str, arch: Path, episodes: int) -> dict:
    from smolmem.curate import captions
    from smolmem.curate.random_vlm import save_random_smolvlm
    from smolmem.curate.store import open_dataset

    folder = save_random_smolvlm(Path(tempfile.mkdtemp()) / "smolvlm2-500m-random", arch=arch)
    vlm = captions.TransformersCaptioner(str(folder), max_new_tokens=16)
    vlm.model.generation_config.min_new_tokens = 16  # a fixed amount of generation, whatever the random text
    params = sum(p.numel() for p in vlm.model.parameters())
    ds = open_dataset(repo_id, root)
    os.environ["SMOLMEM_CACHE"] = tempfile.mkdtemp()  # nothing cached: every episode is asked
    t = time.perf_counter()
    changes = captions.caption_episodes(ds, vlm, frames=3, batch_size=4, only_needed=False)[:episodes]
    total = time.perf_counter() - t
    n = len(changes)
    seconds = sum(ds.meta.episodes[c.episode]["length"] for c in changes) / ds.meta.fps
    shutil.rmtree(folder.parent, ignore_errors=True)
    return {"model": "SmolVLM2-500M architecture, random weights", "parameters_m": round(params / 1e6, 1),
            "episodes": n, "frames_per_episode": 3, "new_tokens": 16, "batch": 4, "dtype": "float32",
            "s_per_episode": round(total / n, 2), "episodes_per_minute": round(60 * n / total, 2),
            "episode_seconds": round(seconds / n, 2), "ratio_to_real_time": round(total / seconds, 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--max-episodes", type=int, default=1280)
    p.add_argument("--vlm-arch", type=Path, default=Path("../shared/bench/smolvlm2-500m-arch"))
    p.add_argument("--caption-episodes", type=int, default=8)
    p.add_argument("--output", type=Path, default=Path("benchmarks/results/curation.json"))
    args = p.parse_args()
    work = Path(tempfile.mkdtemp(prefix="smolmem-curation-bench-"))
    result: dict = {"machine": machine_record()}
    try:
        result["rename"] = bench_rename(work, args.max_episodes)
        d10 = work / "d10"
        result["validate"] = bench_validate(d10, "bench/d10")
        print(f"  validate: {result['validate']}", flush=True)
        if args.vlm_arch.is_dir():
            result["caption"] = bench_caption(d10, "bench/d10", args.vlm_arch, args.caption_episodes)
            print(f"  caption: {result['caption']}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2))
    cpu = result["machine"]["cpu"]
    print(f"\n{cpu.get('model')} ({cpu.get('isa')}), {result['machine']['threads']} threads")
    print(f"{'episodes':>9} {'frames':>8} {'video MB':>9} {'rename s':>9} {'no check s':>11} {'copy s':>7} "
          f"{'rename/copy':>12}")
    for r in result["rename"]:
        print(f"{r['episodes']:>9} {r['frames']:>8} {r['video_mb']:>9} {r['rename_s']:>9} "
              f"{r['rename_without_load_check_s']:>11} {r['copy_s']:>7} {r['rename_over_copy']:>12}")
    v = result["validate"]
    print(f"validate: {v['decode_fps']} video frames/s decoded ({v['ratio']}x LeRobotDataset[i] at "
          f"{v['lerobot_getitem_fps']} frames/s)")
    if "caption" in result:
        c = result["caption"]
        print(f"caption: {c['s_per_episode']} s per episode ({c['episodes_per_minute']}/min), {c['ratio_to_real_time']}x "
              f"the episodes' own duration; {c['parameters_m']}M parameters, random weights")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
