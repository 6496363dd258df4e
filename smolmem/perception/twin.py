"""A twin whose told layout is what a trained perception sees in the first frame, not what the simulator knows.

`PerceivedLayoutEnv` wraps a twin made with `environment_state="layout"` from outside (the simulator never
loads a perception): at each reset it runs the perception on that frame's own camera images and instruction,
and every observation of the episode carries that prediction as its `environment_state`, held as the sim's
layout is. A policy trained told the layout then runs on pixels alone (`smolmem eval --perception`).

Importing this module registers `PERCEIVED_TWIN_ID` (`perceived_twin`), so that LeRobot's own vector-env
construction builds the wrapped twin from a gym id and kwargs like any other (`--env.layout_perception`).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import smolmem.sim  # noqa: F401  (registers the twins a perceived twin wraps)
from smolmem.errors import SmolMemError
from smolmem.perception.model import LayoutPerception
from smolmem.schema import LAYOUT, PERCEIVED_TWIN_ID


class PerceivedLayoutEnv(gym.Wrapper):
    """A twin (or anything with the same observations) whose `environment_state` is a perception's prediction."""

    def __init__(self, env: gym.Env, perception: LayoutPerception | str | Path):
        super().__init__(env)
        self.perception = perception if isinstance(perception, LayoutPerception) else LayoutPerception.load(perception)
        spaces = env.observation_space
        if "environment_state" not in spaces.spaces:
            raise SmolMemError("a layout perception predicts the first frame's layout: it needs a twin made with "
                               "environment_state='layout'")
        if getattr(env.unwrapped, "environment_state", LAYOUT) != LAYOUT:
            raise SmolMemError("a layout perception predicts the first frame's layout: it needs "
                               f"environment_state='layout' (got {env.unwrapped.environment_state!r})")
        if getattr(env.unwrapped, "environment_state_noise", 0.0):
            raise SmolMemError("a state noise stands in for a perception's error: give the twin a perception or a "
                               "noise, not both")
        cfg = self.perception.config
        pixels = spaces["pixels"].spaces
        unseen = [c for c in cfg.cameras if c not in pixels]
        size = next(iter(pixels.values())).shape[0]
        if unseen or cfg.image_size != size:
            raise SmolMemError(f"the layout perception reads {cfg.cameras} at {cfg.image_size} px; this twin renders "
                               f"{list(pixels)} at {size} px")
        self._layout: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        cameras = {c: obs["pixels"][c] for c in self.perception.config.cameras}
        self._layout = self.perception.predict(cameras, self.env.unwrapped.instruction).astype(np.float32)
        return self._held(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._held(obs), reward, terminated, truncated, info

    def _held(self, obs: dict) -> dict:
        return {**obs, "environment_state": self._layout.copy()}


def perceived_twin(twin: str, perception: str, twin_kwargs: dict | None = None) -> PerceivedLayoutEnv:
    """`gym.make(PERCEIVED_TWIN_ID, twin="smolmem/SO101PickPlace-v0", perception=FOLDER, twin_kwargs={...})`."""
    return PerceivedLayoutEnv(gym.make(twin, **(twin_kwargs or {})), perception)


if PERCEIVED_TWIN_ID not in gym.registry:
    gym.register(id=PERCEIVED_TWIN_ID, entry_point="smolmem.perception.twin:perceived_twin", max_episode_steps=None)
