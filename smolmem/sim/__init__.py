"""MuJoCo twins of the SO-100 and SO-101 arms: scenes, tasks, scripted experts, registered Gymnasium envs.

Importing this package registers `smolmem/SO101PickPlace-v0`, `smolmem/SO101CueRecall-v0`,
`smolmem/SO101Conveyor-v0` and their `SO100...` counterparts with Gymnasium.
"""

from __future__ import annotations

import gymnasium as gym

from smolmem.schema import ROBOTS, env_id
from smolmem.sim.tasks import TASKS

__all__ = ["env_id"]


def _register() -> None:
    for robot in ROBOTS:
        for task in TASKS:
            if env_id(robot, task) in gym.registry:
                continue
            gym.register(
                id=env_id(robot, task),
                entry_point="smolmem.sim.env:TwinEnv",
                kwargs={"task": task, "robot": robot.lower()},
                max_episode_steps=None,
            )


_register()
