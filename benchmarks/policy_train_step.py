"""Seconds per SmolMem training step on this CPU (nano backbone by default), fp32 and bf16 autocast.

    .venv/bin/python benchmarks/policy_train_step.py [--batch 8] [--group 8] [--steps 3]

A step is forward + backward + AdamW over a batch of `batch` samples x `group` frames (the memory
group) with two 256 px cameras and a 50-action chunk. The vision tower's share is measured separately,
because it is what a feature cache would remove.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import time
from pathlib import Path

import torch

from smolmem.numerics import machine_record
from smolmem.policy.modeling_smolmem import SmolMemPolicy
from smolmem.policy.report import policy_config, training_batch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backbone", default="nano")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--group", type=int, default=8)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--vlm-layers", type=int, default=None, help="kept LM layers (nano default 15)")
    p.add_argument("--cache", action="store_true", help="vision feature cache on (steady state: every frame cached)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/policy_train_step.json"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    policy = SmolMemPolicy(policy_config(args.backbone, memory_group_size=args.group, vlm_layers=args.vlm_layers,
                                         cache_vision_features=args.cache)).train()
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    batch = training_batch(policy, args.batch)
    rows = []
    for precision in ("fp32", "bf16"):
        amp = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()
        times, vision = [], []
        for i in range(args.steps + 1):
            t = time.perf_counter()
            with amp:
                loss, _ = policy.forward(batch)
            loss.backward()
            opt.step()
            opt.zero_grad()
            if i:
                times.append(time.perf_counter() - t)
            flat = torch.stack([batch[k] for k in policy.camera_keys], 2).flatten(0, 2)
            t = time.perf_counter()
            with torch.no_grad(), amp:
                policy.model.backbone.vision_features(flat)
            vision.append(time.perf_counter() - t)
        rows.append({"backbone": args.backbone, "vlm_layers": policy.model.backbone.num_layers, "cache": args.cache,
                     "precision": precision, "batch": args.batch, "group": args.group,
                     "frames_per_step": args.batch * args.group, "step_s": round(statistics.median(times), 2),
                     "vision_s": round(statistics.median(vision), 2)})
        print(json.dumps(rows[-1]), flush=True)
    print(f"\n{'precision':10s} {'frames/step':>11s} {'s/step':>7s} {'vision s':>9s} {'steps/10 min':>12s}")
    for r in rows:
        print(f"{r['precision']:10s} {r['frames_per_step']:11d} {r['step_s']:7.2f} {r['vision_s']:9.2f} "
              f"{600 / r['step_s']:12.0f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": {**machine_record(), "threads": args.threads,
                                             "load_avg": os.getloadavg()}, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
