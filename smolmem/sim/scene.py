"""Builds a twin's MuJoCo scene: table, lights, the `top` camera, the arm and the task's objects.

Everything a task or the domain randomiser may change at reset is created here once, so an episode
reset only edits model fields (colours, light, camera pose, mocap positions) and never recompiles.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from smolmem.schema import MOTOR_NAMES
from smolmem.sim.arms import ArmSpec

ARM_PREFIX = "arm/"
TABLE_TOP_Z = 0.0
SIM_FPS = 30
SUBSTEPS = 16  # 30 fps control on a 1/480 s physics step

# Arm base sits at the origin, reaching along +x. The SO-100 MJCF reaches along -y, so it is yawed.
_ARM_MOUNT_QUAT = {"so101": [1.0, 0.0, 0.0, 0.0], "so100": [0.7071068, 0.0, 0.0, 0.7071068]}

TOP_CAMERA_POS = np.array([0.40, 0.0, 0.55])
TOP_CAMERA_TARGET = np.array([0.10, 0.0, 0.0])


def look_at_xyaxes(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Camera `xyaxes` (image right, image up) for a camera at `eye` looking at `target`."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    fwd = target - eye
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right = right / np.linalg.norm(right)
    cam_up = np.cross(right, fwd)
    return np.concatenate([right, cam_up])


@dataclass
class SceneHandles:
    """Ids into the compiled model that the env, task and randomiser use."""

    model: mujoco.MjModel
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    tcp_site: int
    cameras: dict[str, int]
    table_geom: int
    table_mat: int
    light: int


def new_scene_spec(arm: ArmSpec, image_size: int) -> mujoco.MjSpec:
    """A scene with the table, light, top camera and the arm; tasks add their objects to it."""
    spec = mujoco.MjSpec()
    spec.modelname = f"smolmem_{arm.name}"
    spec.option.timestep = 1.0 / (SIM_FPS * SUBSTEPS)
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = max(640, image_size)
    spec.visual.global_.offheight = max(480, image_size)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.3, 0.3, 0.3]

    spec.add_texture(
        name="table_checker", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=64, height=64, rgb1=[0.72, 0.66, 0.58], rgb2=[0.66, 0.6, 0.52],
    )
    spec.add_texture(
        name="table_flat", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        width=16, height=16, rgb1=[0.7, 0.7, 0.7], rgb2=[0.7, 0.7, 0.7],
    )
    table_mat = spec.add_material(name="table", texrepeat=[6, 6])
    table_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "table_checker"

    world = spec.worldbody
    world.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.8, 0.8, 0.01], pos=[0.2, 0.0, TABLE_TOP_Z - 0.01],
        material="table", friction=[1.0, 0.01, 0.001],
    )
    world.add_light(
        name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0.2, 0.0, 1.0], dir=[0.0, 0.0, -1.0],
        diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1], castshadow=False,
    )
    _add_top_camera(world)

    arm_spec = mujoco.MjSpec.from_file(str(arm.mjcf_path))
    mount = world.add_frame(pos=[0.0, 0.0, TABLE_TOP_Z], quat=_ARM_MOUNT_QUAT[arm.name])
    spec.attach(arm_spec, prefix=ARM_PREFIX, frame=mount)
    return spec


def _add_top_camera(world: mujoco.MjsBody) -> None:
    cam = world.add_camera(name="top", pos=TOP_CAMERA_POS.tolist(), fovy=50.0)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = look_at_xyaxes(TOP_CAMERA_POS, TOP_CAMERA_TARGET).tolist()


def compile_scene(spec: mujoco.MjSpec) -> SceneHandles:
    """Compile the spec and collect the ids the rest of the twin needs."""
    model = spec.compile()
    joints = [model.joint(ARM_PREFIX + n) for n in MOTOR_NAMES]
    return SceneHandles(
        model=model,
        arm_qpos=np.array([j.qposadr[0] for j in joints]),
        arm_dof=np.array([j.dofadr[0] for j in joints]),
        tcp_site=model.site(ARM_PREFIX + "tcp").id,
        cameras={"top": model.camera("top").id, "wrist": model.camera(ARM_PREFIX + "wrist").id},
        table_geom=model.geom("table").id,
        table_mat=model.material("table").id,
        light=model.light("sun").id,
    )
