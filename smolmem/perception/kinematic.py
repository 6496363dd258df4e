"""Layout labels that a real arm's recording holds: where the gripper closed on the object and where it opened over
the goal, by forward kinematics of the recorded joints.

A pick-and-place demonstration shows the layout through what the arm did: the gripper closes where the object is,
with its jaws turned to the object's yaw, and opens over the goal. `kinematic_layout` reads those two moments from
the gripper command (`action`) and the arm's pose from `observation.state`, and puts the tool centre point's
position and jaw heading through the arm's kinematic model (its MJCF, as a URDF would). Nothing comes from the
simulator: the same labels come out of a `lerobot-record` dataset of a real SO-101. They are in
`ENVIRONMENT_STATE_NAMES` order, so a policy told them and a perception that predicts them use the twins' layout
machinery unchanged; the kind `kinematic` in the feature names says where they came from.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE

from smolmem.errors import SmolMemError
from smolmem.schema import GRIPPER, KINEMATIC, MOTOR_FEATURES, MOTOR_NAMES, environment_state_names
from smolmem.sim.arms import ArmSpec, get_arm
from smolmem.sim.scene import compile_scene, new_scene_spec

logger = logging.getLogger(__name__)

_GRIPPER = MOTOR_NAMES.index(GRIPPER)


@dataclass(frozen=True)
class GripEvents:
    """Frame indices within an episode: the gripper starts closing on the object, then starts opening."""

    grasp: int
    release: int


def grip_events(gripper_command: np.ndarray) -> GripEvents | None:
    """The first close after the gripper was opened, and the first open after it: crossings of the midpoint of
    the episode's command range. None for an episode with no open-close-open (nothing was picked and placed)."""
    g = np.asarray(gripper_command, dtype=np.float64)
    if len(g) < 3 or g.max() - g.min() < 5.0:  # 0-100 units: a gripper that never moved
        return None
    mid = (g.max() + g.min()) / 2
    above = g > mid
    opened = np.flatnonzero(above)
    if not len(opened):
        return None
    closing = np.flatnonzero(~above[opened[0]:])
    if not len(closing):
        return None
    grasp = int(opened[0] + closing[0])
    reopening = np.flatnonzero(above[grasp:])
    if not len(reopening):
        return None
    return GripEvents(grasp=grasp, release=int(grasp + reopening[0]))


class ArmKinematics:
    """Forward kinematics of an arm's tool centre point from joint positions in LeRobot units."""

    def __init__(self, arm: ArmSpec | str):
        self.arm = get_arm(arm) if isinstance(arm, str) else arm
        handles = compile_scene(new_scene_spec(self.arm, 64))
        self.model, self.data = handles.model, mujoco.MjData(handles.model)
        self.qpos, self.site = handles.arm_qpos, handles.tcp_site
        self.handles = handles
        self.jaws = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"arm/{name}")
                     for name in ("fixed_jaw", "moving_jaw")]

    def pose(self, joints: np.ndarray) -> tuple[np.ndarray, float]:
        """(x, y, z) of the tool centre point in metres (world frame) and the jaw heading in radians."""
        self.data.qpos[self.qpos] = self.arm.from_lerobot(np.asarray(joints, dtype=np.float64))
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)  # the cameras' poses too: a wrist camera moves with the arm
        rot = self.data.site_xmat[self.site].reshape(3, 3)
        return self.data.site_xpos[self.site].copy(), float(np.arctan2(rot[1, 0], rot[0, 0]))


    def jaw_offset(self, joints: np.ndarray) -> float:
        """How far in front of the tool centre point, along the jaw heading, the point midway between the two jaws
        is at this pose (metres): where an object sits between open jaws before they close on it."""
        tcp, _ = self.pose(joints)
        if min(self.jaws) < 0:
            raise SmolMemError("the arm's model names no fixed_jaw and moving_jaw geoms to find the jaws' opening by")
        rot = self.data.site_xmat[self.site].reshape(3, 3)
        middle = (self.data.geom_xpos[self.jaws[0]] + self.data.geom_xpos[self.jaws[1]]) / 2
        return float((middle - tcp) @ rot[:, 0])


def wrap_quarter_turn(yaw: float) -> float:
    """A cube's yaw in [-45°, 45°): a cube looks the same every 90°."""
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def kinematic_layout(states: np.ndarray, actions: np.ndarray, kinematics: ArmKinematics) -> np.ndarray | None:
    """One episode's (T, 6) joint states and commands -> float32[6]: the grasp point (x, y, z), the jaw heading
    there, the release point (x, y); None when the episode has no grasp and release."""
    events = grip_events(np.asarray(actions)[:, _GRIPPER])
    return None if events is None else layout_at(states, events, kinematics)


def layout_at(states: np.ndarray, events: GripEvents, kinematics: ArmKinematics) -> np.ndarray:
    """The grasp and release points of an episode's (T, 6) joint states at its grip events."""
    grasp, heading = kinematics.pose(states[events.grasp])
    release, _ = kinematics.pose(states[events.release])
    return np.array([*grasp, wrap_quarter_turn(heading), release[0], release[1]], dtype=np.float32)


@dataclass
class EpisodeLayouts:
    """A dataset's per-episode kinematic layouts: episode index -> float32[6]; episodes without a pick and place
    are listed apart."""

    layouts: dict[int, np.ndarray]
    skipped: list[int]
    grasps: dict[int, int]  # episode -> the frame the gripper starts closing
    # episode -> how far in front of the grasp point the object sat, between the open jaws (ArmKinematics.jaw_offset)
    jaw_offsets: dict[int, float] = field(default_factory=dict)


def dataset_layouts(dataset, robot: str) -> EpisodeLayouts:
    """Kinematic layouts of every episode of a LeRobotDataset (its observation.state and action columns)."""
    names = dataset.meta.features.get("observation.state", {}).get("names") or []
    if list(names) != MOTOR_FEATURES:
        raise SmolMemError(f"kinematic labels need observation.state with the joints {MOTOR_FEATURES} (an SO-100/SO-101 "
                           f"recording); this dataset has {list(names)}")
    kinematics = ArmKinematics(robot)
    columns = dataset.hf_dataset.with_format("numpy", columns=["episode_index", "observation.state", "action"])[:]
    episodes = np.asarray(columns["episode_index"])
    states, actions = np.asarray(columns["observation.state"]), np.asarray(columns["action"])
    layouts, skipped, grasps, jaw_offsets = {}, [], {}, {}
    for ep in np.unique(episodes):
        rows = episodes == ep
        events = grip_events(actions[rows][:, _GRIPPER])
        if events is None:
            skipped.append(int(ep))
        else:
            layouts[int(ep)] = layout_at(states[rows], events, kinematics)
            grasps[int(ep)] = events.grasp
            jaw_offsets[int(ep)] = kinematics.jaw_offset(states[rows][events.grasp])
    if skipped:
        logger.warning("%d episode(s) show no grasp and release and get no layout label: %s", len(skipped),
                       skipped[:20])
    return EpisodeLayouts(layouts=layouts, skipped=skipped, grasps=grasps, jaw_offsets=jaw_offsets)


def kinematic_state_names() -> list[str]:
    return environment_state_names(KINEMATIC)


def write_kinematic_dataset(dataset, out_root: Path, robot: str, repo_id: str | None = None):
    """A copy of a LeRobotDataset whose observation.environment_state holds each episode's kinematic layout on every
    frame (any environment state it had is dropped first). Written next to `out_root` and moved into place, so a
    failure leaves nothing half-written."""
    from lerobot.datasets.dataset_tools import modify_features, recompute_stats

    out_root = Path(out_root)
    if out_root.exists():
        raise SmolMemError(f"{out_root} exists: choose a new --out-root (nothing was written)")
    labels = dataset_layouts(dataset, robot)
    if labels.skipped:
        raise SmolMemError(f"episode(s) {labels.skipped[:10]} show no grasp and release (the gripper never opened, "
                           "closed and opened again), so they have no layout: drop them first with "
                           "`lerobot-edit-dataset --operation.type=delete_episodes --operation.episode_indices="
                           f"{labels.skipped[:10]}`")
    episodes = np.asarray(dataset.hf_dataset.with_format("numpy", columns=["episode_index"])[:]["episode_index"])
    values = np.stack([labels.layouts[int(e)] for e in episodes]).astype(np.float32)
    info = {"dtype": "float32", "shape": [values.shape[1]], "names": kinematic_state_names()}
    repo_id = repo_id or f"{dataset.repo_id}_kinematic"
    out_root.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out_root.name}.", dir=out_root.parent))
    try:
        source = dataset
        if OBS_ENV_STATE in dataset.meta.features:
            source = modify_features(dataset, remove_features=[OBS_ENV_STATE], output_dir=work / "stripped",
                                     repo_id=repo_id)
        labelled = modify_features(source, add_features={OBS_ENV_STATE: (values, info)},
                                   output_dir=work / "labelled", repo_id=repo_id)
        recompute_stats(labelled)  # the added feature has none yet; the policy normalises it by them
        (work / "labelled").rename(out_root)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    logger.info("wrote %d episodes with kinematic layouts to %s", len(labels.layouts), out_root)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=out_root)
