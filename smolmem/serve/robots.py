"""The robot a control loop drives, from LeRobot-style `--robot.type=... --robot.<field>=...` arguments.

Any robot LeRobot knows (`so101_follower`, `so100_follower`, ...) and smolmem's (`so101_twin`, `so100_twin`,
`smolmem_so101_follower`, ...). A bare name (`so101_twin`) is the same as `--robot.type=so101_twin`.
"""

from __future__ import annotations

from dataclasses import make_dataclass

from smolmem.errors import SmolMemError


def robot_config(robot: str | None, extra: list[str]):
    import draccus
    import lerobot.robots.so_follower  # noqa: F401  (registers LeRobot's SO arms)
    from lerobot.robots.config import RobotConfig

    import smolmem.lerobot_plugins  # noqa: F401  (registers the twins and the safe followers)

    args_class = make_dataclass("RobotArgs", [("robot", RobotConfig)])  # a real type: draccus reads the hints

    args = [a for a in extra if a.startswith("--robot.")]
    unknown = [a for a in extra if not a.startswith("--robot.")]
    if unknown:
        raise SmolMemError(f"unrecognised arguments {unknown}")
    if robot and not any(a.startswith("--robot.type=") for a in args):
        args.insert(0, f"--robot.type={robot}")
    if not any(a.startswith("--robot.type=") for a in args):
        raise SmolMemError("name the robot: --robot so101_twin (no arm needed) or --robot.type=so101_follower "
                           "--robot.port=/dev/ttyACM0 --robot.id=my_arm")
    try:
        return draccus.parse(args_class, args=args).robot
    except SystemExit as exc:  # draccus prints its own usage line first
        raise SmolMemError(f"cannot build the robot from {args}: see the message above for the field "
                           "that is wrong") from exc


def make_robot(config):
    from lerobot.robots.utils import make_robot_from_config

    try:
        return make_robot_from_config(config)
    except ValueError as exc:
        raise SmolMemError(f"cannot make robot {getattr(config, 'type', config)!r}: {exc}") from exc


def is_twin(robot) -> bool:
    return hasattr(robot, "outcomes") and hasattr(robot, "episode_index")
