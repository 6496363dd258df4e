"""Linear layers with oneDNN-packed weights (the fp32 CPU inference path) against plain `F.linear` on this CPU.

    .venv/bin/python benchmarks/packed_linear.py [--vlm-arch ../shared/bench/smolvlm2-500m-arch] [--repeats 5]

Two tables. Matrix products of the shapes the policy runs at inference (tokens x in -> out, the full-size and
nano experts' 50 action tokens, the full-size prefix, the vision tower's patches): milliseconds plain and packed.
Then a fresh 50-action chunk (memory on, full bank, 10 Euler steps, batch 1) of the full-size SmolVLM2
architecture at 256 px (random weights: latency does not depend on their values) and of nano at 128 px, with
the action expert's linear layers plain and packed (what the fp32 path packs), interleaved round by round, and
the largest difference between their actions for the same frame, bank and noise. Writes
benchmarks/results/packed_linear.json with the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from smolmem.numerics import machine_record
from smolmem.numerics.packed import pack_linears, packing_available, unpack_linears

SHAPES = [  # (what, tokens, in, out)
    ("full expert MLP up", 50, 720, 2048), ("full expert MLP down", 50, 2048, 720),
    ("full expert q", 50, 720, 960), ("full prefix LM MLP up", 140, 960, 2560),
    ("nano expert MLP up", 50, 432, 1280), ("full vision MLP up", 512, 768, 3072),
]


def _ms(fn, n: int) -> float:
    for _ in range(5):
        fn()
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e3


def matmuls(n: int) -> list[dict]:
    rows = []
    for what, m, k, out in SHAPES:
        x, w, b = torch.randn(m, k), torch.randn(out, k), torch.randn(out)
        layer = torch.nn.Linear(k, out)
        with torch.no_grad():
            layer.weight.copy_(w)
            layer.bias.copy_(b)
        pack_linears(layer)
        with torch.inference_mode():
            plain = _ms(lambda x=x, w=w, b=b: F.linear(x, w, b), n)
            packed = _ms(lambda x=x, layer=layer: layer(x), n)
            diff = (layer(x) - F.linear(x, w, b)).abs().max().item()
        rows.append({"what": what, "shape": [m, k, out], "plain_ms": round(plain, 3), "packed_ms": round(packed, 3),
                     "speedup": round(plain / packed, 2), "max_abs_diff": diff})
    return rows


def _policy(kind: str, arch: str):
    sys.path.insert(0, str(Path(__file__).parent))
    from policy_latency import build

    from smolmem.policy.modeling_smolmem import SmolMemPolicy
    from smolmem.policy.report import policy_config

    torch.manual_seed(0)
    if kind == "full-256":
        return build("smolmem", 256, arch).eval()
    return SmolMemPolicy(policy_config("nano", image_size=128, vlm_layers=2, inference_dtype="float32")).eval()


def chunk_latency(kind: str, arch: str, repeats: int) -> dict:
    from smolmem.policy.report import example_batch, full_bank

    policy = _policy(kind, arch)
    batch = example_batch(policy)
    noise = torch.randn(1, policy.config.chunk_size, policy.action_dim, generator=torch.Generator().manual_seed(0))

    def chunk(packed: bool) -> tuple[float, torch.Tensor]:
        (pack_linears if packed else unpack_linears)(policy.model.expert)
        policy._packed = True  # the policy leaves the layers as set here
        policy.reset()
        torch.manual_seed(1)  # the same random bank for both
        policy._bank, policy._step = full_bank(policy), policy.config.memory_capacity
        start = time.perf_counter()
        actions = policy.predict_action_chunk(batch, noise=noise)
        return time.perf_counter() - start, actions

    times: dict[bool, list[float]] = {False: [], True: []}
    with torch.inference_mode():
        for packed in (False, True):  # warm-up
            chunk(packed)
        for _ in range(repeats):
            for packed in (False, True):
                times[packed].append(chunk(packed)[0])
        diff = (chunk(True)[1] - chunk(False)[1]).abs().max().item()
    plain, packed = statistics.median(times[False]), statistics.median(times[True])
    return {"policy": kind, "plain_chunk_s": round(plain, 3), "packed_chunk_s": round(packed, 3),
            "speedup": round(plain / packed, 2), "actions_max_abs_diff": diff}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vlm-arch", default="../shared/bench/smolvlm2-500m-arch")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/packed_linear.json"))
    args = p.parse_args()
    if not packing_available():
        sys.exit("this PyTorch has no oneDNN packed linear (torch.ops.mkldnn._linear_pointwise)")
    torch.set_num_threads(args.threads)
    products = matmuls(200)
    print(f"{'product':24s} {'shape':>16s} {'plain ms':>9s} {'packed ms':>9s} {'x':>5s}")
    for r in products:
        print(f"{r['what']:24s} {'x'.join(map(str, r['shape'])):>16s} {r['plain_ms']:9.3f} {r['packed_ms']:9.3f} "
              f"{r['speedup']:5.2f}")
    policies = [chunk_latency("nano-128", args.vlm_arch, args.repeats)]
    if (Path(args.vlm_arch) / "config.json").is_file():
        policies.append(chunk_latency("full-256", str(Path(args.vlm_arch).resolve()), args.repeats))
    print(f"\n{'chunk (10 Euler steps)':24s} {'plain s':>9s} {'packed s':>9s} {'x':>5s} {'max |diff|':>10s}")
    for r in policies:
        print(f"{r['policy']:24s} {r['plain_chunk_s']:9.3f} {r['packed_chunk_s']:9.3f} {r['speedup']:5.2f} "
              f"{r['actions_max_abs_diff']:10.2e}")
    meta = {**machine_record(), "cpus": os.cpu_count(), "threads": args.threads, "load_avg": os.getloadavg()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "matmuls": products, "chunks": policies}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
