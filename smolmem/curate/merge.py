"""Merging datasets that LeRobot's `merge_datasets` would refuse (`smolmem curate merge`).

LeRobot aggregates only datasets with identical features, fps and robot type. Here each source is first
normalised in a hard-linked working copy: cameras renamed to their roles, `robot_type` set to the target
(SO-100 and SO-101 have the same joints and units), joint units declared or converted with the arm's
calibration, and, when asked, a faster recording resampled to the slowest fps by a whole ratio. What
cannot be reconciled is refused with the reason before anything is written: another fps (unless
resampling is asked and the ratio is whole), other joints, cameras of other sizes, unknown joint units.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

from smolmem.curate.cameras import CameraRoles, apply_renames, camera_names, plan_renames
from smolmem.curate.store import copy_tree, open_meta
from smolmem.curate.units import DEGREES, UNKNOWN, convert_dataset_units, declare_units, infer_units, load_calibration
from smolmem.errors import SmolMemError

logger = logging.getLogger(__name__)

SO_ARMS = ("so", "so100", "so101", "so10x")  # LeRobot 0.6.1 records robot_type "so_follower" for both


@dataclass
class Source:
    repo_id: str
    root: Path
    calibration: Path | None = None  # needed when its joint units differ from the target's


def arm_family(robot_type: str | None) -> str | None:
    """SO-100 and SO-101 followers, leaders and twins share joints and units."""
    if robot_type and robot_type.split("_")[0] in SO_ARMS:
        return "so10x"
    return robot_type


def _signature(features: dict, key: str) -> tuple:
    ft = features.get(key) or {}
    return ft.get("dtype"), tuple(ft.get("shape") or ()), tuple(ft.get("names") or ())


def plan_merge(sources: list[Source], roles: CameraRoles, units: str = DEGREES,
               robot_type: str | None = None, resample: bool = False) -> list[dict]:
    """For each source: its camera renames and unit action; raises naming every reason the sources cannot merge."""
    if len(sources) < 2:
        raise SmolMemError("merge needs at least two datasets (--dataset REPO_ID=ROOT, repeated)")
    metas = [open_meta(s.repo_id, s.root) for s in sources]
    first = metas[0]
    target_robot = robot_type or first.robot_type
    problems, plans = [], []
    for s, m in zip(sources, metas, strict=True):
        name = s.repo_id
        target_fps = min(x.fps for x in metas)
        needs_resample = m.fps != target_fps
        if needs_resample and not resample:
            problems.append(f"{name} is {m.fps} fps, another source {target_fps} fps: pass --resample to keep every "
                            f"{m.fps / target_fps:g}th frame of the faster one (whole ratios only)")
        elif needs_resample and m.fps % target_fps:
            problems.append(f"{name} is {m.fps} fps and cannot be resampled to {target_fps} fps: only whole ratios")
        if arm_family(m.robot_type) != arm_family(target_robot):
            problems.append(f"{name} is a {m.robot_type}, the merge a {target_robot}: only SO-100 with SO-101 mix")
        for key in ("observation.state", "action"):
            if _signature(m.features, key) != _signature(first.features, key):
                problems.append(f"{name}'s {key} {_signature(m.features, key)[1:]} differs from {first.repo_id}'s "
                                f"{_signature(first.features, key)[1:]}: other joints cannot be merged")
        try:
            renames = plan_renames(camera_names(m.features), roles)
        except SmolMemError as err:
            problems.append(f"{name}: {err}")
            renames = []
        finding = infer_units(m.features, Path(m.root), m.robot_type)
        action = "declare"
        if finding.convention == UNKNOWN:
            problems.append(f"{name}: joint units unknown ({'; '.join(finding.evidence)}); declare them first: "
                            f"smolmem curate units --root {m.root} --declare degrees|range_m100_100 --in-place")
        elif finding.convention != units:
            if s.calibration is None:
                problems.append(f"{name} holds {finding.convention}, the merge {units}: give its arm's calibration "
                                f"(--dataset {name}={m.root}@CALIBRATION.json)")
            action = "convert"
        plans.append({"source": s, "meta": m, "renames": renames, "units": finding.convention, "unit_action": action,
                      "resample_to": target_fps if needs_resample else None})
    names = {p["source"].repo_id: sorted(r.new for r in p["renames"]) for p in plans}
    if len({tuple(v) for v in names.values()}) > 1:
        problems.append("the datasets have different cameras after renaming (" + "; ".join(
            f"{k}: {', '.join(v)}" for k, v in names.items()) + "): LeRobot needs the same cameras in every episode; "
            "rename them to common roles first (smolmem curate cameras --map OLD=NEW)")
    shapes = {}
    for p in plans:
        for r in p["renames"]:
            shapes.setdefault(r.new, {})[p["source"].repo_id] = tuple(p["meta"].features[r.old_key]["shape"])
    for cam, by_source in shapes.items():
        if len(set(by_source.values())) > 1:
            problems.append(f"camera {cam} has different sizes: " + ", ".join(f"{k} {v[1]}x{v[0]}"
                            for k, v in by_source.items()) + " (re-encode to one size first)")
    if problems:
        raise SmolMemError("cannot merge: " + " | ".join(problems))
    return plans


def normalise_copy(plan: dict, dst: Path, units: str, robot_type: str, source_root: Path | None = None) -> None:
    """A hard-linked copy of one source with its cameras, robot type and units made the merge's."""
    copy_tree(Path(source_root or plan["meta"].root), dst)
    apply_renames(dst, plan["renames"])
    if plan["unit_action"] == "convert":
        convert_dataset_units(dst, load_calibration(plan["source"].calibration), units)
    else:
        declare_units(dst, units)
    info_file = dst / "meta" / "info.json"
    info = json.loads(info_file.read_text())
    info["robot_type"] = robot_type
    info_file.write_text(json.dumps(info, indent=4))


def merge_into(plans: list[dict], work: Path, repo_id: str, units: str, robot_type: str) -> None:
    """Normalise every source and merge them with LeRobot's merge_datasets into `work` (which must not exist)."""
    from lerobot.datasets.dataset_tools import merge_datasets, recompute_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    staging = work.with_name(work.name + ".sources")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        datasets = []
        for i, plan in enumerate(plans):
            dst = staging / f"{i:03d}"
            source_root = None
            if plan["resample_to"]:
                from smolmem.curate.resample import resample_into

                source_root = staging / f"{i:03d}.resampled"
                resample_into(LeRobotDataset(plan["source"].repo_id, root=plan["meta"].root), source_root,
                              plan["source"].repo_id, plan["resample_to"])
            normalise_copy(plan, dst, units, robot_type, source_root)
            if plan["unit_action"] == "convert":
                recompute_stats(LeRobotDataset(plan["source"].repo_id, root=dst))
            datasets.append(LeRobotDataset(plan["source"].repo_id, root=dst))
        merge_datasets(datasets, output_repo_id=repo_id, output_dir=work)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
