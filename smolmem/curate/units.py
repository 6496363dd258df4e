"""Which joint-unit convention a dataset's body joints use, from its data; and converting between them.

LeRobot 0.6.1's SO followers record body joints in degrees (`MotorNormMode.DEGREES`: `(raw - mid) * 360 /
4095`, mid the middle of the calibrated range, not clamped); datasets from earlier versions hold
`RANGE_M100_100` (the calibrated range mapped linearly onto -100..100, clamped) under the same feature
names. The gripper is 0..100 in both. Nothing in `meta/info.json` says which, so the evidence is read from
the values: a body joint beyond +-100 can only be degrees; a real arm's readings lie on a lattice of
encoder steps, 360/4095 degrees apart in degrees and 200/span apart from -100 in the range mode. A
convention declared by smolmem (`features[...]["info"]["joint_units"]`, written by the twin's recorder and
by every conversion here) is taken as given.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError
from smolmem.schema import motor_of

logger = logging.getLogger(__name__)

DEGREES = "degrees"
RANGE = "range_m100_100"
UNKNOWN = "unknown"
CONVENTIONS = (DEGREES, RANGE)
STEPS_PER_TURN = 4095  # STS3215: 4096 positions, LeRobot divides by resolution - 1
DEGREE_STEP = 360.0 / STEPS_PER_TURN
UNIT_KEYS = ("observation.state", "action")
MAX_SAMPLED_FRAMES = 20_000


@dataclass
class UnitsFinding:
    """The convention found for a dataset's body joints, and why."""

    convention: str
    evidence: list[str] = field(default_factory=list)
    declared: bool = False

    def to_dict(self) -> dict:
        return {"convention": self.convention, "declared": self.declared, "evidence": self.evidence}


def body_joints(names: list[str]) -> list[int]:
    """Indices of the body joints (every motor but the gripper) among a state's feature names."""
    return [i for i, n in enumerate(names) if "gripper" not in str(n)]


def declared_units(features: dict) -> str | None:
    found = {(features.get(k, {}).get("info") or {}).get("joint_units") for k in UNIT_KEYS if k in features}
    found.discard(None)
    return found.pop() if len(found) == 1 else None


def read_column(root: Path, key: str, max_frames: int = MAX_SAMPLED_FRAMES) -> np.ndarray:
    """The values of a vector feature from the dataset's frame tables (the first `max_frames` frames)."""
    import pyarrow.parquet as pq

    rows, n = [], 0
    for file in sorted((Path(root) / "data").glob("*/*.parquet")):
        table = pq.read_table(file, columns=[key])
        values = np.asarray(table.column(key).to_pylist(), dtype=np.float64)
        rows.append(values)
        n += len(values)
        if n >= max_frames:
            break
    if not rows:
        return np.zeros((0, 0))
    return np.concatenate(rows)[:max_frames]


def _on_lattice(values: np.ndarray, step: float, origin: float, tol: float = 0.02) -> bool:
    r = (values - origin) / step
    return bool(np.all(np.abs(r - np.round(r)) < tol))


def _range_span(values: np.ndarray) -> int | None:
    """The calibrated span (encoder steps) whose -100..100 lattice the values lie on, if any."""
    u = np.unique(values)
    if len(u) < 20:
        return None
    step = np.min(np.diff(u))
    if step <= 0:
        return None
    span = int(round(200.0 / step))
    for s in (span - 1, span, span + 1):
        if 100 <= s <= STEPS_PER_TURN and _on_lattice(u, 200.0 / s, -100.0):
            return s
    return None


def infer_units(features: dict, root: Path, robot_type: str | None = None) -> UnitsFinding:
    """The convention of the body joints of `observation.state`, with the evidence for it."""
    declared = declared_units(features)
    if declared in CONVENTIONS:
        return UnitsFinding(declared, [f"declared in meta/info.json: {declared}"], declared=True)
    if robot_type and robot_type.endswith("_twin"):
        return UnitsFinding(DEGREES, [f"robot_type {robot_type}: smolmem's twins record degrees"])
    if "observation.state" not in features:
        return UnitsFinding(UNKNOWN, ["no observation.state feature"])
    names = list(features["observation.state"].get("names") or [])
    values = read_column(root, "observation.state")
    if values.size:
        values = values[np.isfinite(values).all(axis=1)]  # NaN frames are validate's business
    if values.size == 0:
        return UnitsFinding(UNKNOWN, ["no frames"])
    body = body_joints(names) if names else list(range(values.shape[1]))
    evidence: list[str] = []
    peak = np.abs(values[:, body]).max(axis=0)
    beyond = [(names[j] if names else str(j), float(p)) for j, p in zip(body, peak, strict=True) if p > 100.0 + 1e-3]
    if beyond:
        joint, value = max(beyond, key=lambda t: t[1])
        return UnitsFinding(DEGREES, [f"{joint} reaches {value:.1f}: beyond +-100, which the -100..100 mode clamps to"])
    on_degree_lattice, spans = [], []
    for j in body:
        col = values[:, j]
        u = np.unique(col)
        if len(u) >= 20 and _on_lattice(u, DEGREE_STEP, u[0]):
            on_degree_lattice.append(names[j] if names else str(j))
        span = _range_span(col)
        if span:
            spans.append((names[j] if names else str(j), span))
    if len(on_degree_lattice) == len(body):
        return UnitsFinding(DEGREES, [f"every body joint moves in steps of 360/4095 deg ({', '.join(on_degree_lattice)})"])
    if len(spans) == len(body):
        return UnitsFinding(RANGE, ["every body joint lies on a -100..100 lattice of its calibrated span ("
                                    + ", ".join(f"{n}: {s} steps" for n, s in spans) + ")"])
    clamped = [names[j] if names else str(j) for j in body if np.any(np.abs(np.abs(values[:, j]) - 100.0) < 1e-4)]
    if clamped:
        evidence.append(f"{', '.join(clamped)} stop exactly at +-100 (the -100..100 mode clamps there)")
        return UnitsFinding(RANGE, evidence)
    evidence.append(f"every body joint stays within +-{float(peak.max()):.1f} and the values are not encoder-"
                    "quantised: either convention fits")
    return UnitsFinding(UNKNOWN, evidence)


def load_calibration(path: Path) -> dict[str, dict]:
    """A LeRobot calibration file: {motor: {id, drive_mode, homing_offset, range_min, range_max}}."""
    path = Path(path)
    try:
        cal = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise SmolMemError(f"cannot read calibration file {path}: {err}") from err
    for motor, entry in cal.items():
        if not {"range_min", "range_max"} <= set(entry):
            raise SmolMemError(f"{path}: motor {motor} has no range_min/range_max: is this a LeRobot calibration file "
                               "(~/.cache/huggingface/lerobot/calibration/robots/<type>/<id>.json)?")
        if entry["range_max"] == entry["range_min"]:
            raise SmolMemError(f"{path}: motor {motor} has range_min == range_max: recalibrate this arm")
    return cal


def convert_values(values: np.ndarray, names: list[str], calibration: dict[str, dict], to: str) -> np.ndarray:
    """Body joints of `values` (frames x motors) converted to `to`, exactly as LeRobot's motor bus would have read
    them with that convention (the gripper is left as it is)."""
    out = values.astype(np.float64).copy()
    for j in body_joints(names):
        motor = motor_of(names[j])
        if motor not in calibration:
            raise SmolMemError(f"the calibration file has no motor '{motor}' (it has {', '.join(calibration)}): "
                               "use the calibration of the arm that recorded this dataset")
        c = calibration[motor]
        span = float(c["range_max"]) - float(c["range_min"])
        sign = -1.0 if c.get("drive_mode") else 1.0
        if to == DEGREES:  # raw - mid = norm / 200 * span, with the range mode's drive-mode sign undone
            out[:, j] = sign * out[:, j] / 200.0 * span * 360.0 / STEPS_PER_TURN
        else:
            out[:, j] = np.clip(sign * out[:, j] * 200.0 * STEPS_PER_TURN / (360.0 * span), -100.0, 100.0)
    return out


def units_mismatch_message(finding: UnitsFinding, expected: str, what: str) -> str:
    other = "-100..100" if finding.convention == RANGE else "degrees"
    return (f"{what} holds body joints in {other} ({'; '.join(finding.evidence)}), but {expected} is expected: "
            f"convert it with `smolmem curate units --root DIR --to {expected} --calibration <the arm's LeRobot "
            "calibration .json> --out-root NEW_DIR`, or declare what it holds with `smolmem curate units --declare "
            "...` if this inference is wrong")


def require_units(features: dict, root: Path, robot_type: str | None, expected: str, what: str) -> UnitsFinding:
    """Refuse a dataset whose body-joint convention is known to differ from `expected`; warn when it is unknown."""
    finding = infer_units(features, root, robot_type)
    if finding.convention == UNKNOWN:
        logger.warning("%s: joint units could not be inferred (%s); assuming %s. Declare them with `smolmem curate "
                       "units --declare`.", what, "; ".join(finding.evidence), expected)
    elif finding.convention != expected:
        raise SmolMemError(units_mismatch_message(finding, expected, what))
    return finding


def declare_units(root: Path, convention: str) -> None:
    """Write the convention into `meta/info.json` (observation.state's and action's `info`), in place."""
    if convention not in CONVENTIONS:
        raise SmolMemError(f"unknown joint-unit convention {convention!r}: use {' or '.join(CONVENTIONS)}")
    file = Path(root) / "meta" / "info.json"
    info = json.loads(file.read_text())
    for key in UNIT_KEYS:
        if key in info["features"]:
            info["features"][key].setdefault("info", {})
            info["features"][key]["info"] = {**(info["features"][key]["info"] or {}), "joint_units": convention}
    file.write_text(json.dumps(info, indent=4))


def map_joint_columns(root: Path, fn) -> None:
    """Rewrite observation.state and action of the dataset at `root` (a working copy) as `fn(values, names)`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    for file in sorted((Path(root) / "data").glob("*/*.parquet")):
        table = pq.read_table(file)
        for key in UNIT_KEYS:
            if key not in table.column_names:
                continue
            names = list(info["features"][key].get("names") or [])
            values = np.asarray(table.column(key).to_pylist(), dtype=np.float64)
            converted = np.asarray(fn(values, names), dtype=np.float32)
            column = pa.array(list(converted), type=table.schema.field(key).type)
            table = table.set_column(table.column_names.index(key), key, column)
        pq.write_table(table, file)


def convert_dataset_units(root: Path, calibration: dict[str, dict], to: str) -> None:
    """Rewrite observation.state and action of the dataset at `root` (a working copy) in `to`, and declare it."""
    map_joint_columns(root, lambda values, names: convert_values(values, names, calibration, to))
    declare_units(root, to)
