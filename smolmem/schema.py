"""The names every layer shares, at the bottom of the dependency graph: it imports nothing of smolmem's.

- **The twins' environment state**: the values a task's layout is told by, in `ENVIRONMENT_STATE_NAMES`
  order, with a named index for each; and the kinds a dataset records them in (`layout`: the first frame's,
  held; `live`: every frame's; `kinematic`: derived from a recording by the arm's own kinematics). A kind's
  feature names (`layout.object.x`, …) say which one a dataset holds.
- **The arm's motors** and the LeRobot feature name of each (`<motor>.pos`).
- **The twins' Gymnasium ids** (`smolmem/SO101PickPlace-v0`) and the parts they are made of.

The simulator, the perception, the policy and the CLIs import these names instead of each other.
"""

from __future__ import annotations

ENVIRONMENT_STATE_NAMES: list[str] = ["object.x", "object.y", "object.z", "object.yaw", "goal.x", "goal.y"]
OBJECT_X, OBJECT_Y, OBJECT_Z, OBJECT_YAW, GOAL_X, GOAL_Y = range(len(ENVIRONMENT_STATE_NAMES))
OBJECT_POSITION = slice(OBJECT_X, OBJECT_Z + 1)
OBJECT_XY = slice(OBJECT_X, OBJECT_Y + 1)
GOAL_XY = slice(GOAL_X, GOAL_Y + 1)
# the values a perception's error (or a twin's state noise) moves on the table
PLANAR: list[int] = [OBJECT_X, OBJECT_Y, GOAL_X, GOAL_Y]

LAYOUT, LIVE, KINEMATIC = "layout", "live", "kinematic"
ENVIRONMENT_STATE_KINDS = (LAYOUT, LIVE)  # what a twin records; KINEMATIC labels come from a recording
OFF = "off"  # an evaluation that withholds the state from a checkpoint trained on it (refused, with the fix)


def environment_state_names(kind: str) -> list[str]:
    """The feature names a dataset records for a kind; they also tell a dataset's kind."""
    return [f"{kind}.{n}" for n in ENVIRONMENT_STATE_NAMES]


def environment_state_kind(names: list[str] | None, kinds: tuple[str, ...] = ENVIRONMENT_STATE_KINDS) -> str | None:
    """The kind (of `kinds`) a dataset's observation.environment_state names say (None if they say none)."""
    return next((k for k in kinds if list(names or []) == environment_state_names(k)), None)


def environment_state_index(name: str) -> int:
    """The index of a named value ("object.yaw") in the environment state; ValueError names the choices."""
    if name not in ENVIRONMENT_STATE_NAMES:
        raise ValueError(f"unknown environment-state value {name!r}: the twins' environment state holds "
                         f"{ENVIRONMENT_STATE_NAMES}")
    return ENVIRONMENT_STATE_NAMES.index(name)


MOTOR_NAMES: tuple[str, ...] = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
BODY_JOINTS = MOTOR_NAMES[:5]
GRIPPER = "gripper"
POSITION_SUFFIX = ".pos"


def motor_feature(motor: str) -> str:
    """LeRobot's feature name of a motor's position: "gripper" -> "gripper.pos"."""
    return f"{motor}{POSITION_SUFFIX}"


def motor_of(feature: str) -> str:
    """The motor a position feature names: "gripper.pos" -> "gripper" (a bare name is returned as it is)."""
    return str(feature).removesuffix(POSITION_SUFFIX)


MOTOR_FEATURES: list[str] = [motor_feature(m) for m in MOTOR_NAMES]

GYM_NAMESPACE = "smolmem"
PERCEIVED_TWIN_ID = f"{GYM_NAMESPACE}/Perceived-v0"  # a twin told what a perception sees (perception/twin.py)
ROBOTS = ("SO101", "SO100")


def task_id(robot: str, task: str) -> str:
    """The twin's task id as `--env.task` takes it: task_id("so101", "PickPlace") -> "SO101PickPlace-v0"."""
    return f"{robot.upper()}{task}-v0"


def env_id(robot: str, task: str) -> str:
    """The registered Gymnasium id: env_id("so101", "CueRecall") -> "smolmem/SO101CueRecall-v0"."""
    return f"{GYM_NAMESPACE}/{task_id(robot, task)}"


def parse_task_id(name: str) -> tuple[str, str]:
    """(robot, task) of "smolmem/SO101PickPlace-v0" or "SO101PickPlace-v0"; robot "" when none is named."""
    bare = name.removeprefix(f"{GYM_NAMESPACE}/").removesuffix("-v0")
    robot = next((r for r in ROBOTS if bare.startswith(r)), "")
    return robot, bare[len(robot):]
