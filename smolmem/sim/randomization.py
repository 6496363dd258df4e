"""Seeded domain randomisation of a twin's appearance: lighting, table colour and texture, camera pose.

Task layouts (object placement, colours named in the instruction) are drawn by each task; this module
covers the nuisance factors a policy must ignore. With `enabled=False` every episode looks nominal.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from smolmem.sim.scene import TOP_CAMERA_POS, TOP_CAMERA_TARGET, SceneHandles, look_at_xyaxes


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the appearance randomisation; `enabled=False` switches all of it off."""

    enabled: bool = True
    light_intensity: tuple[float, float] = (0.35, 0.85)
    light_tilt: float = 0.5  # max horizontal component of the light direction
    table_tint: float = 0.12  # max per-channel shift of the table colour
    camera_pos_jitter: float = 0.015  # metres
    camera_target_jitter: float = 0.02  # metres


class AppearanceRandomizer:
    """Applies one draw of the appearance randomisation to a compiled model, restoring nominal values first."""

    def __init__(self, handles: SceneHandles, config: RandomizationConfig):
        self.h = handles
        self.config = config
        m = handles.model
        self._textures = [m.texture("table_checker").id, m.texture("table_flat").id]
        self._nominal_light = (m.light_dir[handles.light].copy(), m.light_diffuse[handles.light].copy())
        self._nominal_mat_rgba = m.mat_rgba[handles.table_mat].copy()
        self._top_cam = handles.cameras["top"]

    def apply(self, rng: np.random.Generator) -> None:
        m, c = self.h.model, self.config
        light_dir, light_diffuse = self._nominal_light
        m.light_dir[self.h.light] = light_dir
        m.light_diffuse[self.h.light] = light_diffuse
        m.mat_rgba[self.h.table_mat] = self._nominal_mat_rgba
        m.mat_texid[self.h.table_mat, mujoco.mjtTextureRole.mjTEXROLE_RGB] = self._textures[0]
        eye, target = TOP_CAMERA_POS.copy(), TOP_CAMERA_TARGET.copy()
        if c.enabled:
            tilt = rng.uniform(-c.light_tilt, c.light_tilt, size=2)
            direction = np.array([tilt[0], tilt[1], -1.0])
            m.light_dir[self.h.light] = direction / np.linalg.norm(direction)
            m.light_diffuse[self.h.light] = rng.uniform(*c.light_intensity)
            rgba = self._nominal_mat_rgba.copy()
            rgba[:3] = np.clip(rgba[:3] + rng.uniform(-c.table_tint, c.table_tint, size=3), 0.0, 1.0)
            m.mat_rgba[self.h.table_mat] = rgba
            tex = self._textures[int(rng.integers(len(self._textures)))]
            m.mat_texid[self.h.table_mat, mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex
            eye = eye + rng.uniform(-c.camera_pos_jitter, c.camera_pos_jitter, size=3)
            target = target + rng.uniform(-c.camera_target_jitter, c.camera_target_jitter, size=3)
        set_camera_pose(m, self._top_cam, eye, target)


def set_camera_pose(model: mujoco.MjModel, cam_id: int, eye: np.ndarray, target: np.ndarray) -> None:
    """Place a world-fixed camera at `eye` looking at `target` by editing the compiled model."""
    xy = look_at_xyaxes(eye, target)
    x, y = xy[:3], xy[3:]
    mat = np.stack([x, y, np.cross(x, y)], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    model.cam_pos[cam_id] = eye
    model.cam_quat[cam_id] = quat
