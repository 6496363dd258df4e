"""Camera keys renamed to canonical roles (`top`, `front`, `side`, `wrist`, or `camera1..N` in the role table's
order or in SmolVLA's), on disk.

LeRobot renames cameras only at train/eval time (`--rename_map`); this makes the rename part of the dataset:
`meta/info.json`'s features, `meta/stats.json`, the per-episode metadata's `videos/<key>/...` and
`stats/<key>/...` columns and the `videos/<key>/` folders. Video files are moved, never re-encoded, so the
cost is the number of metadata files, not the number of frames. Roles are inferred from
`datasets/camera_roles.toml` (exact name, a name token, or a guess shown with low confidence).
"""

from __future__ import annotations

import json
import logging
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from smolmem.errors import SmolMemError
from smolmem.paths import data_dir

logger = logging.getLogger(__name__)

IMAGE_PREFIX = "observation.images."
HIGH, MEDIUM, LOW = "high", "medium", "low"
STYLES = ("roles", "numbered", "smolvla")
# SmolVLA's pretraining named each community dataset's views camera1 = top, camera2 = wrist, camera3 = side
SMOLVLA_ORDER = ("top", "wrist", "side", "front")


@dataclass(frozen=True)
class CameraRoles:
    """The role table: role -> names by confidence, and the roles' order (for camera1..N)."""

    order: tuple[str, ...]
    table: dict[str, dict[str, tuple[str, ...]]]

    @classmethod
    def load(cls, path: Path | None = None) -> CameraRoles:
        path = Path(path) if path else data_dir("datasets") / "camera_roles.toml"
        try:
            raw = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise SmolMemError(f"cannot read the camera role table {path}: {err}") from err
        table = {role: {level: tuple(str(n).lower() for n in spec.get(level, ()))
                        for level in ("exact", "tokens", "guess")} for role, spec in raw.get("roles", {}).items()}
        order = tuple(raw.get("order", list(table)))
        return cls(order=order, table=table)

    def infer(self, camera: str) -> tuple[str | None, str, list[str]]:
        """(role, confidence, candidates) for a camera name; role is None when unknown or ambiguous."""
        name = camera.lower().replace("-", "_").replace(" ", "_").replace(".", "_")
        if re.fullmatch(r"camera\d+", name):  # already the numbered form
            return camera, HIGH, [camera]
        tokens = set(name.split("_"))
        for level, confidence in (("exact", HIGH), ("tokens", MEDIUM), ("guess", LOW)):
            if level == "tokens":
                hits = [r for r, spec in self.table.items() if tokens & set(spec["tokens"])]
            else:
                hits = [r for r, spec in self.table.items() if name in spec[level]]
            if len(hits) == 1:
                return hits[0], confidence, hits
            if len(hits) > 1:
                return None, confidence, hits
        return None, "none", []


@dataclass(frozen=True)
class CameraRename:
    old: str  # camera name, without "observation.images."
    new: str
    role: str | None
    confidence: str  # high / medium / low / explicit

    @property
    def old_key(self) -> str:
        return IMAGE_PREFIX + self.old

    @property
    def new_key(self) -> str:
        return IMAGE_PREFIX + self.new


def camera_names(features: dict) -> list[str]:
    return [k.removeprefix(IMAGE_PREFIX) for k, ft in features.items()
            if k.startswith(IMAGE_PREFIX) and ft.get("dtype") in ("video", "image")]


def plan_renames(cameras: list[str], roles: CameraRoles, explicit: dict[str, str] | None = None,
                 style: str = "roles", accept_guesses: bool = False) -> list[CameraRename]:
    """One rename per camera (possibly to its own name). Raises naming every camera that cannot be mapped."""
    if style not in STYLES:
        raise SmolMemError(f"unknown --style {style!r}: use {', '.join(STYLES)}")
    explicit = dict(explicit or {})
    unknown = sorted(set(explicit) - set(cameras))
    if unknown:
        raise SmolMemError(f"--map names cameras the dataset does not have: {', '.join(unknown)} (it has "
                           f"{', '.join(cameras)})")
    plan, problems = [], []
    for cam in cameras:
        if cam in explicit:
            plan.append(CameraRename(cam, explicit[cam], None, "explicit"))
            continue
        role, confidence, hits = roles.infer(cam)
        if role is None and hits:
            problems.append(f"'{cam}' could be {' or '.join(hits)}")
        elif role is None:
            problems.append(f"'{cam}' matches no role")
        elif confidence == LOW and not accept_guesses:
            problems.append(f"'{cam}' is probably {role} (a guess; confirm with --accept-guesses or --map {cam}={role})")
        else:
            plan.append(CameraRename(cam, role, role, confidence))
    if problems:
        raise SmolMemError("cannot map every camera to a role: " + "; ".join(problems)
                           + ". Map them yourself: --map OLD=NEW[,OLD=NEW] (roles: " + ", ".join(roles.order) + ")")
    if style in ("numbered", "smolvla"):
        rank = {r: i for i, r in enumerate(roles.order if style == "numbered" else SMOLVLA_ORDER)}
        by_role = sorted(plan, key=lambda p: (rank.get(p.new, len(rank)), p.old))
        number = {p.old: i + 1 for i, p in enumerate(by_role)}
        plan = [CameraRename(p.old, f"camera{number[p.old]}", p.new, p.confidence) for p in plan]
    targets = [p.new for p in plan]
    clashes = sorted({t for t in targets if targets.count(t) > 1})
    if clashes:
        who = {t: [p.old for p in plan if p.new == t] for t in clashes}
        raise SmolMemError("two cameras would get the same name: " + "; ".join(f"{', '.join(v)} -> {t}"
                           for t, v in who.items()) + ". Give one of them another role with --map OLD=NEW")
    for p in plan:
        if "/" in p.new or not p.new:
            raise SmolMemError(f"camera name {p.new!r} is not allowed (LeRobot forbids '/' and empty names)")
    return plan


def parse_map(text: str | None) -> dict[str, str]:
    """`OLD=NEW,OLD=NEW` (camera names with or without the observation.images. prefix)."""
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in (text or "").split(","))):
        if "=" not in item:
            raise SmolMemError(f"--map entry {item!r} is not OLD=NEW")
        old, new = (s.strip().removeprefix(IMAGE_PREFIX) for s in item.split("=", 1))
        out[old] = new
    return out


def _rename_keys(d: dict, mapping: dict[str, str]) -> dict:
    return {mapping.get(k, k): v for k, v in d.items()}


def _rename_column(name: str, mapping: dict[str, str]) -> str:
    for old, new in mapping.items():
        for prefix in ("videos/", "stats/"):
            if name.startswith(prefix + old + "/"):
                return prefix + new + name[len(prefix + old):]
        if name == old:
            return new
    return name


def _rename_parquet_columns(file: Path, mapping: dict[str, str]) -> None:
    import pyarrow.parquet as pq

    table = pq.read_table(file)
    names = [_rename_column(n, mapping) for n in table.column_names]
    if names != table.column_names:
        pq.write_table(table.rename_columns(names), file)


def apply_renames(root: Path, plan: list[CameraRename]) -> None:
    """Rename the cameras of the dataset at `root` (a working copy: files are rewritten in place)."""
    mapping = {p.old_key: p.new_key for p in plan if p.old != p.new}
    if not mapping:
        return
    root = Path(root)
    info_file = root / "meta" / "info.json"
    info = json.loads(info_file.read_text())
    image_dtype = [k for k in mapping if info["features"][k]["dtype"] == "image"]
    info["features"] = _rename_keys(info["features"], mapping)
    info_file.write_text(json.dumps(info, indent=4))
    stats_file = root / "meta" / "stats.json"
    if stats_file.is_file():
        stats_file.write_text(json.dumps(_rename_keys(json.loads(stats_file.read_text()), mapping), indent=4))
    for file in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        _rename_parquet_columns(file, mapping)
    if image_dtype:  # images stored in the frame tables (dtype image), not as videos
        for file in sorted((root / "data").glob("*/*.parquet")):
            _rename_parquet_columns(file, {k: mapping[k] for k in image_dtype})
    # two passes, so that swapping two names (top <-> front) does not collide
    moved = {}
    for old in mapping:
        folder = root / "videos" / old
        if folder.is_dir():
            tmp = folder.with_name(folder.name + ".renaming")
            folder.rename(tmp)
            moved[old] = tmp
    for old, tmp in moved.items():
        tmp.rename(root / "videos" / mapping[old])
    images = root / "images"
    for old in mapping:
        if (images / old).is_dir():
            (images / old).rename(images / mapping[old])
    logger.info("renamed cameras %s", mapping)
