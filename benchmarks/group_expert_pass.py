"""One expert pass over a memory group's frames against one pass per frame, in the demo's `nano-cpu` training step.

    .venv/bin/python benchmarks/group_expert_pass.py [--steps 10]

`SmolMemPolicy` builds the bank frame by frame and then runs the action expert once over all B*G frames.
This times that step against the per-frame loop it replaced (kept below as the reference), alternating the
two in one process so the machine's noise hits both alike. "warm": every frame's prefix is cached (late in
training); "cold": every frame is a cache miss and is encoded (the first epoch).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

from smolmem.numerics import machine_record
from smolmem.policy.memory import BankState
from smolmem.policy.modeling_smolmem import SmolMemPolicy, select_frames
from smolmem.policy.report import policy_config, training_batch


def per_frame_losses(policy: SmolMemPolicy, enc, now, actions, action_pad, frame_valid, b: int, g: int):
    """The loop before 2026-12-13: memory step, context and flow loss frame by frame."""
    offsets, n = policy.config.group_offsets, policy.config.chunk_size
    bank, rows, losses = BankState(), torch.arange(b) * g, []
    for i, off in enumerate(offsets):
        enc_i = select_frames(enc, rows + i)
        extra, extra_mask, bank = policy.model.memory_step(enc_i, bank, (now + off).clamp(min=0))
        ctx = policy.model.context(enc_i, extra, extra_mask)
        start = off - offsets[0]
        pad = action_pad[:, start:start + n] | ~frame_valid[:, i:i + 1]
        losses.append(policy.model.flow_loss(ctx, actions[:, start:start + n], pad))
    return torch.stack(losses, 1)


def measure(steps: int, cold: bool, batch_size: int = 8) -> dict:
    cfg = policy_config("nano", image_size=128, vlm_layers=2, memory_group_size=4, memory_group_stride=25,
                        cache_vision_features=True, freeze_connector=True, n_action_steps=25, observe_every=25)
    torch.manual_seed(0)
    policy = SmolMemPolicy(cfg).train()
    one_pass = policy._group_losses
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    batch = training_batch(policy, batch_size)

    def step(i: int, variant: str) -> float:
        policy._group_losses = one_pass if variant == "one pass" else (
            lambda *a: per_frame_losses(policy, *a))
        if cold:  # indices never seen: every frame is encoded
            batch["index"] = torch.arange(batch_size) * 1000 + 100 + 100_000 * (i + 3)
        t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad()
        return time.perf_counter() - t

    step(-1, "per frame")  # warm-up
    step(-2, "one pass")
    times: dict[str, list[float]] = {"per frame": [], "one pass": []}
    for i in range(steps):
        for j, variant in enumerate(times):
            times[variant].append(step(2 * i + j, variant))
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"cache": "cold" if cold else "warm", "per_frame_s": round(med["per frame"], 3),
            "one_pass_s": round(med["one pass"], 3), "ratio": round(med["one pass"] / med["per frame"], 3)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/group_expert_pass.json"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = [measure(args.steps, cold) for cold in (False, True)]
    print("| cache | per frame (s/step) | one pass (s/step) | ratio |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['cache']} | {r['per_frame_s']} | {r['one_pass_s']} | {r['ratio']} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {**machine_record(), "threads": args.threads, "steps": args.steps, "load_avg": os.getloadavg(),
            "config": "nano-cpu: 128 px, 2 LM layers, batch 8 x group 4, bf16 autocast, frozen connector"}
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
