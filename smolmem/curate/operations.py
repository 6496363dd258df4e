"""The curation operations as one Python API: each names its dataset as `repo_id` + `root`, writes through
`store.edit` (a new dataset at `out_root`, or `in_place`), records itself in the result's curation history
and returns what it did. `smolmem curate ...` is a thin layer over these."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from smolmem.curate import captions as cap
from smolmem.curate.cameras import CameraRename, CameraRoles, apply_renames, camera_names, plan_renames
from smolmem.curate.inspection import DatasetReport, episode_tasks, inspect_dataset
from smolmem.curate.merge import Source, merge_into, plan_merge
from smolmem.curate.store import edit, open_dataset, open_meta, record_step
from smolmem.curate.units import (
    CONVENTIONS,
    UNKNOWN,
    UnitsFinding,
    convert_dataset_units,
    declare_units,
    infer_units,
    load_calibration,
)
from smolmem.curate.validation import ValidateSettings, ValidationReport, remove_episodes, validate_dataset
from smolmem.errors import SmolMemError

logger = logging.getLogger(__name__)

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Target:
    """Where an operation's result goes: a new dataset folder, or the source itself."""

    out_root: Path | None = None
    in_place: bool = False
    dry_run: bool = False


def inspect(repo_id: str, root: Path | None, roles: Path | None = None) -> DatasetReport:
    return inspect_dataset(open_meta(repo_id, root), CameraRoles.load(roles))


def validate(repo_id: str, root: Path | None, settings: ValidateSettings | None = None,
             progress: Progress | None = None) -> ValidationReport:
    return validate_dataset(open_meta(repo_id, root), settings, progress)


def repair(repo_id: str, root: Path | None, target: Target, settings: ValidateSettings | None = None,
           also: tuple[str, ...] = (), progress: Progress | None = None) -> tuple[ValidationReport, list[int]]:
    """Remove every episode with an error (and with the warning kinds in `also`); recompute stats."""
    meta = open_meta(repo_id, root)
    report = validate_dataset(meta, settings, progress)
    remove = sorted(set(report.bad_episodes) | set(report.episodes_with(set(also))))
    if not remove or target.dry_run:
        return report, remove
    if len(remove) == meta.total_episodes:
        raise SmolMemError(f"every episode ({len(remove)}) has a fault: nothing would be left; look at `smolmem curate "
                           "validate` and loosen its limits if they are too strict for this robot")
    dataset = open_dataset(repo_id, meta.root)
    with edit(meta.root, repo_id, target.out_root, target.in_place, copy_source=False) as work:
        remove_episodes(dataset, remove, work, repo_id)
        kinds = sorted({f.kind for f in report.faults if f.episode in remove})
        record_step(work, "repair", f"removed episodes {remove} ({', '.join(kinds)}); stats recomputed",
                    history_from=meta.root)
    return report, remove


def rename_cameras(repo_id: str, root: Path | None, target: Target, explicit: dict[str, str] | None = None,
                   style: str = "roles", accept_guesses: bool = False, roles: Path | None = None) -> list[CameraRename]:
    meta = open_meta(repo_id, root)
    plan = plan_renames(camera_names(meta.features), CameraRoles.load(roles), explicit, style, accept_guesses)
    changes = [p for p in plan if p.old != p.new]
    if not changes or target.dry_run:
        return plan
    with edit(meta.root, repo_id, target.out_root, target.in_place) as work:
        apply_renames(work, plan)
        record_step(work, "cameras", ", ".join(f"{p.old} -> {p.new}" for p in changes))
    return plan


def units(repo_id: str, root: Path | None, target: Target, to: str | None = None, calibration: Path | None = None,
          declare: str | None = None, assume: str | None = None) -> tuple[UnitsFinding, str]:
    """Declare the body joints' convention, or convert them to `to` with the arm's calibration file.
    Returns the finding before the change and what was done."""
    meta = open_meta(repo_id, root)
    finding = infer_units(meta.features, Path(meta.root), meta.robot_type)
    if declare:
        if declare not in CONVENTIONS:
            raise SmolMemError(f"--declare takes {' or '.join(CONVENTIONS)}")
        if finding.convention not in (UNKNOWN, declare):
            raise SmolMemError(f"the data says {finding.convention} ({'; '.join(finding.evidence)}), not {declare}: "
                               "convert it with --to and --calibration instead")
        if target.dry_run:
            return finding, f"would declare {declare}"
        with edit(meta.root, repo_id, target.out_root, target.in_place) as work:
            declare_units(work, declare)
            record_step(work, "units", f"declared {declare}")
        return finding, f"declared {declare}"
    if to not in CONVENTIONS:
        raise SmolMemError(f"say what to do: --to {' or '.join(CONVENTIONS)} (with --calibration), or --declare")
    source = finding.convention if finding.convention != UNKNOWN else assume
    if source is None:
        raise SmolMemError("the joint units of this dataset cannot be inferred (" + "; ".join(finding.evidence)
                           + "): say what it holds with --from degrees|range_m100_100, or only --declare it")
    if source == to:
        return finding, f"already {to}: nothing to convert"
    if calibration is None:
        raise SmolMemError(f"converting {source} to {to} needs the calibration of the arm that recorded it: "
                           "--calibration ~/.cache/huggingface/lerobot/calibration/robots/<robot_type>/<id>.json")
    cal = load_calibration(calibration)
    if target.dry_run:
        return finding, f"would convert {source} -> {to}"
    from lerobot.datasets.dataset_tools import recompute_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with edit(meta.root, repo_id, target.out_root, target.in_place) as work:
        convert_dataset_units(work, cal, to)
        recompute_stats(LeRobotDataset(repo_id, root=work))
        record_step(work, "units", f"converted {source} -> {to} with {Path(calibration).name}")
    return finding, f"converted {source} -> {to}"


def caption(repo_id: str, root: Path | None, target: Target, captioner: cap.Captioner | None = None,
            model: str = cap.DEFAULT_MODEL, camera: str | None = None, frames: int = 3, batch_size: int = 4,
            all_episodes: bool = False, progress: Progress | None = None) -> list[cap.CaptionChange]:
    """Ask a VLM for the instructions of the episodes that need one and write them."""
    meta = open_meta(repo_id, root)
    if not all_episodes and not any(cap.needs_caption(t) for t in episode_tasks(meta).values()):
        return []  # nothing to ask: no model is loaded
    dataset = open_dataset(repo_id, meta.root)
    captioner = captioner or cap.TransformersCaptioner(model)
    changes = cap.caption_episodes(dataset, captioner, camera, frames, batch_size, not all_episodes, progress=progress)
    if target.dry_run or not any(c.new for c in changes):
        return changes
    with edit(meta.root, repo_id, target.out_root, target.in_place) as work:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        n = cap.write_captions(LeRobotDataset(repo_id, root=work), changes)
        record_step(work, "caption", f"{n} task(s) written by {captioner.name}")
    return changes


def merge(sources: list[Source], repo_id: str, out_root: Path, units_to: str = "degrees",
          robot_type: str | None = None, roles: Path | None = None, dry_run: bool = False,
          resample: bool = False) -> list[dict]:
    plans = plan_merge(sources, CameraRoles.load(roles), units_to, robot_type, resample)
    robot = robot_type or plans[0]["meta"].robot_type
    if dry_run:
        return plans
    with edit(Path(plans[0]["meta"].root), repo_id, out_root=Path(out_root), copy_source=False) as work:
        merge_into(plans, work, repo_id, units_to, robot)
        detail = "; ".join(f"{p['source'].repo_id} ({p['meta'].total_episodes} episodes"
                           + (f", cameras {', '.join(f'{r.old}->{r.new}' for r in p['renames'] if r.old != r.new)}"
                              if any(r.old != r.new for r in p["renames"]) else "")
                           + (f", {p['units']}->{units_to}" if p["unit_action"] == "convert" else "")
                           + (f", {p['meta'].fps}->{p['resample_to']} fps" if p["resample_to"] else "") + ")"
                           for p in plans)
        declare_units(work, units_to)
        record_step(work, "merge", detail)
    return plans


def resample(repo_id: str, root: Path | None, target: Target, fps: int, progress: Progress | None = None) -> int:
    """Keep every k-th frame so the dataset runs at `fps` (a whole ratio of its own); returns the frames kept."""
    from smolmem.curate.resample import ratio, resample_into

    meta = open_meta(repo_id, root)
    k = ratio(int(meta.fps), fps)
    if k == 1:
        return int(meta.total_frames)
    if target.dry_run:
        return sum((int(r["length"]) + k - 1) // k for r in meta.episodes.select_columns(["length"]))
    dataset = open_dataset(repo_id, meta.root)
    with edit(meta.root, repo_id, target.out_root, target.in_place, copy_source=False) as work:
        kept = resample_into(dataset, work, repo_id, fps, progress)
        record_step(work, "resample", f"{meta.fps} -> {fps} fps (every {k}th frame; videos encoded anew)",
                    history_from=meta.root)
    return kept


def align_to_twin(repo_id: str, root: Path | None, target: Target, alignment: Path) -> dict[str, float]:
    """A real arm's dataset in the twin's frame, through that arm's `smolmem hw align` file."""
    from smolmem.curate.units import map_joint_columns
    from smolmem.servo.alignment import TwinAlignment

    align = TwinAlignment.load(alignment)
    meta = open_meta(repo_id, root)
    if target.dry_run:
        return align.offsets
    from lerobot.datasets.dataset_tools import recompute_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with edit(meta.root, repo_id, target.out_root, target.in_place) as work:
        map_joint_columns(work, align.to_twin_array)
        recompute_stats(LeRobotDataset(repo_id, root=work))
        record_step(work, "align", f"to the twin's frame with {Path(alignment).name} (offsets "
                    + ", ".join(f"{m} {o:+.1f}" for m, o in align.offsets.items()) + ")")
    return align.offsets
