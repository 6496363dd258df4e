"""`smolmem train`: SmolMem's two training stages (world model, then policy) through `lerobot-train`.

Everything after `--` goes to both `lerobot-train` runs unchanged (e.g. `--batch_size=8`).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train SmolMem in two stages (world model, then policy) with lerobot-train",
                       description="Stage 1 trains the tiny world model on (t, t+k) frame pairs; stage 2 loads it, "
                                   "freezes it and trains the policy. Both are lerobot-train runs; arguments after "
                                   "`--` are passed to both.")
    p.add_argument("--repo-id", required=True, help="dataset id USER/NAME")
    p.add_argument("--root", type=Path, default=None, help="local dataset folder")
    p.add_argument("--output-dir", type=Path, required=True, help="runs go to OUTPUT_DIR/world_model and /policy")
    p.add_argument("--backbone", default="nano", help="smolvlm2, nano or tiny (default nano)")
    p.add_argument("--world-model-steps", type=int, default=2000, help="stage-1 steps (0 skips the world model)")
    p.add_argument("--steps", type=int, default=20000, help="stage-2 (policy) steps")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("lerobot_args", nargs="*", help="extra lerobot-train arguments (after --)")
    p.set_defaults(func=cmd_train)


def _lerobot_train(args: list[str]) -> None:
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", *args]
    print("$ lerobot-train " + " ".join(args), flush=True)
    if subprocess.run(cmd).returncode != 0:
        raise SmolMemError("lerobot-train failed (see its output above)")


def cmd_train(args) -> int:
    out = args.output_dir
    if out.exists() and any(out.iterdir()):
        raise SmolMemError(f"{out} is not empty: choose a new --output-dir (lerobot-train will not overwrite a run)")
    common = [f"--dataset.repo_id={args.repo_id}", "--policy.type=smolmem", f"--policy.backbone={args.backbone}",
              f"--policy.device={args.device}", "--policy.push_to_hub=false", *args.lerobot_args]
    if args.root:
        common.append(f"--dataset.root={args.root}")
    wm_path = None
    if args.world_model_steps > 0:
        _lerobot_train([*common, "--policy.training_stage=world_model", f"--steps={args.world_model_steps}",
                        f"--save_freq={args.world_model_steps}", f"--output_dir={out / 'world_model'}"])
        wm_path = out / "world_model" / "checkpoints" / "last" / "pretrained_model"
    stage2 = [*common, "--policy.training_stage=policy", f"--steps={args.steps}", f"--save_freq={args.steps}",
              f"--output_dir={out / 'policy'}"]
    stage2.append(f"--policy.world_model_path={wm_path}" if wm_path else "--policy.use_world_model=false")
    _lerobot_train(stage2)
    print(f"policy: {out / 'policy' / 'checkpoints' / 'last' / 'pretrained_model'}")
    return 0
