"""Labelled first frames from a twin: reset on each seed, render the cameras, read the layout from the simulator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm


@dataclass
class LayoutFrames:
    """N first frames: images per camera (N, H, W, 3 uint8), instructions, layout states (N, 6) and seeds."""

    images: dict[str, np.ndarray]
    instructions: list[str]
    states: np.ndarray
    seeds: list[int]

    def __len__(self) -> int:
        return len(self.seeds)


def render_layouts(task: str, robot: str, seeds: list[int], cameras: list[str], image_size: int = 128,
                   progress: bool = True, desc: str = "render layouts") -> LayoutFrames:
    """The first frame of each seed's episode, exactly as an evaluation with that seed sees it."""
    from smolmem.sim.env import TwinEnv

    env = TwinEnv(task=task, robot=robot, image_size=image_size, cameras=tuple(cameras),
                  environment_state="layout")
    images = {c: np.empty((len(seeds), image_size, image_size, 3), dtype=np.uint8) for c in cameras}
    states = np.empty((len(seeds), 6), dtype=np.float32)
    instructions: list[str] = []
    try:
        for i, seed in enumerate(tqdm(seeds, desc=desc, unit="layout", disable=not progress)):
            obs, _ = env.reset(seed=int(seed))
            for c in cameras:
                images[c][i] = obs["pixels"][c]
            states[i] = obs["environment_state"]
            instructions.append(env.instruction)
    finally:
        env.close()
    return LayoutFrames(images=images, instructions=instructions, states=states, seeds=[int(s) for s in seeds])
