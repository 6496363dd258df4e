"""Labelled first frames from a twin: reset on each seed, render the cameras, read the layout from the simulator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm


@dataclass
class LayoutFrames:
    """N first frames: images per camera (N, H, W, 3 uint8), instructions, layout states (N, 6), seeds, and
    where the object and the goal appear in each camera (N, 2, 2: (u, v) in [-1, 1], NaN when out of view)."""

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
                  environment_state="layout")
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
            world = np.array([states[i][:3], [*states[i][4:6], 0.0]])
            for c in cameras:
                points[c][i] = project(env.model, env.data, env.handles.cameras[c], world)
            instructions.append(env.instruction)
    finally:
        env.close()
    return LayoutFrames(images=images, instructions=instructions, states=states, seeds=[int(s) for s in seeds],
                        image_points=points)
