"""`smolmem info`: versions and what is registered (envs, LeRobot plugin types)."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="show versions and the registered twins")
    p.set_defaults(func=cmd_info)


def cmd_info(args) -> int:
    import gymnasium as gym
    import lerobot
    import mujoco

    import smolmem
    import smolmem.sim  # noqa: F401  (registers the envs)

    print(f"smolmem {smolmem.__version__}  lerobot {lerobot.__version__}  mujoco {mujoco.__version__}")
    print("gymnasium envs:")
    for env in sorted(k for k in gym.registry if k.startswith("smolmem/")):
        print(f"  {env}")
    print("LeRobot types: --env.type=smolmem  --robot.type=so101_twin|so100_twin  --teleop.type=smolmem_expert")
    return 0
