"""CueRecall (memory): K identical spots, one lit for a moment while the arm is held still; later touch it.

After the cue is gone nothing in the scene or the arm differs between cue indices (for the same seed),
so a policy without memory cannot beat 1/K. The cue index comes from its own random stream, and
`options={"cue_index": i}` overrides it without changing any other draw.
"""

from __future__ import annotations

import mujoco
import numpy as np

from smolmem.errors import SmolMemError
from smolmem.sim.tasks.base import EpisodeState, Task, add_pad

CHUNK_STEPS = 50
SPOT_RADIUS = 0.03
TOUCH_HEIGHT = 0.03
CUE_RGBA = np.array([1.0, 0.1, 0.05, 1.0])

_TEMPLATES = ("touch the spot that lit up", "tap the spot that flashed at the start",
              "point at the spot that was marked")


class CueRecall(Task):
    name = "CueRecall"
    failure = "touched a spot that was not cued"

    def __init__(self, num_spots: int = 3, cue_steps: int = 10, delay_steps: int = 60):
        if num_spots < 2:
            raise SmolMemError(f"CueRecall needs at least 2 spots (got num_spots={num_spots}); use --num-spots 3")
        if num_spots > 6:
            raise SmolMemError(f"CueRecall fits at most 6 spots on the table (got num_spots={num_spots})")
        if cue_steps < 1:
            raise SmolMemError(f"cue_steps must be at least 1 (got {cue_steps})")
        if delay_steps < cue_steps:
            raise SmolMemError(
                f"the delay ({delay_steps} steps) is shorter than the cue ({cue_steps} steps); "
                f"use a delay of more than {CHUNK_STEPS} steps so the task needs memory across a chunk"
            )
        self.num_spots = num_spots
        self.cue_steps = cue_steps
        self.delay_steps = delay_steps
        self.max_steps = cue_steps + delay_steps + 90

    @property
    def release_step(self) -> int:
        """First step at which the arm may move."""
        return self.cue_steps + self.delay_steps

    def build(self, spec: mujoco.MjSpec) -> None:
        for i in range(self.num_spots):
            add_pad(spec, f"spot{i}", radius=SPOT_RADIUS)

    def bind(self, model: mujoco.MjModel) -> None:
        self.spot_mocap = [model.body(f"spot{i}").mocapid[0] for i in range(self.num_spots)]
        self.spot_geom = [model.geom(f"spot{i}_geom").id for i in range(self.num_spots)]

    def reset(self, model, data, rng, cue_rng, options) -> EpisodeState:
        # Spots on an arc in front of the arm, jittered; the layout uses `rng` only.
        span = 0.5 + 0.12 * self.num_spots
        angles = np.linspace(-span / 2, span / 2, self.num_spots) + rng.uniform(-0.05, 0.05, self.num_spots)
        radius = rng.uniform(0.18, 0.22)
        self.spots = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
        for mocap, xy in zip(self.spot_mocap, self.spots, strict=True):
            data.mocap_pos[mocap] = [*xy, 0.0]
        shade = rng.uniform(0.55, 0.8)
        self.base_rgba = np.array([shade, shade, shade * 0.95, 1.0])
        instruction = _TEMPLATES[int(rng.integers(len(_TEMPLATES)))]
        drawn = int(cue_rng.integers(self.num_spots))
        cue = options.get("cue_index", drawn) if options else drawn
        if not 0 <= int(cue) < self.num_spots:
            raise SmolMemError(f"cue_index {cue} is out of range for {self.num_spots} spots (0..{self.num_spots - 1})")
        self.cue_index = int(cue)
        self.touched: int | None = None
        self.before_step(model, data, 0)
        return EpisodeState(instruction=instruction, extras={
            "spots": self.spots.copy(), "cue_index": self.cue_index, "release_step": self.release_step,
        })

    def hold_pose(self, step: int) -> bool:
        return step < self.release_step

    def before_step(self, model, data, step: int) -> None:
        for i, g in enumerate(self.spot_geom):
            lit = i == self.cue_index and step < self.cue_steps
            model.geom_rgba[g] = CUE_RGBA if lit else self.base_rgba

    def environment_state(self, model, data) -> np.ndarray:
        """The cued spot, as object and goal: the answer the memory has to keep, at every step."""
        x, y = self.spots[self.cue_index]
        return np.array([x, y, 0.0, 0.0, x, y], dtype=np.float32)

    def evaluate(self, model, data, tcp) -> tuple[bool, bool]:
        if tcp[2] > TOUCH_HEIGHT:
            return False, False
        dists = np.linalg.norm(self.spots - tcp[:2], axis=1)
        hit = int(np.argmin(dists))
        if dists[hit] > SPOT_RADIUS:
            return False, False
        return hit == self.cue_index, hit != self.cue_index
