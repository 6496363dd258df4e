"""Matmul and attention throughput on this CPU in fp32, bf16 and int8 (dynamic), and the numeric path smolmem
chooses here.

    .venv/bin/python benchmarks/cpu_numerics.py [--threads N] [--out benchmarks/results/cpu_numerics.json]

The reference is fp32 in the same run: every row's `vs_fp32` is its throughput over fp32's on the same shape.
Shapes are the ones the nano policy runs: a square 512 product, the language model's MLP over one frame's
prefix (150 tokens, 576 -> 1536), and the action expert over a training batch (35 frames x 50 actions, width
432). Attention is PyTorch's scaled_dot_product_attention at the expert's cross-attention shape.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

from smolmem.numerics import choose_path, machine_record

MATMULS = {"square 512": (512, 512, 512), "LM MLP, one prefix": (150, 576, 1536),
           "expert, a training batch": (1750, 432, 1728)}
ATTENTION = {"expert cross-attention": (35, 6, 50, 150, 72)}  # batch, heads, queries, keys, head dim


def _seconds(fn: Callable[[], object], min_s: float = 0.4) -> float:
    fn()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < min_s:
        fn()
        n += 1
    return (time.perf_counter() - start) / n


def matmul_rows(min_s: float) -> list[dict]:
    rows = []
    for name, (m, k, n) in MATMULS.items():
        flop = 2 * m * k * n
        a, w = torch.randn(m, k), torch.randn(n, k)
        linear = torch.nn.Linear(k, n, bias=False)
        linear.weight.data.copy_(w)
        with warnings.catch_warnings():  # its deprecation notice; the kernels are the ones torch runs today
            warnings.simplefilter("ignore")
            q = torch.ao.quantization.quantize_dynamic(torch.nn.Sequential(linear), {torch.nn.Linear},
                                                       dtype=torch.qint8)
        a16, w16 = a.bfloat16(), w.bfloat16()
        cases = {"fp32": lambda a=a, w=w: a @ w.T,
                 "bf16": lambda a=a16, w=w16: a @ w.T,
                 "int8 dynamic": lambda a=a, q=q: q(a)}
        fp32 = None
        for dtype, fn in cases.items():
            with torch.no_grad():
                s = _seconds(fn, min_s)
            fp32 = fp32 or s
            rows.append({"op": "matmul", "shape": name, "dims": [m, k, n], "dtype": dtype, "ms": s * 1e3,
                         "gflops": flop / s / 1e9, "vs_fp32": fp32 / s})
    return rows


def attention_rows(min_s: float) -> list[dict]:
    rows = []
    for name, (b, h, lq, lk, d) in ATTENTION.items():
        flop = 4 * b * h * lq * lk * d
        fp32 = None
        for dtype, dt in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
            q, k, v = (torch.randn(b, h, n, d, dtype=dt) for n in (lq, lk, lk))
            with torch.no_grad():
                s = _seconds(lambda q=q, k=k, v=v: F.scaled_dot_product_attention(q, k, v), min_s)
            fp32 = fp32 or s
            rows.append({"op": "attention", "shape": name, "dims": [b, h, lq, lk, d], "dtype": dtype, "ms": s * 1e3,
                         "gflops": flop / s / 1e9, "vs_fp32": fp32 / s})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    p.add_argument("--min-seconds", type=float, default=0.4, help="time each case at least this long")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/cpu_numerics.json"))
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    path = choose_path()
    rows = matmul_rows(args.min_seconds) + attention_rows(args.min_seconds)
    print(f"{path.cpu.name}, {path.cpu.cores} cores, {path.cpu.isa}; torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print(f"{'op':<10} {'shape':<26} {'dtype':<13} {'ms':>8} {'GFLOP/s':>9} {'vs fp32':>8}")
    for r in rows:
        print(f"{r['op']:<10} {r['shape']:<26} {r['dtype']:<13} {r['ms']:>8.3f} {r['gflops']:>9.1f} "
              f"{r['vs_fp32']:>7.2f}x")
    print(f"numeric path: {path.dtype} ({path.reason})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = machine_record()
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
