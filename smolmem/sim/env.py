"""The twin as a Gymnasium env: LeRobot's joint names and units, `top`/`wrist` cameras, seeded resets.

Observation: {"pixels": {camera: uint8 HxWx3}, "agent_pos": float32[6]} in LeRobot units (degrees,
gripper 0-100), and with `environment_state="layout"` or `"live"` the task's privileged "environment_state"
(float32[6], see `ENVIRONMENT_STATE_NAMES`: labels for perception, or an upper bound for a policy); action:
float32[6] joint targets in the same units, as a real so10x_follower takes. `environment_state_noise=σ` (metres) offsets its
object and goal (x, y) by a Gaussian draw per episode, as a perception error would (a constant bias, not jitter).
A trained perception's view of the layout wraps the twin from outside (`smolmem.perception.twin`).
"""

from __future__ import annotations

import ctypes

import gymnasium as gym
import mujoco
import numpy as np

from smolmem.errors import SmolMemError
from smolmem.schema import ENVIRONMENT_STATE_KINDS, ENVIRONMENT_STATE_NAMES, LAYOUT, MOTOR_NAMES, PLANAR
from smolmem.sim.arms import get_arm
from smolmem.sim.randomization import AppearanceRandomizer, RandomizationConfig
from smolmem.sim.scene import SIM_FPS, SUBSTEPS, compile_scene, new_scene_spec
from smolmem.sim.tasks import TASKS, Task

CAMERAS = ("top", "wrist")
IMAGE_SIZES = (64, 96, 128, 160, 192, 224, 256)


class TwinEnv(gym.Env):
    """An SO-101 or SO-100 twin running one task."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": SIM_FPS}

    def __init__(self, task: str = "PickPlace", robot: str = "so101", image_size: int = 128,
                 cameras: tuple[str, ...] | list[str] = CAMERAS, domain_randomization: bool = True,
                 render_mode: str = "rgb_array", max_episode_steps: int | None = None,
                 environment_state: str | None = None, environment_state_noise: float = 0.0,
                 language_probe: str | None = None, **task_kwargs):
        if task not in TASKS:
            raise SmolMemError(f"unknown task '{task}': choose one of {', '.join(TASKS)}")
        if image_size not in IMAGE_SIZES:
            raise SmolMemError(f"image_size {image_size} is not supported: choose one of {IMAGE_SIZES}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown or not cameras:
            raise SmolMemError(f"camera(s) {unknown or cameras} do not exist on the twin: choose from {CAMERAS}")
        self.arm = get_arm(robot)
        self.task_spec: Task = TASKS[task](**task_kwargs)
        self.task_name = task
        if language_probe is not None and language_probe not in self.task_spec.language_probes:
            raise SmolMemError(f"task {task} has no language probe {language_probe!r}"
                               + (f": choose one of {self.task_spec.language_probes}" if self.task_spec.language_probes
                                  else " (it has none)"))
        self.language_probe = language_probe
        self.image_size = image_size
        self.camera_names = tuple(cameras)
        self.render_mode = render_mode
        if environment_state not in (None, *ENVIRONMENT_STATE_KINDS):
            raise SmolMemError(f"environment_state must be one of {ENVIRONMENT_STATE_KINDS} (or None), "
                               f"got {environment_state!r}")
        if environment_state_noise < 0 or (environment_state_noise and not environment_state):
            raise SmolMemError("environment_state_noise is a standard deviation in metres (>= 0) of the "
                               "environment state: it needs environment_state='layout' or 'live'")
        self.environment_state = environment_state
        self.environment_state_noise = environment_state_noise
        self._state_offset = np.zeros(len(ENVIRONMENT_STATE_NAMES), dtype=np.float32)
        self._layout: np.ndarray | None = None

        spec = new_scene_spec(self.arm, image_size)
        self.task_spec.build(spec)
        self.handles = compile_scene(spec)
        self.model = self.handles.model
        self.data = mujoco.MjData(self.model)
        self.task_spec.bind(self.model)
        self.randomizer = AppearanceRandomizer(self.handles, RandomizationConfig(enabled=domain_randomization))
        self.max_episode_steps = max_episode_steps or self.task_spec.max_steps
        self._max_episode_steps = self.max_episode_steps  # read by lerobot-eval through env.call
        self._renderer: mujoco.Renderer | None = None

        low, high = self.arm.action_bounds()
        self.action_space = gym.spaces.Box(low=low, high=high, dtype=np.float32)
        img = gym.spaces.Box(0, 255, shape=(image_size, image_size, 3), dtype=np.uint8)
        spaces = {
            "pixels": gym.spaces.Dict(dict.fromkeys(self.camera_names, img)),
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, shape=(len(MOTOR_NAMES),), dtype=np.float32),
        }
        if environment_state:
            spaces["environment_state"] = gym.spaces.Box(-np.inf, np.inf, shape=(len(ENVIRONMENT_STATE_NAMES),),
                                                         dtype=np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.rest_q = self.arm.from_lerobot(np.array(self.arm.rest_pose_deg))
        self.step_count = 0
        self.episode = None
        self.instruction = ""
        self.last_outcome: str | None = None  # how the last finished episode ended (Task.outcome)

    # LeRobot's eval reads the language instruction through env.call("task_description") or "task".
    @property
    def task_description(self) -> str:
        return self.instruction

    @property
    def task(self) -> str:
        return self.instruction

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(2**31 - 1))
        # a fourth stream leaves the first three (and so every layout) as they were
        layout_seq, appearance_seq, cue_seq, noise_seq = np.random.SeedSequence(episode_seed).spawn(4)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.handles.arm_qpos] = self.rest_q
        self.data.ctrl[:] = self.rest_q
        self.randomizer.apply(np.random.default_rng(appearance_seq))
        self.episode = self.task_spec.reset(self.model, self.data, np.random.default_rng(layout_seq),
                                       np.random.default_rng(cue_seq),
                                       {**(options or {}), **({"language_probe": self.language_probe}
                                                              if self.language_probe else {})})
        self.instruction = self.episode.instruction
        self.step_count = 0
        if self.environment_state_noise:
            xy = np.random.default_rng(noise_seq).normal(0.0, self.environment_state_noise, 4)
            self._state_offset[PLANAR] = xy
        mujoco.mj_forward(self.model, self.data)
        if self.environment_state == LAYOUT:
            self._layout = self.task_spec.environment_state(self.model, self.data)
        return self._observation(), self._info(False)

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (len(MOTOR_NAMES),):
            raise SmolMemError(f"action must have {len(MOTOR_NAMES)} values {MOTOR_NAMES}, got shape {action.shape}")
        if self.task_spec.hold_pose(self.step_count):
            ctrl = self.rest_q
        else:
            ctrl = self.arm.from_lerobot(np.clip(action, self.action_space.low, self.action_space.high))
        self.data.ctrl[:] = ctrl
        self.task_spec.before_step(self.model, self.data, self.step_count)
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        self.step_count += 1
        self.task_spec.before_step(self.model, self.data, self.step_count)
        tcp = self.tcp_position()
        success, failed = self.task_spec.evaluate(self.model, self.data, tcp)
        self.task_spec.track(self.data, float(self.joint_positions()[-1]))
        terminated = success or failed
        truncated = self.step_count >= self.max_episode_steps
        info = self._info(success)
        if terminated or truncated:
            # kept past the reset a vector env does at once, for whoever reads it after the rollout
            self.last_outcome = info["outcome"] = self.task_spec.outcome(success, failed)
        return self._observation(), float(success), terminated, truncated, info

    def joint_positions(self) -> np.ndarray:
        """Present joint positions in LeRobot units."""
        return self.arm.to_lerobot(self.data.qpos[self.handles.arm_qpos])

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self.handles.tcp_site].copy()

    def render_camera(self, camera: str) -> np.ndarray:
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
            except mujoco.FatalError as err:
                raise SmolMemError(
                    "MuJoCo could not open an OpenGL context: on a machine without a display set MUJOCO_GL=egl "
                    "(or osmesa) in the environment, or import smolmem before mujoco (it picks its backend at import)"
                ) from err
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                         mujoco.mjtRndFlag.mjRND_SKYBOX):
                self._renderer.scene.flags[flag] = False
        self._renderer.update_scene(self.data, camera=self.handles.cameras[camera])
        try:
            return self._renderer.render().copy()
        except ctypes.ArgumentError as err:  # a Ctrl-C landing inside an EGL call comes wrapped by ctypes
            if "KeyboardInterrupt" in str(err):
                raise KeyboardInterrupt from err
            raise

    def render(self):
        return self.render_camera(self.camera_names[0])

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _observation(self) -> dict:
        obs = {
            "pixels": {c: self.render_camera(c) for c in self.camera_names},
            "agent_pos": self.joint_positions(),
        }
        if self.environment_state:
            state = (self._layout if self.environment_state == LAYOUT
                     else self.task_spec.environment_state(self.model, self.data))
            obs["environment_state"] = state + self._state_offset
        return obs

    def _info(self, success: bool) -> dict:
        return {"is_success": bool(success), "task": self.instruction, "step": self.step_count}
