"""What every twin task provides: objects to build, a seeded reset, per-step rules and a success test."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import mujoco
import numpy as np

CUBE_HALF = 0.0125
# `Task.outcome` labels every task can give
SUCCEEDED = "succeeded"
NOT_DONE = "not done in time"
COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.1),
    "green": (0.15, 0.7, 0.2),
    "blue": (0.12, 0.3, 0.9),
    "yellow": (0.95, 0.85, 0.1),
    "purple": (0.55, 0.2, 0.75),
    "orange": (1.0, 0.5, 0.05),
}


@dataclass
class EpisodeState:
    """What a task drew at reset; the scripted expert reads it (privileged information)."""

    instruction: str = ""
    extras: dict = field(default_factory=dict)


class Task(abc.ABC):
    """A twin task. Subclasses add objects in `build`, then `bind` ids after compilation."""

    name: str = ""
    max_steps: int = 200
    # instructions this task can give in place of its own, to test that a policy reads them (TwinEnv's
    # `language_probe`, passed to `reset` as options["language_probe"])
    language_probes: tuple[str, ...] = ()
    failure = "failed"  # `outcome` of an episode `evaluate` ended as failed

    @abc.abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add this task's bodies and geoms to the scene."""

    @abc.abstractmethod
    def bind(self, model: mujoco.MjModel) -> None:
        """Look up ids in the compiled model."""

    @abc.abstractmethod
    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator,
              cue_rng: np.random.Generator, options: dict) -> EpisodeState:
        """Place objects for a new episode. `cue_rng` is a stream no layout draw may use."""

    def hold_pose(self, step: int) -> bool:
        """True while the arm must stay at its start pose (its action is ignored)."""
        return False

    def before_step(self, model: mujoco.MjModel, data: mujoco.MjData, step: int) -> None:  # noqa: B027
        """Update anything that changes with time (e.g. a cue's visibility) before physics runs; default: nothing."""

    @abc.abstractmethod
    def environment_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """This step's privileged state (metres, radians, world frame: where the thing to act on is and where
        it has to go), float32 in `smolmem.schema.ENVIRONMENT_STATE_NAMES` order. A policy that reads it is an
        upper bound for one that must see it."""

    @abc.abstractmethod
    def evaluate(self, model: mujoco.MjModel, data: mujoco.MjData, tcp: np.ndarray) -> tuple[bool, bool]:
        """Return (success, failed) after a step."""

    def track(self, data: mujoco.MjData, gripper: float) -> None:  # noqa: B027
        """Follow what happens in the episode after each step (`gripper`: the jaw in LeRobot's 0-100), for
        `outcome`; default: nothing."""

    def outcome(self, success: bool, failed: bool) -> str:
        """How the episode ended (`success`, `failed`: `evaluate`'s last answer), in a few words a person reads
        ("placed", "slipped from the jaws", ...): what went wrong, not only that it did."""
        return SUCCEEDED if success else (self.failure if failed else NOT_DONE)


def body_state(data: mujoco.MjData, body: int) -> list[float]:
    """A body's (x, y, z) and yaw (about the world z axis)."""
    w, x, y, z = data.xquat[body]
    return [*data.xpos[body], float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))]


def add_cube(spec: mujoco.MjSpec, name: str, rgba=(0.8, 0.1, 0.1, 1.0)) -> None:
    """A free 2.5 cm, 20 g cube."""
    body = spec.worldbody.add_body(name=name, pos=[0.2, 0.0, CUBE_HALF])
    body.add_freejoint(name=f"{name}_joint")
    body.add_geom(
        name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[CUBE_HALF] * 3, mass=0.02,
        rgba=list(rgba), friction=[1.0, 0.01, 0.001], condim=4, solref=[0.004, 1.0],
    )


def add_bowl(spec: mujoco.MjSpec, name: str, radius: float = 0.045, height: float = 0.03) -> None:
    """A mocap bowl: a floor disc and a ring of wall segments, movable at reset through mocap_pos."""
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0.2, 0.15, 0.0])
    body.add_geom(name=f"{name}_floor", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, 0.002, 0],
                  pos=[0, 0, 0.002], rgba=[0.5, 0.5, 0.5, 1])
    n = 12
    seg = 2 * radius * np.tan(np.pi / n) * 1.05
    for i in range(n):
        a = 2 * np.pi * i / n
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, np.array([0.0, 0.0, 1.0]), a)
        body.add_geom(
            name=f"{name}_wall{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.003, seg / 2, height / 2],
            pos=[radius * np.cos(a), radius * np.sin(a), height / 2], quat=quat.tolist(), rgba=[0.5, 0.5, 0.5, 1],
        )


def add_pad(spec: mujoco.MjSpec, name: str, radius: float = 0.035) -> None:
    """A flat, contact-free coloured disc on the table (a place target or a spot)."""
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0.2, -0.15, 0.0])
    body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, 0.0008, 0],
                  pos=[0, 0, 0.0008], contype=0, conaffinity=0, rgba=[0.5, 0.5, 0.5, 1])


def body_geoms(model: mujoco.MjModel, body_name: str) -> list[int]:
    bid = model.body(body_name).id
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == bid]


def set_free_pose(model: mujoco.MjModel, data: mujoco.MjData, joint: str, pos, yaw: float = 0.0) -> None:
    adr = model.joint(joint).qposadr[0]
    dof = model.joint(joint).dofadr[0]
    data.qpos[adr:adr + 3] = pos
    data.qpos[adr + 3:adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    data.qvel[dof:dof + 6] = 0.0


def sample_workspace_point(rng: np.random.Generator, r=(0.15, 0.25), angle=(-0.6, 0.6)) -> np.ndarray:
    """A point on the table in the arm's comfortable reach (polar around the base)."""
    rad = rng.uniform(*r)
    a = rng.uniform(*angle)
    return np.array([rad * np.cos(a), rad * np.sin(a)])


def sample_separated(rng: np.random.Generator, n: int, min_dist: float, **kw) -> list[np.ndarray]:
    """n workspace points at least min_dist apart (rejection sampling)."""
    for _ in range(1000):
        pts = [sample_workspace_point(rng, **kw) for _ in range(n)]
        if all(np.linalg.norm(a - b) >= min_dist for i, a in enumerate(pts) for b in pts[i + 1:]):
            return pts
    raise RuntimeError("could not place objects apart; the workspace is too small for this layout")
