"""Labelled first frames: from a twin (reset on each seed, render the cameras, read the layout from the simulator),
or from a recorded dataset (its episodes' first frames, labelled by the arm's kinematics: `kinematic.py`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from smolmem.errors import SmolMemError
from smolmem.schema import GOAL_XY, LAYOUT, OBJECT_POSITION, OBJECT_YAW


@dataclass
class LayoutFrames:
    """N first frames: images per camera (N, H, W, 3 uint8), instructions, layout states (N, 6), seeds, and
    where the object and the goal appear in each camera (N, 2, 2: (u, v) in [-1, 1], NaN when out of view; from a
    recording, N, 3, 2: the third is the arm's tool centre point at that frame)."""

    images: dict[str, np.ndarray]
    instructions: list[str]
    states: np.ndarray
    seeds: list[int]
    image_points: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.seeds)


def project(model, data, camera: int, points: np.ndarray) -> np.ndarray:
    """World points (P, 3) -> (P, 2) image coordinates of a MuJoCo camera, (u right, v down) in [-1, 1];
    NaN for a point behind the camera or outside its square image."""
    rot = data.cam_xmat[camera].reshape(3, 3)
    local = (points - data.cam_xpos[camera]) @ rot  # camera frame: x right, y up, looking along -z
    focal = 1.0 / np.tan(np.radians(model.cam_fovy[camera]) / 2)
    depth = -local[:, 2]
    uv = np.stack([focal * local[:, 0], -focal * local[:, 1]], axis=1) / depth[:, None]
    uv[(depth <= 0) | (np.abs(uv) > 1).any(axis=1)] = np.nan
    return uv


def render_layouts(task: str, robot: str, seeds: list[int], cameras: list[str], image_size: int = 128,
                   progress: bool = True, desc: str = "render layouts") -> LayoutFrames:
    """The first frame of each seed's episode, exactly as an evaluation with that seed sees it."""
    from smolmem.sim.env import TwinEnv

    env = TwinEnv(task=task, robot=robot, image_size=image_size, cameras=tuple(cameras),
                  environment_state=LAYOUT)
    images = {c: np.empty((len(seeds), image_size, image_size, 3), dtype=np.uint8) for c in cameras}
    states = np.empty((len(seeds), 6), dtype=np.float32)
    instructions: list[str] = []
    points = {c: np.empty((len(seeds), 2, 2), dtype=np.float32) for c in cameras}
    try:
        for i, seed in enumerate(tqdm(seeds, desc=desc, unit="layout", disable=not progress)):
            obs, _ = env.reset(seed=int(seed))
            for c in cameras:
                images[c][i] = obs["pixels"][c]
            states[i] = obs["environment_state"]
            world = np.array([states[i][OBJECT_POSITION], [*states[i][GOAL_XY], 0.0]])
            for c in cameras:
                points[c][i] = project(env.model, env.data, env.handles.cameras[c], world)
            instructions.append(env.instruction)
    finally:
        env.close()
    return LayoutFrames(images=images, instructions=instructions, states=states, seeds=[int(s) for s in seeds],
                        image_points=points)


def dataset_frames(dataset, layouts: dict[int, np.ndarray], cameras: list[str], kinematics=None,
                   progress: bool = True, frames: dict[int, list[int]] | None = None,
                   object_ahead: float = 0.0) -> LayoutFrames:
    """The first frame of each labelled episode of a LeRobotDataset (or the frames listed per episode in
    `frames`, frame indices within it, all showing the layout before the grasp), with its kinematic layout
    (`smolmem.perception.kinematic`). With `kinematics` (an ArmKinematics: a calibrated rig, the cameras' poses
    known), also where the grasp and release points appear in each camera at that frame's arm pose; the object's
    point `object_ahead` metres in front of the grasp point along the jaw heading (where it sat between the jaws),
    and the arm's own tool centre point at that frame (a point the calibration can be checked against)."""
    keys = {c: f"observation.images.{c}" for c in cameras}
    missing = [k for k in keys.values() if k not in dataset.meta.features]
    if missing:
        have = sorted(k for k in dataset.meta.features if k.startswith("observation.images."))
        raise SmolMemError(f"the perception reads {missing}; the dataset has {have}: pass --cameras with its "
                           "camera names")
    starts = dataset.meta.episodes["dataset_from_index"]
    rows = [(ep, t) for ep in sorted(layouts) for t in ((frames or {}).get(ep) or [0])]
    episodes = [ep for ep, _ in rows]
    tasks = dataset.meta.episodes["tasks"]
    images = {c: [] for c in cameras}
    instructions: list[str] = []
    points = {c: [] for c in cameras} if kinematics is not None else None
    for ep, t in tqdm(rows, desc="read labelled frames", unit="frame", disable=not progress):
        item = dataset[int(starts[ep]) + t]
        for c, key in keys.items():
            images[c].append((item[key].permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8))
        task = tasks[ep]
        instructions.append(task[0] if isinstance(task, list | tuple | np.ndarray) else str(task))
        if points is not None:
            tcp, _ = kinematics.pose(item["observation.state"].numpy())
            state = layouts[ep]
            ahead = object_ahead * np.array([np.cos(state[OBJECT_YAW]), np.sin(state[OBJECT_YAW]), 0.0])
            world = np.array([state[OBJECT_POSITION] + ahead, [*state[GOAL_XY], 0.0], tcp])
            for c in cameras:
                points[c].append(project(kinematics.model, kinematics.data, kinematics.handles.cameras[c], world))
    return LayoutFrames(images={c: np.stack(v) for c, v in images.items()}, instructions=instructions,
                        states=np.stack([layouts[e] for e in episodes]).astype(np.float32), seeds=episodes,
                        image_points={c: np.stack(v).astype(np.float32) for c, v in points.items()}
                        if points is not None else None)
