"""What a dataset holds, read from its metadata (and its state column for the joint units), and what is wrong
with it that curation can fix: `smolmem curate inspect`."""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from smolmem.curate.cameras import IMAGE_PREFIX, CameraRoles, camera_names
from smolmem.curate.units import UNKNOWN, infer_units

PLACEHOLDER_TASKS = {"", "task", "none", "null", "default", "test", "todo", "n/a", "na", "demo", "debug", "tbd",
                     "untitled", "example"}
MAX_TASK_WORDS = 20


@dataclass
class CameraInfo:
    key: str
    height: int
    width: int
    codec: str | None
    storage: str  # video or image
    role: str | None
    confidence: str


@dataclass
class DatasetReport:
    repo_id: str
    root: str
    codebase_version: str
    fps: int
    robot_type: str | None
    episodes: int
    frames: int
    features: dict[str, dict]
    cameras: list[CameraInfo]
    tasks: dict[str, int]  # task -> episodes
    joint_units: dict
    problems: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def task_problem(task: str) -> str | None:
    """Why a task string is not a usable instruction, or None."""
    t = (task or "").strip()
    if t.lower().strip(".!") in PLACEHOLDER_TASKS or re.fullmatch(r"(task|episode|demo)[ _-]?\d*", t.lower()):
        return "a placeholder"
    if len(t.split()) > MAX_TASK_WORDS:
        return f"{len(t.split())} words long (an instruction is a short imperative)"
    return None


def episode_tasks(meta) -> dict[int, str]:
    """Each episode's (first) task string."""
    out = {}
    for row in meta.episodes.select_columns(["episode_index", "tasks"]):
        tasks = row["tasks"] or [""]
        out[int(row["episode_index"])] = str(tasks[0])
    return out


def inspect_dataset(meta, roles: CameraRoles | None = None) -> DatasetReport:
    """The report for a LeRobotDatasetMetadata."""
    roles = roles or CameraRoles.load()
    feats = meta.features
    cams = []
    for name in camera_names(feats):
        ft = feats[IMAGE_PREFIX + name]
        info = ft.get("info") or {}
        shape = list(ft["shape"])
        names = ft.get("names") or ["height", "width", "channels"]
        hw = dict(zip(names, shape, strict=False))
        role, confidence, _ = roles.infer(name)
        cams.append(CameraInfo(IMAGE_PREFIX + name, int(hw.get("height", shape[0])), int(hw.get("width", shape[1])),
                               info.get("video.codec"), ft["dtype"], role, confidence))
    per_episode = episode_tasks(meta)
    tasks = dict(Counter(per_episode.values()).most_common())
    units = infer_units(feats, Path(meta.root), meta.robot_type)
    problems = []
    for cam in cams:
        short = cam.key.removeprefix(IMAGE_PREFIX)
        if cam.role is None:
            problems.append(f"camera {short}: no role inferred ({cam.confidence}); `smolmem curate cameras --map "
                            f"{short}=<top|front|side|wrist>`")
        elif cam.role != short:
            problems.append(f"camera {short}: probably {cam.role} ({cam.confidence} confidence); `smolmem curate "
                            "cameras` renames it")
    for task, n in tasks.items():
        why = task_problem(task)
        if why:
            problems.append(f"task {task!r} ({n} episodes) is {why}; `smolmem curate caption` writes instructions")
    if units.convention == UNKNOWN:
        problems.append("joint units unknown (" + "; ".join(units.evidence) + "); `smolmem curate units --declare "
                        "degrees|range_m100_100`")
    if not meta.robot_type:
        problems.append("robot_type is not set")
    for key in ("observation.state", "action"):
        if key not in feats:
            problems.append(f"no {key} feature: LeRobot policies need it")
    return DatasetReport(repo_id=meta.repo_id, root=str(meta.root), codebase_version=str(meta.info.codebase_version),
                         fps=int(meta.fps), robot_type=meta.robot_type, episodes=int(meta.total_episodes),
                         frames=int(meta.total_frames),
                         features={k: {"dtype": v["dtype"], "shape": list(v["shape"])} for k, v in feats.items()},
                         cameras=cams, tasks=tasks, joint_units=units.to_dict(), problems=problems)


def format_report(r: DatasetReport) -> str:
    lines = [f"{r.repo_id}  ({r.root})",
             f"  format {r.codebase_version} · {r.fps} fps · robot {r.robot_type or '?'} · {r.episodes} episodes · "
             f"{r.frames} frames ({r.frames / max(r.fps, 1) / 60:.1f} min)", "", "  cameras"]
    for c in r.cameras:
        role = f"{c.role} ({c.confidence})" if c.role else f"? ({c.confidence})"
        lines.append(f"    {c.key:<34} {c.width}x{c.height:<6} {c.codec or c.storage:<6} role {role}")
    lines += ["", "  features"]
    for k, v in r.features.items():
        if not k.startswith(IMAGE_PREFIX):
            lines.append(f"    {k:<34} {v['dtype']:<8} {v['shape']}")
    lines += ["", f"  joint units: {r.joint_units['convention']}"]
    lines += [f"    {e}" for e in r.joint_units["evidence"]]
    lines += ["", f"  tasks ({len(r.tasks)})"]
    for task, n in list(r.tasks.items())[:15]:
        lines.append(f"    {n:>5} × {task[:90]!r}")
    if len(r.tasks) > 15:
        lines.append(f"    ... and {len(r.tasks) - 15} more")
    lines += ["", f"  problems ({len(r.problems)})" if r.problems else "  no problems found"]
    lines += [f"    - {p}" for p in r.problems]
    return "\n".join(lines)
