"""LeRobot plugin entry: importing this registers smolmem's twin env, robots and teleoperator."""

import smolmem.lerobot_plugins  # noqa: F401
