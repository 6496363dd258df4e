"""Scripted experts: Cartesian waypoints for the TCP, eased in time and turned into joint targets by IK.

Each expert reads the task's privileged episode state (where the cube is, which spot was cued, how fast
the belt runs) and returns actions in LeRobot units, exactly what a teleoperator would send.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smolmem.sim.env import TwinEnv
from smolmem.sim.ik import ArmIK, top_down_frame
from smolmem.sim.tasks.base import CUBE_HALF
from smolmem.sim.tasks.conveyor import BELT_TOP

HOVER_Z = 0.065
GRIP_OPEN = 55.0
GRIP_CLOSED = 0.0
# The TCP is where a closed grip holds the cube: centred on it, the fixed jaw's face clears the cube by 0.5 mm.
# The open jaws descend this far nearer the fixed jaw's side (the cube sits mid-opening), so that a few mm or
# degrees of error still clear it; closing slides the cube onto the fixed jaw.
OPEN_JAW_OFFSET = 0.01

Target = np.ndarray | Callable[[int], np.ndarray]


@dataclass
class Waypoint:
    """Move the TCP to `pos` (fixed, or a function of the env step) with jaw heading `yaw`, in `steps`."""

    pos: Target
    yaw: float
    grip: float
    steps: int


class WaypointExpert(abc.ABC):
    """Follows a task-specific list of waypoints; subclasses write `plan`."""

    def __init__(self, env: TwinEnv):
        self.env = env
        h = env.handles
        self.ik = ArmIK(env.model, h.tcp_site, h.arm_qpos, h.arm_dof)
        self._yaw_offset = self._natural_yaw_offset()
        self.reset()

    def reset(self) -> None:
        """Call after env.reset(): plans the new episode."""
        env = self.env
        self._q = env.rest_q[:5].copy()
        start_pos, _ = self.ik.tcp_pose(self._q)
        self._segments = self.plan()
        self._seg = 0
        self._seg_step = 0
        self._from = (start_pos, self.natural_yaw(start_pos), float(env.arm.rest_pose_deg[5]))

    @abc.abstractmethod
    def plan(self) -> list[Waypoint]:
        """The episode's waypoints, from the task's privileged episode state."""

    def act(self) -> np.ndarray:
        """Action for the env's current step, in LeRobot units."""
        env = self.env
        if env.task_spec.hold_pose(env.step_count) or self._seg >= len(self._segments):
            if self._seg >= len(self._segments):
                return self._action(self._q, self._from[2])
            return env.arm.to_lerobot(env.rest_q)
        wp = self._segments[self._seg]
        self._seg_step += 1
        s = min(1.0, self._seg_step / wp.steps)
        ease = 0.5 - 0.5 * np.cos(np.pi * s)
        p0, yaw0, g0 = self._from
        target = wp.pos(env.step_count) if callable(wp.pos) else wp.pos
        pos = p0 + ease * (target - p0)
        yaw = yaw0 + ease * _wrap(wp.yaw - yaw0)
        grip = g0 + ease * (wp.grip - g0)
        self._q = self.ik.solve(self._q, pos, top_down_frame(yaw))
        if s >= 1.0:
            self._from = (target, wp.yaw, wp.grip)
            self._seg += 1
            self._seg_step = 0
        return self._action(self._q, grip)

    @property
    def done(self) -> bool:
        return self._seg >= len(self._segments)

    def _action(self, q5: np.ndarray, grip: float) -> np.ndarray:
        deg = np.rad2deg(q5)
        return np.array([*deg, grip], dtype=np.float32)

    def _natural_yaw_offset(self) -> float:
        _, rot = self.ik.tcp_pose(self.env.rest_q)
        return float(np.arctan2(rot[1, 0], rot[0, 0]))

    def natural_yaw(self, pos: np.ndarray) -> float:
        """Jaw heading the arm reaches at `pos` with the wrist roll near zero."""
        return float(np.arctan2(pos[1], pos[0]) + self._yaw_offset)

    def open_jaw_target(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        """Where the TCP descends with open jaws to grasp an object centred at `pos` with jaw heading `yaw`."""
        return pos - OPEN_JAW_OFFSET * np.array([np.cos(yaw), np.sin(yaw), 0.0])

    def grasp_yaw(self, pos: np.ndarray, object_yaw: float) -> float:
        """Of the four headings that grasp a cube of yaw `object_yaw`, the one nearest the natural heading."""
        natural = self.natural_yaw(pos)
        candidates = object_yaw + np.pi / 2 * np.arange(-4, 5)
        return float(candidates[np.argmin(np.abs([_wrap(c - natural) for c in candidates]))])


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


class PickPlaceExpert(WaypointExpert):
    @staticmethod
    def grasp_heading(cube_yaw: float) -> float:
        """The jaw heading that grasps the cube: its own yaw (drawn within ±45°), one smooth function of it. Not
        the heading of the four nearest the natural one (`grasp_yaw`): that jumps by 90° wherever the cube sits
        45° off the natural heading, and policies imitated the jump as no turn at all (notes/results-history.md)."""
        return float(cube_yaw)

    def plan(self) -> list[Waypoint]:
        ex = self.env.episode.extras
        cube = np.array([*ex["cube_xy"], CUBE_HALF])
        target = np.array([*ex["target_xy"], 0.0])
        yaw = self.grasp_heading(ex["cube_yaw"])
        grasp = self.open_jaw_target(cube, yaw)
        place_yaw = self.natural_yaw(target)
        release_z = 0.06 if ex["use_bowl"] else 0.028
        return [
            Waypoint(grasp + [0, 0, HOVER_Z - CUBE_HALF], yaw, GRIP_OPEN, 30),
            Waypoint(grasp + [0, 0, 0.002], yaw, GRIP_OPEN, 18),
            Waypoint(grasp + [0, 0, 0.002], yaw, GRIP_CLOSED, 12),
            Waypoint(cube + [0, 0, HOVER_Z + 0.01], yaw, GRIP_CLOSED, 20),
            Waypoint(target + [0, 0, HOVER_Z + 0.01], place_yaw, GRIP_CLOSED, 35),
            Waypoint(target + [0, 0, release_z], place_yaw, GRIP_CLOSED, 15),
            Waypoint(target + [0, 0, release_z], place_yaw, GRIP_OPEN, 10),
            Waypoint(target + [0, 0, HOVER_Z + 0.02], place_yaw, GRIP_OPEN, 15),
        ]


class CueRecallExpert(WaypointExpert):
    def plan(self) -> list[Waypoint]:
        ex = self.env.episode.extras
        spot = np.array([*ex["spots"][ex["cue_index"]], 0.0])
        yaw = self.natural_yaw(spot)
        return [
            Waypoint(spot + [0, 0, HOVER_Z], yaw, GRIP_CLOSED, 30),
            Waypoint(spot + [0, 0, 0.018], yaw, GRIP_CLOSED, 18),
            Waypoint(spot + [0, 0, 0.018], yaw, GRIP_CLOSED, 10),
        ]


class ConveyorExpert(WaypointExpert):
    APPROACH = 40
    DESCEND = 14
    CLOSE = 10

    def plan(self) -> list[Waypoint]:
        ex = self.env.episode.extras
        start, vel = ex["cube_start"], ex["velocity"]
        dt = 1.0 / self.env.metadata["render_fps"]
        t0 = self.env.step_count

        def cube_at(step: int) -> np.ndarray:
            return start + vel * (step * dt)

        meet = t0 + self.APPROACH
        yaw = self.grasp_yaw(cube_at(meet), 0.0)
        grasp_z = BELT_TOP + CUBE_HALF + 0.002
        bowl = np.array([*ex["bowl_xy"], 0.0])
        place_yaw = self.natural_yaw(bowl)
        def jaws_at(step: int) -> np.ndarray:
            return self.open_jaw_target(cube_at(step), yaw)

        return [
            Waypoint(jaws_at(meet + self.DESCEND) + [0, 0, HOVER_Z - grasp_z + BELT_TOP], yaw, GRIP_OPEN, self.APPROACH),
            Waypoint(lambda s: _at_z(jaws_at(s + 3), grasp_z), yaw, GRIP_OPEN, self.DESCEND),
            Waypoint(lambda s: _at_z(jaws_at(s), grasp_z), yaw, GRIP_CLOSED, self.CLOSE),
            Waypoint(lambda s: _at_z(cube_at(meet + self.DESCEND + self.CLOSE), HOVER_Z + 0.02), yaw, GRIP_CLOSED, 18),
            Waypoint(bowl + [0, 0, HOVER_Z + 0.02], place_yaw, GRIP_CLOSED, 30),
            Waypoint(bowl + [0, 0, 0.06], place_yaw, GRIP_CLOSED, 12),
            Waypoint(bowl + [0, 0, 0.06], place_yaw, GRIP_OPEN, 10),
            Waypoint(bowl + [0, 0, HOVER_Z + 0.03], place_yaw, GRIP_OPEN, 15),
        ]


def _at_z(p: np.ndarray, z: float) -> np.ndarray:
    return np.array([p[0], p[1], z])


EXPERTS: dict[str, type[WaypointExpert]] = {
    "PickPlace": PickPlaceExpert, "CueRecall": CueRecallExpert, "Conveyor": ConveyorExpert,
}


def make_expert(env) -> WaypointExpert:
    """The scripted expert for an env (a TwinEnv or a wrapper around one)."""
    twin = env.unwrapped
    return EXPERTS[twin.task_name](twin)


def run_expert_episode(env, seed: int, options: dict | None = None, on_step=None) -> bool:
    """Roll out one expert episode; `on_step(obs, action, info)` sees every recorded frame. Returns success."""
    obs, info = env.reset(seed=seed, options=options)
    expert = make_expert(env)
    while True:
        action = expert.act()
        if on_step is not None:
            on_step(obs, action, info)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return bool(info["is_success"])
