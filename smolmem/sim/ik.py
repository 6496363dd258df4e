"""Damped-least-squares inverse kinematics for the arm's five body joints (used by the scripted experts)."""

from __future__ import annotations

import mujoco
import numpy as np


def top_down_frame(yaw: float) -> np.ndarray:
    """Rotation whose z axis points down and whose x axis (the jaw's closing direction) has heading `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    x = np.array([c, s, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


class ArmIK:
    """Solves joint targets that put the TCP site at a position and orientation, on a scratch MjData."""

    def __init__(self, model: mujoco.MjModel, site_id: int, qpos_idx: np.ndarray, dof_idx: np.ndarray,
                 damping: float = 0.02, rot_weight: float = 0.3):
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = site_id
        self.qpos_idx = qpos_idx[:5]
        self.dof_idx = dof_idx[:5]
        self.damping = damping
        self.rot_weight = rot_weight
        self.max_step = 0.2
        self.lo = model.jnt_range[[model.dof_jntid[d] for d in self.dof_idx], 0]
        self.hi = model.jnt_range[[model.dof_jntid[d] for d in self.dof_idx], 1]
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def solve(self, q_init: np.ndarray, pos: np.ndarray, rot: np.ndarray, iters: int = 40,
              tol: float = 1e-4) -> np.ndarray:
        """Return the five body-joint angles (rad) that best reach (pos, rot), starting at q_init."""
        m, d = self.model, self.data
        q = np.clip(np.array(q_init[:5], dtype=np.float64), self.lo, self.hi)
        target_quat = np.zeros(4)
        mujoco.mju_mat2Quat(target_quat, rot.reshape(-1))
        site_quat = np.zeros(4)
        err_rot = np.zeros(3)
        for _ in range(iters):
            d.qpos[self.qpos_idx] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err_pos = pos - d.site_xpos[self.site_id]
            mujoco.mju_mat2Quat(site_quat, d.site_xmat[self.site_id])
            mujoco.mju_subQuat(err_rot, target_quat, site_quat)  # in the site's frame
            err_rot_world = d.site_xmat[self.site_id].reshape(3, 3) @ err_rot
            err = np.concatenate([err_pos, self.rot_weight * err_rot_world])
            if np.linalg.norm(err) < tol:
                break
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site_id)
            jac = np.vstack([self._jacp[:, self.dof_idx], self.rot_weight * self._jacr[:, self.dof_idx]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self.damping**2 * np.eye(6), err)
            step = np.abs(dq).max()
            if step > self.max_step:
                dq *= self.max_step / step
            q = np.clip(q + dq, self.lo, self.hi)
        return q

    def tcp_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of the TCP for body-joint angles q."""
        self.data.qpos[self.qpos_idx] = q[:5]
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(3, 3).copy()
