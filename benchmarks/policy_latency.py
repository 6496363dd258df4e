"""CPU inference of SmolMem against LeRobot's SmolVLA, measured in one run on one machine.

    .venv/bin/python benchmarks/policy_latency.py --vlm-arch ../shared/bench/smolvlm2-500m-arch

Both policies are built at full size from the SmolVLM2-500M architecture folder with random weights
(latency does not depend on weight values): two cameras, 6-dim state and action, an 11-token
instruction, chunk 50, 10 Euler steps, batch 1, torch.inference_mode. Each row runs in its own process
(for a clean peak RSS). SmolMem runs with memory and world model on and a full bank (16 entries).
`smolvla-mem-512-fp32` is SmolMem started from SmolVLA (`--policy.init_from`): SmolVLA's own network with
SmolMem's memory and world model added (not a default row: `--rows smolvla-512-fp32,smolvla-mem-512-fp32`).
Reported: median latency of a fresh 50-action chunk, of one memory write (`observe`), of a chunk right
after that write (which reuses the frame's encoding), of a chunk with memory and world model off (the
expert sees the prefix only), and peak RSS; then ratios to SmolVLA's row of the same precision.
"bf16": SmolMem's `set_inference_dtype(bfloat16)` (frozen backbone and expert weights in bf16),
SmolVLA under torch.autocast (casting its whole policy to bf16 fails in `denoise_step`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from smolmem.numerics import choose_path, machine_record

ROWS = [  # name, policy, image size, precision
    ("smolvla-512-fp32", "smolvla", 512, "fp32"),
    ("smolmem-512-fp32", "smolmem", 512, "fp32"),
    ("smolmem-256-fp32", "smolmem", 256, "fp32"),
    ("smolvla-mem-512-fp32", "smolmem-from-smolvla", 512, "fp32"),
    ("smolvla-512-bf16", "smolvla", 512, "bf16"),
    ("smolmem-512-bf16", "smolmem", 512, "bf16"),
    ("smolmem-256-bf16", "smolmem", 256, "bf16"),
]


def _batch(size: int, vocab: int = 1000):
    import torch

    b = {f"observation.images.cam{i}": torch.rand(1, 3, size, size) for i in range(2)}
    b["observation.state"] = torch.zeros(1, 6)
    b["observation.language.tokens"] = torch.randint(3, vocab, (1, 11))
    b["observation.language.attention_mask"] = torch.ones(1, 11, dtype=torch.bool)
    return b


def _features(size: int):
    from lerobot.configs.types import FeatureType, PolicyFeature

    inputs = {f"observation.images.cam{i}": PolicyFeature(FeatureType.VISUAL, (3, size, size)) for i in range(2)}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (6,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (6,))}


def build(kind: str, size: int, arch: str):
    if kind == "smolvla":
        from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

        cfg = SmolVLAConfig(vlm_model_name=arch, load_vlm_weights=False, device="cpu", push_to_hub=False)
        cfg.input_features, cfg.output_features = _features(size)
        return SmolVLAPolicy(cfg)
    from smolmem.policy.configuration_smolmem import SmolMemConfig
    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    if kind == "smolmem-from-smolvla":  # SmolVLA's network (--policy.init_from) with memory and world model added
        import draccus
        from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

        smolvla = SmolVLAConfig(vlm_model_name=arch, load_vlm_weights=False, device="cpu", push_to_hub=False)
        cfg = SmolMemConfig(smolvla_config=json.dumps(draccus.encode(smolvla)), device="cpu", push_to_hub=False)
        cfg.input_features, cfg.output_features = _features(size)
        return SmolMemPolicy(cfg)
    cfg = SmolMemConfig(backbone="smolvlm2", vlm_model_name=arch, load_vlm_weights=False, image_size=size,
                        device="cpu", push_to_hub=False)
    cfg.input_features, cfg.output_features = _features(size)
    return SmolMemPolicy(cfg)


def worker(name: str, kind: str, size: int, precision: str, arch: str, repeats: int, threads: int) -> dict:
    import contextlib

    import torch

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    policy = build(kind, size, arch).eval()
    built = time.perf_counter() - t0
    batch = _batch(size)
    amp = contextlib.nullcontext()
    smolmem = kind.startswith("smolmem")
    if precision == "bf16" and smolmem:
        policy.set_inference_dtype(torch.bfloat16)  # smolmem's CPU fast path
    elif precision == "bf16":
        amp = torch.autocast("cpu", dtype=torch.bfloat16)  # SmolVLA casts fail whole-policy; autocast works
    result = {"name": name, "policy": kind, "image_size": size, "precision": precision, "build_s": round(built, 1)}

    def fresh_chunk():
        policy.reset()
        if smolmem:
            from smolmem.policy.report import full_bank

            policy._bank = full_bank(policy)
            policy._step = policy.config.memory_capacity
        t = time.perf_counter()
        policy.predict_action_chunk(batch)
        return time.perf_counter() - t

    with torch.inference_mode(), amp:
        fresh_chunk()  # warm-up (twice: the first call also allocates)
        fresh_chunk()
        # the modes are interleaved round by round, so drifting machine load hits them alike
        times: dict[str, list[float]] = {"chunk_s": [], "memory_write_s": [], "chunk_after_write_s": [],
                                         "chunk_memory_off_s": []}
        for _ in range(repeats):
            times["chunk_s"].append(fresh_chunk())
            if not smolmem:
                continue
            fresh_chunk()
            t = time.perf_counter()
            policy.observe(batch)
            times["memory_write_s"].append(time.perf_counter() - t)
            t = time.perf_counter()
            policy.predict_action_chunk(batch)
            times["chunk_after_write_s"].append(time.perf_counter() - t)
            policy.model.uses_extra = False  # memory and world model off: the expert sees the prefix only
            policy.reset()
            t = time.perf_counter()
            policy.predict_action_chunk(batch)
            times["chunk_memory_off_s"].append(time.perf_counter() - t)
            policy.model.uses_extra = True
        result.update({k: statistics.median(v) for k, v in times.items() if v})
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vlm-arch", default="../shared/bench/smolvlm2-500m-arch",
                   help="folder with SmolVLM2-500M's config.json and processor/tokenizer files")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rows", default=None,
                   help="comma-separated subset of rows (default: fp32, and bf16 where this CPU has native bf16)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/policy_latency.json"))
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if not (Path(args.vlm_arch) / "config.json").is_file():
        sys.exit(f"no SmolVLM2 architecture folder at {args.vlm_arch} (pass --vlm-arch)")
    rows = {r[0]: r for r in ROWS}
    if args.rows is None:  # both policies on their best path here; emulated bf16 takes minutes per chunk
        native = choose_path().bf16
        args.rows = ",".join(r[0] for r in ROWS if (r[3] == "fp32" or native) and r[1] != "smolmem-from-smolvla")
    if args.worker:
        print(json.dumps(worker(*rows[args.worker], str(Path(args.vlm_arch).resolve()), args.repeats, args.threads)))
        return
    results = []
    for name in args.rows.split(","):
        proc = subprocess.run([sys.executable, __file__, "--worker", name, "--vlm-arch", args.vlm_arch,
                               "--repeats", str(args.repeats), "--threads", str(args.threads)],
                              capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        if proc.returncode != 0:
            results.append({"name": name, "error": proc.stderr.strip().splitlines()[-1][:300]})
        else:
            results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), flush=True)
    base = {r["precision"]: r for r in results if r.get("policy") == "smolvla" and "chunk_s" in r}
    print(f"\n{'row':18s} {'chunk s':>8s} {'x SmolVLA':>9s} {'write s':>8s} {'after-write s':>13s} "
          f"{'mem-off s':>9s} {'mem+WM %':>8s} {'RSS MB':>7s} {'RSS x':>6s}")
    for r in results:
        if "chunk_s" not in r:
            print(f"{r['name']:18s} failed: {r.get('error')}")
            continue
        ref = base.get(r["precision"])
        ratio = r["chunk_s"] / ref["chunk_s"] if ref else float("nan")
        rss = r["peak_rss_mb"] / ref["peak_rss_mb"] if ref else float("nan")
        r["chunk_ratio_vs_smolvla"], r["rss_ratio_vs_smolvla"] = round(ratio, 3), round(rss, 3)
        # what retrieval, consolidation and imagination add to a chunk (goal <= 10%)
        extra = 100 * (r["chunk_s"] / r["chunk_memory_off_s"] - 1) if "chunk_memory_off_s" in r else float("nan")
        if "chunk_memory_off_s" in r:
            r["memory_world_model_overhead_pc"] = round(extra, 1)
        print(f"{r['name']:18s} {r['chunk_s']:8.2f} {ratio:9.2f} {r.get('memory_write_s', float('nan')):8.2f} "
              f"{r.get('chunk_after_write_s', float('nan')):13.2f} {r.get('chunk_memory_off_s', float('nan')):9.2f} "
              f"{extra:8.1f} {r['peak_rss_mb']:7d} {rss:6.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {**machine_record(), "cpus": os.cpu_count(), "threads": args.threads,
            "load_avg": os.getloadavg()}
    args.out.write_text(json.dumps({"meta": meta, "rows": results}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
