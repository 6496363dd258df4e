"""smolmem's LeRobot plugin types: `--env.type=smolmem`, `--robot.type=so101_twin|so100_twin`,
`--robot.type=smolmem_so101_follower|smolmem_so100_follower` (LeRobot's SO follower with safety),
`--teleop.type=smolmem_expert` and `--policy.type=smolmem`.

The `lerobot_env_smolmem` distribution imports this module, which is how LeRobot's CLIs find these
types without extra flags. LeRobot builds plugin devices by looking for the config's class name minus
"Config" in this package, so the device classes are exported here.
"""

import smolmem.policy  # noqa: F401  (registers --policy.type=smolmem)
from smolmem.lerobot_plugins.env_config import SmolMemEnvConfig
from smolmem.lerobot_plugins.expert_teleop import SmolMemExpert, SmolMemExpertConfig
from smolmem.lerobot_plugins.safe_follower import SmolMemSOFollower, SmolMemSOFollowerConfig
from smolmem.lerobot_plugins.twin_robot import SO100Twin, SO100TwinConfig, SO101Twin, SO101TwinConfig

__all__ = [
    "SO100Twin",
    "SO100TwinConfig",
    "SO101Twin",
    "SO101TwinConfig",
    "SmolMemEnvConfig",
    "SmolMemExpert",
    "SmolMemExpertConfig",
    "SmolMemSOFollower",
    "SmolMemSOFollowerConfig",
]
