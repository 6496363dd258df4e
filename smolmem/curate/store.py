"""How a curation reads a dataset and writes its result without ever leaving a source half-modified.

`edit()` gives the operation a working copy beside the destination (metadata and frame tables copied, video
files hard-linked where the filesystem allows, so a copy costs the number of files, not their bytes). When
the operation returns, the copy must load with `LeRobotDataset` and give a frame; only then does it become
the new dataset (`out_root`), or replace the source in place: the source is renamed to `<root>.backup`, the
copy renamed into its place, the backup removed. A process killed between those two renames leaves the
backup, which the next `open_meta()` of that root restores.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from smolmem.errors import SmolMemError

logger = logging.getLogger(__name__)

BACKUP_SUFFIX = ".backup"
WORK_SUFFIX = ".curating"


def backup_of(root: Path) -> Path:
    return root.with_name(root.name + BACKUP_SUFFIX)


def recover_interrupted(root: Path) -> None:
    """Undo an in-place swap that was killed half-way: the backup is the intact source."""
    root = Path(root)
    backup = backup_of(root)
    if backup.is_dir() and not root.exists():
        logger.warning("restoring %s from %s (an earlier in-place edit was interrupted)", root, backup)
        backup.rename(root)
    elif backup.is_dir() and (root / "meta" / "info.json").is_file():
        shutil.rmtree(backup)  # the swap finished; only the clean-up was lost
    work = root.with_name(root.name + WORK_SUFFIX)
    if work.exists():
        shutil.rmtree(work)


def open_meta(repo_id: str, root: Path | None):
    """The dataset's LeRobotDatasetMetadata, with a one-line error when the folder holds no dataset."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    if root is not None:
        root = Path(root)
        recover_interrupted(root)
        if not (root / "meta" / "info.json").is_file():
            raise SmolMemError(f"{root} holds no LeRobot dataset (meta/info.json is missing): pass the folder that "
                               "contains meta/, data/ and videos/")
    try:
        return LeRobotDatasetMetadata(repo_id, root=root)
    except Exception as err:  # Hub errors, a dataset of another codebase version
        raise SmolMemError(f"cannot open dataset {repo_id}{f' at {root}' if root else ''}: {err}") from err


def open_dataset(repo_id: str, root: Path | None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = open_meta(repo_id, root)
    return LeRobotDataset(repo_id, root=meta.root)


def copy_tree(src: Path, dst: Path) -> None:
    """Copy a dataset folder: video files hard-linked (never written in place by a curation), the rest copied."""
    for dirpath, _, files in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for name in files:
            s, d = Path(dirpath) / name, dst / rel / name
            if rel.parts[:1] == ("videos",):
                try:
                    os.link(s, d)
                    continue
                except OSError:
                    pass  # another filesystem: copy
            shutil.copy2(s, d)


def forget_open_videos() -> None:
    """LeRobot keeps video decoders open by file path for the whole process; a curated copy reuses the paths of
    the dataset it replaces (or of an earlier result at the same place), so the old decoders must go."""
    try:
        from lerobot.datasets.video_utils import _default_decoder_cache

        _default_decoder_cache.clear()
    except ImportError:  # another LeRobot version: no process-wide cache to clear
        pass


def check_loads(root: Path, repo_id: str) -> int:
    """Load the dataset at `root` as LeRobot would for training: every frame-table row, and the first and last
    frames with their videos; returns the frame count."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    forget_open_videos()
    try:
        ds = LeRobotDataset(repo_id, root=root)
        for start in range(0, len(ds), 4096):  # every row of the frame tables, as a training loader reads them
            ds.hf_dataset[start:start + 4096]
        if len(ds):  # and the videos at both ends
            ds[0]
            ds[len(ds) - 1]
        return len(ds)
    except Exception as err:
        raise SmolMemError(f"the curated dataset does not load ({type(err).__name__}: {err}); nothing was changed. "
                           "Check the source with `smolmem curate validate` (a NaN, for example, does not survive "
                           "LeRobot's table rewrite: `smolmem curate repair` first)") from err


def destination(src: Path, out_root: Path | None, in_place: bool) -> Path:
    """Where the result goes; refuses an ambiguous or overwriting choice before any work."""
    if in_place == (out_root is not None):
        raise SmolMemError("say where the result goes: --out-root DIR (a new dataset) or --in-place")
    if out_root is not None:
        out_root = Path(out_root)
        if out_root.exists():
            raise SmolMemError(f"{out_root} already exists: choose a new --out-root")
        if out_root.resolve() == Path(src).resolve():
            raise SmolMemError("--out-root is the source itself: use --in-place instead")
        return out_root
    return Path(src)


@contextlib.contextmanager
def edit(src: Path, repo_id: str, out_root: Path | None = None, in_place: bool = False,
         copy_source: bool = True) -> Iterator[Path]:
    """Yield a working folder (a copy of `src` when `copy_source`, else absent for a function that writes its own
    output there) that becomes the result if the block succeeds and the result loads."""
    src = Path(src)
    final = destination(src, out_root, in_place)
    work = final.with_name(final.name + WORK_SUFFIX)
    if work.exists():
        shutil.rmtree(work)
    work.parent.mkdir(parents=True, exist_ok=True)
    if copy_source:
        copy_tree(src, work)
    try:
        yield work
        check_loads(work, repo_id)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    if not in_place:
        work.rename(final)
        forget_open_videos()
        return
    backup = backup_of(src)
    if backup.exists():
        shutil.rmtree(backup)
    src.rename(backup)
    work.rename(src)
    shutil.rmtree(backup)
    forget_open_videos()


HISTORY = "meta/smolmem_curation.json"


def curation_history(root: Path) -> list[dict]:
    """The curation steps applied to a dataset, oldest first."""
    file = Path(root) / HISTORY
    return json.loads(file.read_text()) if file.is_file() else []


def record_step(root: Path, operation: str, detail: str, history_from: Path | None = None) -> None:
    """Append a step to the dataset's curation history (a working copy's: it lands with the result); a result that
    LeRobot wrote afresh takes the source's history first (`history_from`)."""
    steps = curation_history(history_from if history_from is not None else root)
    steps.append({"operation": operation, "detail": detail,
                  "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")})
    (Path(root) / HISTORY).write_text(json.dumps(steps, indent=1))
