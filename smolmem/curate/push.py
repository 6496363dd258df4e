"""Uploading a curated dataset to the Hub with a card that says what it holds and how it was curated
(`smolmem curate push`). The upload is LeRobot's `push_to_hub`; the card's description is rendered from
`datasets/card_template.md`. Nothing local is written, so a failed push changes nothing."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from string import Template

from smolmem.curate.inspection import inspect_dataset
from smolmem.curate.store import curation_history
from smolmem.errors import SmolMemError
from smolmem.paths import data_dir

logger = logging.getLogger(__name__)


def render_description(meta, template: Path | None = None) -> str:
    """The card's description for a dataset (Markdown)."""
    report = inspect_dataset(meta)
    template = Path(template) if template else data_dir("datasets") / "card_template.md"
    history = curation_history(Path(meta.root))
    tasks = "\n".join(f"- {t} ({n} episodes)" for t, n in list(report.tasks.items())[:20]) or "- (none)"
    if len(report.tasks) > 20:
        tasks += f"\n- ... and {len(report.tasks) - 20} more"
    steps = "\n".join(f"- `{h['operation']}`: {h['detail']}" for h in history) or "- none recorded"
    cameras = ", ".join(f"`{c.key.removeprefix('observation.images.')}` {c.width}x{c.height}" for c in report.cameras)
    robot = (report.robot_type or "robot").split("_")[0].upper().replace("SO1", "SO-1")
    return Template(template.read_text()).safe_substitute(
        robot=robot, robot_type=report.robot_type or "unknown", episodes=report.episodes, frames=report.frames,
        fps=report.fps, minutes=f"{report.frames / max(report.fps, 1) / 60:.1f}", cameras=cameras or "none",
        joint_units=report.joint_units["convention"], tasks=tasks, steps=steps, repo_id=meta.repo_id)


def push_dataset(dataset, private: bool = False, license: str = "apache-2.0", tags: list[str] | None = None) -> str:
    """Upload with LeRobot's push_to_hub; returns the dataset's Hub URL. Offline or unreachable: one-line error."""
    if os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes"):
        raise SmolMemError("HF_HUB_OFFLINE is set: the Hub cannot be reached, nothing was uploaded (unset it and "
                           "log in with `hf auth login`)")
    meta = dataset.meta
    description = render_description(meta)
    robot = meta.robot_type or "robot"
    all_tags = sorted({"LeRobot", "smolmem", robot, *(tags or [])})
    try:
        dataset.push_to_hub(tags=all_tags, license=license, private=private, dataset_description=description)
    except Exception as err:  # connection, authentication, permission: the Hub's own message says which
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise SmolMemError(f"push to the Hub failed, nothing local was changed: {first} (check your network and "
                           "`hf auth login`)") from err
    return f"https://huggingface.co/datasets/{meta.repo_id}"


