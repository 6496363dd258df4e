"""`smolmem info`: versions, this CPU and the numeric path chosen on it, and what is registered (envs, LeRobot
plugin types)."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="show versions and the registered types; `info policy` prints a policy's size")
    p.set_defaults(func=cmd_info)
    s = p.add_subparsers(dest="info_command", metavar="SUBCOMMAND")
    pol = s.add_parser("policy", help="parameter and FLOP table of a SmolMem policy, per part",
                       description="Build a SmolMem policy and print its parameters and GFLOP for one fresh "
                                   "50-action chunk (10 Euler steps, a full memory bank), per part.")
    pol.add_argument("--backbone", default="nano", help="smolvlm2, nano or tiny (default nano)")
    pol.add_argument("--cameras", type=int, default=2, help="number of cameras (default 2)")
    pol.add_argument("--image-size", type=int, default=None, help="default 512 for smolvlm2, 256 otherwise")
    pol.add_argument("--vlm-model", default=None,
                     help="smolvlm2: Hub id or local folder; its config is enough (weights are not loaded)")
    pol.add_argument("--no-memory", action="store_true", help="memory off")
    pol.add_argument("--no-world-model", action="store_true", help="world model off")
    pol.set_defaults(func=cmd_info_policy)


def cmd_info_policy(args) -> int:
    from smolmem.policy.modeling_smolmem import SmolMemPolicy
    from smolmem.policy.report import format_tables, policy_config, tables

    kw = {"use_memory": not args.no_memory, "use_world_model": not args.no_world_model}
    if args.backbone == "smolvlm2":
        kw["load_vlm_weights"] = False
        if args.vlm_model:
            kw["vlm_model_name"] = args.vlm_model
    policy = SmolMemPolicy(policy_config(args.backbone, cameras=args.cameras, image_size=args.image_size, **kw))
    print(f"SmolMem, backbone={args.backbone}, {args.cameras} camera(s) at {policy.config.image_size} px, "
          f"chunk {policy.config.chunk_size}, {policy.config.num_steps} Euler steps")
    print(format_tables(tables(policy)))
    return 0


def cmd_info(args) -> int:
    import gymnasium as gym
    import lerobot
    import mujoco
    import torch

    import smolmem
    import smolmem.sim  # noqa: F401  (registers the envs)
    from smolmem.numerics import choose_path

    print(f"smolmem {smolmem.__version__}  lerobot {lerobot.__version__}  mujoco {mujoco.__version__}  "
          f"torch {torch.__version__}")
    path = choose_path()
    print(f"CPU: {path.cpu.name}, {path.cpu.cores} cores, {path.cpu.arch}; instruction sets: "
          f"{' '.join(path.cpu.flags) or 'none of note'}; PyTorch runs at {path.cpu.isa}")
    print(f"numeric path: {path.dtype} ({path.reason})")
    print("gymnasium envs:")
    for env in sorted(k for k in gym.registry if k.startswith("smolmem/")):
        print(f"  {env}")
    print("LeRobot types: --env.type=smolmem  --robot.type=so101_twin|so100_twin  --teleop.type=smolmem_expert")
    return 0
