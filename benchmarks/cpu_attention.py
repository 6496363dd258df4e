"""Written-out attention against PyTorch's fused CPU kernel, in the demo's `nano-cpu` training step and at inference.

    .venv/bin/python benchmarks/cpu_attention.py [--steps 10]

`smolmem.policy.attention.attention` writes attention out as two matrix products and a float32 softmax on
CPU, its masks added as one float32 bias; "masked_fill" is how it masked until 2026-12-14. This times the
training step (memory on: batch 8 x group 4; memory off: batch 32; every frame cached, world model off,
bf16 autocast, the preset's fused AdamW) and one 50-action chunk at inference (batch 1, bf16 weights, full
bank) with each and with `F.scaled_dot_product_attention`, alternating them in one process so the
machine's noise hits all alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

import smolmem.policy.expert as expert_module
import smolmem.policy.memory as memory_module
from smolmem.numerics import machine_record
from smolmem.policy.attention import attention
from smolmem.policy.modeling_smolmem import SmolMemPolicy
from smolmem.policy.report import policy_config, training_batch


def fused(q, k, v, key_mask=None, causal=False):
    mask = None if key_mask is None else key_mask[:, None, None, :]
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal, enable_gqa=q.shape[1] != k.shape[1])


def masked_fill_scores(q, k, v, key_mask=None, causal=False):
    """The written-out attention until 2026-12-14: float32 scores, then masks by masked_fill (two more passes)."""
    if not torch.is_grad_enabled():
        return fused(q, k, v, key_mask, causal)
    b, h, n, d = q.shape
    kv_heads, t = k.shape[1], k.shape[2]
    rep = h // kv_heads
    scores = ((q.reshape(b, kv_heads, rep * n, d) * d**-0.5) @ k.transpose(-1, -2)).float()
    hidden = torch.finfo(scores.dtype).min
    if causal:
        scores = scores.masked_fill(torch.ones(n, t, dtype=torch.bool).triu(1).repeat(rep, 1), hidden)
    if key_mask is not None:
        scores = scores.masked_fill(~key_mask[:, None, None, :], hidden)
    out = scores.softmax(-1).to(v.dtype) @ v
    if key_mask is not None:
        out = out * key_mask.any(-1).to(out.dtype)[:, None, None, None]
    return out.reshape(b, h, n, d)


KERNELS = {"fused SDPA": fused, "masked_fill": masked_fill_scores, "written out": attention}


def use(kernel: Callable) -> None:
    expert_module.attention = memory_module.attention = kernel


def demo_policy(use_memory: bool) -> SmolMemPolicy:
    cfg = policy_config("nano", image_size=128, vlm_layers=2, memory_group_size=4, memory_group_stride=25,
                        cache_vision_features=True, freeze_connector=True, n_action_steps=25, observe_every=25,
                        use_world_model=False, use_memory=use_memory)
    torch.manual_seed(0)
    return SmolMemPolicy(cfg)


def alternate(fn: Callable[[], None], steps: int) -> dict[str, float]:
    for kernel in KERNELS.values():  # warm-up: caches filled, allocator settled
        use(kernel)
        fn()
        fn()
    times: dict[str, list[float]] = {k: [] for k in KERNELS}
    for _ in range(steps):
        for name, kernel in KERNELS.items():
            use(kernel)
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    use(attention)
    return {k: statistics.median(v) for k, v in times.items()}


def train_row(use_memory: bool, steps: int) -> dict:
    policy = demo_policy(use_memory).train()
    opt = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    batch = training_batch(policy, 8 if use_memory else 32)

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss, _ = policy.forward(batch)
        loss.backward()
        opt.step()
        opt.zero_grad()

    return {"row": f"training step, memory {'on' if use_memory else 'off'}", **_cells(alternate(step, steps))}


def inference_row(steps: int) -> dict:
    policy = demo_policy(True).eval()
    policy.set_inference_dtype(torch.bfloat16)
    batch = {k: v[:1, -1] for k, v in training_batch(policy, 1).items() if k.startswith("observation.images")}
    batch |= {k: v[:1] for k, v in training_batch(policy, 1).items() if "language" in k}
    batch["observation.state"] = torch.randn(1, policy.state_dim)
    with torch.inference_mode():
        for _ in range(policy.config.memory_capacity):  # a full bank, as late in an episode
            policy.observe(batch)

        def chunk() -> None:
            with torch.inference_mode():
                policy.predict_action_chunk(batch)

        return {"row": "inference, one 50-action chunk", **_cells(alternate(chunk, steps))}


def _cells(med: dict[str, float]) -> dict:
    a, m, b = med["fused SDPA"], med["masked_fill"], med["written out"]
    return {"fused_s": round(a, 4), "masked_fill_s": round(m, 4), "written_out_s": round(b, 4),
            "ratio": round(b / a, 3), "ratio_to_masked_fill": round(b / m, 3)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/cpu_attention.json"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = [train_row(True, args.steps), train_row(False, args.steps), inference_row(args.steps)]
    print("| median of", args.steps, "| fused SDPA (s) | masked_fill (s) | written out (s) | ratio to fused | "
          "ratio to masked_fill |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['row']} | {r['fused_s']} | {r['masked_fill_s']} | {r['written_out_s']} | {r['ratio']} | "
              f"{r['ratio_to_masked_fill']} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {**machine_record(), "threads": args.threads, "steps": args.steps, "load_avg": os.getloadavg(),
            "config": "nano-cpu: 128 px, 2 LM layers, group 4 x stride 25, bf16 autocast, frozen connector"}
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
