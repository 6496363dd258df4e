"""Conveyor (imagination): a cube glides along a belt at a random speed; grasp it where it will be.

The belt is frictionless along its length and the cube is launched at reset, so it moves at constant
speed until the gripper takes it. Speed and direction vary per episode; one frame cannot tell them.
"""

from __future__ import annotations

import mujoco
import numpy as np

from smolmem.sim.tasks.base import (
    COLORS,
    CUBE_HALF,
    EpisodeState,
    Task,
    add_bowl,
    add_cube,
    body_geoms,
    body_state,
    set_free_pose,
)

BELT_X = 0.215
BELT_TOP = 0.01
BELT_HALF_LENGTH = 0.3

_TEMPLATES = ("pick the {c} cube off the belt and put it in the {t} bowl",
              "grab the moving {c} cube and drop it in the {t} bowl")


class Conveyor(Task):
    name = "Conveyor"
    failure = "the cube left the belt"
    max_steps = 230

    def __init__(self, speed_range: tuple[float, float] = (0.02, 0.045)):
        self.speed_range = speed_range

    def build(self, spec: mujoco.MjSpec) -> None:
        spec.worldbody.add_geom(
            name="belt", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.035, BELT_HALF_LENGTH, BELT_TOP / 2],
            pos=[BELT_X, 0.0, BELT_TOP / 2], rgba=[0.15, 0.15, 0.17, 1], condim=1, priority=1,
        )
        for side in (-1, 1):
            spec.worldbody.add_geom(
                name=f"belt_rail{side + 1}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.003, BELT_HALF_LENGTH, 0.003],
                pos=[BELT_X + side * 0.038, 0.0, BELT_TOP + 0.001], rgba=[0.6, 0.6, 0.62, 1], contype=0, conaffinity=0,
            )
        add_cube(spec, "cube")
        add_bowl(spec, "bowl")

    def bind(self, model: mujoco.MjModel) -> None:
        self.cube_body = model.body("cube").id
        self.cube_geom = model.geom("cube_geom").id
        self.cube_dof = model.joint("cube_joint").dofadr[0]
        self.bowl_mocap = model.body("bowl").mocapid[0]
        self.bowl_geoms = body_geoms(model, "bowl")

    def reset(self, model, data, rng, cue_rng, options) -> EpisodeState:
        names = list(COLORS)
        cube_c, bowl_c = (names[i] for i in rng.choice(len(names), size=2, replace=False))
        direction = 1.0 if rng.integers(2) else -1.0
        speed = rng.uniform(*self.speed_range)
        y0 = -direction * rng.uniform(0.11, 0.14)
        set_free_pose(model, data, "cube_joint", [BELT_X, y0, BELT_TOP + CUBE_HALF + 1e-4], 0.0)
        data.qvel[self.cube_dof + 1] = direction * speed
        # The bowl sits off the belt on the side the cube comes from, so the carry is short.
        self.bowl_xy = np.array([0.13, -direction * rng.uniform(0.07, 0.12)])
        data.mocap_pos[self.bowl_mocap] = [*self.bowl_xy, 0.0]
        model.geom_rgba[self.cube_geom, :3] = COLORS[cube_c]
        for g in self.bowl_geoms:
            model.geom_rgba[g, :3] = COLORS[bowl_c]
        instruction = _TEMPLATES[int(rng.integers(len(_TEMPLATES)))].format(c=cube_c, t=bowl_c)
        return EpisodeState(instruction=instruction, extras={
            "cube_start": np.array([BELT_X, y0, BELT_TOP + CUBE_HALF]), "velocity": np.array([0.0, direction * speed, 0]),
            "bowl_xy": self.bowl_xy.copy(),
        })

    def environment_state(self, model, data) -> np.ndarray:
        return np.array([*body_state(data, self.cube_body), *self.bowl_xy], dtype=np.float32)

    def evaluate(self, model, data, tcp) -> tuple[bool, bool]:
        cube = data.xpos[self.cube_body]
        in_bowl = np.linalg.norm(cube[:2] - self.bowl_xy) < 0.035 and cube[2] < 0.03
        resting = np.linalg.norm(data.cvel[self.cube_body][3:]) < 0.05
        off_belt = abs(cube[1]) > BELT_HALF_LENGTH or cube[2] < -0.02
        return bool(in_bowl and resting and tcp[2] - cube[2] > 0.02), bool(off_belt)
