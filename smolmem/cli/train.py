"""`smolmem train`: SmolMem's two training stages (world model, then policy) through `lerobot-train`.

Everything after `--` goes to both `lerobot-train` runs unchanged (e.g. `--batch_size=8`).
"""

from __future__ import annotations

from pathlib import Path

from smolmem.errors import SmolMemError
from smolmem.training.lerobot_runs import run_lerobot_train
from smolmem.training.policy_args import policy_args, train_args
from smolmem.training.presets import PRESETS, preset_args


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train SmolMem in two stages (world model, then policy) with lerobot-train",
                       description="Stage 1 trains the tiny world model on (t, t+k) frame pairs; stage 2 loads it, "
                                   "freezes it and trains the policy. Both are lerobot-train runs; arguments after "
                                   "`--` are passed to both.")
    p.add_argument("--repo-id", required=True, help="dataset id USER/NAME")
    p.add_argument("--root", type=Path, default=None, help="local dataset folder")
    p.add_argument("--output-dir", type=Path, required=True, help="runs go to OUTPUT_DIR/world_model and /policy")
    p.add_argument("--backbone", default="nano", help="smolvlm2, nano or tiny (default nano; a --preset sets its own)")
    p.add_argument("--world-model-steps", type=int, default=2000, help="stage-1 steps (0 skips the world model)")
    p.add_argument("--steps", type=int, default=20000, help="stage-2 (policy) steps")
    p.add_argument("--save-freq", type=int, default=None,
                   help="also keep a policy checkpoint every this many steps (default: the last one only), e.g. for "
                        "benchmarks/learning_curve.py")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS),
                   help="a tested argument set: nano-cpu (the demo's CPU recipe) or smolvlm2-gpu (one consumer GPU)")
    p.add_argument("--init-from", default=None, metavar="SMOLVLA",
                   help="start from a SmolVLA checkpoint (Hub id such as lerobot/smolvla_base, or a folder): its VLM, "
                        "expert and projections, with memory and world model added (--backbone does not apply)")
    p.add_argument("lerobot_args", nargs="*", help="extra lerobot-train arguments (after --)")
    p.set_defaults(func=cmd_train)


def _say(line: str) -> None:
    print(line, flush=True)


def cmd_train(args) -> int:
    out = args.output_dir
    if args.save_freq is not None and not 1 <= args.save_freq <= args.steps:
        raise SmolMemError(f"--save-freq must be 1 to --steps ({args.steps}) (got {args.save_freq})")
    if out.exists() and any(out.iterdir()):
        raise SmolMemError(f"{out} is not empty: choose a new --output-dir (lerobot-train will not overwrite a run)")
    network = {} if args.preset else {"backbone": args.backbone}
    if args.init_from:
        network["init_from"] = args.init_from
    common = [f"--dataset.repo_id={args.repo_id}", "--policy.type=smolmem",
              *policy_args(**network, device=args.device, push_to_hub=False), *preset_args(args.preset),
              *args.lerobot_args]
    if args.root:
        common.append(f"--dataset.root={args.root}")
    wm_path = None
    if args.world_model_steps > 0:
        wm_path = run_lerobot_train([*common, *policy_args(training_stage="world_model"),
                                     *train_args(steps=args.world_model_steps, save_freq=args.world_model_steps)],
                                    out / "world_model", say=_say)
    stage2 = [*common, *policy_args(training_stage="policy"),
              *train_args(steps=args.steps, save_freq=args.save_freq or args.steps),
              *(policy_args(world_model_path=str(wm_path)) if wm_path else policy_args(use_world_model=False))]
    policy = run_lerobot_train(stage2, out / "policy", say=_say)
    print(f"policy: {policy}")
    return 0
