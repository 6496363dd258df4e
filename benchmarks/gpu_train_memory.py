"""Peak GPU memory of a full-size SmolMem training step (SmolVLM2-500M backbone, frozen, bf16 autocast).

    .venv/bin/python benchmarks/gpu_train_memory.py [--vlm-arch ../shared/bench/smolvlm2-500m-arch] [--batch 8]

The recipe's configuration (`recipes/smolvlm2_gpu.sh`, stage 2; the `smolvlm2-gpu` preset's policy fields,
then any `--set FIELD=VALUE`): 512 px, two cameras, memory groups of 8 frames, world model on and frozen,
50-action chunk, batch 8, AdamW over the trainable parameters, random
weights (memory does not depend on their values). On a CUDA device it measures
`torch.cuda.max_memory_allocated` over a few steps. Without one (`--estimate`, automatic here) it runs the
same step on fake tensors (`FakeTensorMode`, nothing is computed) under a counter of live tensor storages and
reports their peak: an estimate that leaves out the CUDA context (~0.5 GB), the allocator's
fragmentation and kernel workspaces, and is labelled as such in the JSON.
`--from-smolvla` builds SmolMem started from SmolVLA (`--policy.init_from`: SmolVLA's VLM, expert and
projections in its exact shape, memory and world model added) from the same architecture folder.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from smolmem.training.presets import PRESETS

GIB = 2**30


def build(arch: str, batch: int, group: int, size: int, device: str, overrides: dict | None = None):
    from smolmem.policy.modeling_smolmem import SmolMemPolicy
    from smolmem.policy.report import policy_config, training_batch

    fields = {"use_amp": True, "use_world_model": True, "training_stage": "policy", **(overrides or {})}
    cfg = policy_config("smolvlm2", image_size=size, vlm_model_name=arch, load_vlm_weights=False,
                        memory_group_size=group, **fields)
    policy = SmolMemPolicy(cfg).train()
    if device != "cpu":
        policy.to(device)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    data = {k: v.to(device) for k, v in training_batch(policy, batch).items()}
    trainable = sum(p.numel() for p in policy.get_optim_params())
    return policy, opt, data, trainable


def step(policy, opt, data, device_type: str) -> None:
    with torch.autocast(device_type, dtype=torch.bfloat16):
        loss, _ = policy.forward(data)
    loss.backward()
    opt.step()
    opt.zero_grad(set_to_none=True)


def measure_cuda(args) -> dict:
    policy, opt, data, trainable = build(args.vlm_arch, args.batch, args.group, args.image_size, "cuda", args.set)
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    times = []
    for _ in range(args.steps):
        t = time.perf_counter()
        step(policy, opt, data, "cuda")
        torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return {"method": "measured: torch.cuda.max_memory_allocated", "device": torch.cuda.get_device_name(),
            "peak_gib": torch.cuda.max_memory_allocated() / GIB,
            "reserved_gib": torch.cuda.max_memory_reserved() / GIB,
            "step_s": sorted(times)[len(times) // 2], "trainable_params": trainable}


class LiveTensorMemory:
    """Peak bytes of live tensor storages while `mode` is active (each storage counted once, until collected)."""

    def __init__(self, initial: list[torch.Tensor]):
        from torch.utils._python_dispatch import TorchDispatchMode

        self.live: dict[int, tuple[object, int]] = {}  # id(storage) -> (weak reference, bytes)
        self.current = self.peak = 0
        tracker = self

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                out = func(*args, **(kwargs or {}))
                for t in torch.utils._pytree.tree_leaves(out):
                    if isinstance(t, torch.Tensor):
                        tracker.add(t)
                return out

        self.mode = Mode()
        for t in initial:
            self.add(t)

    def add(self, t: torch.Tensor) -> None:
        from torch.utils.weak import WeakIdRef

        st = t.untyped_storage()
        if id(st) in self.live:
            return
        n = st.nbytes()
        if isinstance(n, torch.SymInt):  # a data-dependent size (boolean-mask indexing): count its upper bound
            n = int(n.node.shape_env.bound_sympy(n.node.expr).upper)
        key = id(st)
        self.live[key] = (WeakIdRef(st, lambda _ref, key=key: self._free(key)), n)
        self.current += n
        self.peak = max(self.peak, self.current)

    def _free(self, key: int) -> None:
        _, n = self.live.pop(key, (None, 0))
        self.current -= n


def estimate_fake(args) -> dict:
    from torch._subclasses.fake_tensor import FakeTensorMode
    from torch.fx.experimental.symbolic_shapes import ShapeEnv

    torch.distributions.Distribution.set_default_validate_args(False)  # its checks read values; fakes have none

    # a shape environment lets the vision embeddings' boolean-mask indexing (data-dependent shapes) run on fake tensors
    with FakeTensorMode(allow_non_fake_inputs=True, shape_env=ShapeEnv()):
        policy, opt, data, trainable = build(args.vlm_arch, args.batch, args.group, args.image_size, "cpu", args.set)
        tracker = LiveTensorMemory([*policy.parameters(), *policy.buffers(), *data.values()])
        weights = tracker.current
        with tracker.mode:
            for _ in range(2):  # the second step holds optimizer state, gradients and activations together
                step(policy, opt, data, "cpu")
    return {"method": "estimated: peak live tensor memory on fake tensors (FakeTensorMode), without the CUDA "
                      "context, allocator overhead or kernel workspaces", "device": "none (fake tensors)",
            "peak_gib": tracker.peak / GIB, "weights_and_batch_gib": weights / GIB, "trainable_params": trainable}


def _parse_field(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep:
        sys.exit(f"--set takes FIELD=VALUE (got {text!r})")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vlm-arch", default="../shared/bench/smolvlm2-500m-arch",
                   help="SmolVLM2 config folder or Hub id (weights are random)")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--group", type=int, default=8, help="memory group: frames per sample")
    p.add_argument("--image-size", type=int, default=512)
    p.add_argument("--steps", type=int, default=5, help="measured steps on CUDA")
    p.add_argument("--estimate", action="store_true", help="fake-tensor estimate even when CUDA is available")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a SmolMemConfig field, e.g. --set freeze_connector=true (repeatable)")
    p.add_argument("--from-smolvla", action="store_true",
                   help="SmolMem started from a SmolVLA of this VLM (--policy.init_from), SmolVLA's default shape")
    p.add_argument("--target-gib", type=float, default=8.0)
    p.add_argument("--out", type=Path, default=None, help="JSON (default benchmarks/results/gpu_train_memory"
                                                              "[_estimate].json)")
    args = p.parse_args()
    # the recipe's preset first (so this measures what recipes/smolvlm2_gpu.sh trains), then --set
    preset = [a.removeprefix("--policy.") for a in PRESETS["smolvlm2-gpu"].args() if a.startswith("--policy.")]
    args.set = {k: v for k, v in map(_parse_field, preset + args.set) if k not in ("backbone", "image_size")}
    if args.from_smolvla:
        import draccus
        from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

        smolvla = SmolVLAConfig(vlm_model_name=args.vlm_arch, load_vlm_weights=False, push_to_hub=False)
        args.set["smolvla_config"] = json.dumps(draccus.encode(smolvla))
    if not Path(args.vlm_arch).is_dir() and "/" not in args.vlm_arch:
        sys.exit(f"no SmolVLM2 architecture folder at {args.vlm_arch} (pass --vlm-arch DIR or a Hub id)")
    cuda = torch.cuda.is_available() and not args.estimate
    with contextlib.redirect_stdout(sys.stderr):  # keep library chatter out of the table
        result = measure_cuda(args) if cuda else estimate_fake(args)
    result |= {"config_overrides": {k: v for k, v in args.set.items() if k != "smolvla_config"},
               "from_smolvla": args.from_smolvla, "batch": args.batch, "group": args.group,
               "frames_per_step": args.batch * args.group, "cameras": 2, "image_size": args.image_size,
               "target_gib": args.target_gib, "torch": torch.__version__, "machine": platform.platform()}
    out = args.out or Path(f"benchmarks/results/gpu_train_memory{'' if cuda else '_estimate'}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out)
    print(f"\n{'method':10s} {'device':28s} {'batch x group':>13s} {'peak GiB':>9s} {'target':>7s}")
    print(f"{result['method'].split(':')[0]:10s} {result['device'][:28]:28s} "
          f"{args.batch:>6d} x {args.group:<4d} {result['peak_gib']:9.2f} {args.target_gib:7.1f}")
    if "weights_and_batch_gib" in result:
        print(f"(weights, buffers and the batch alone: {result['weights_and_batch_gib']:.2f} GiB)")
    print(f"wrote {out}", flush=True)
    if not cuda:
        # PyTorch 2.11 crashes while collecting fake tensors seen by a dispatch mode under a shape environment
        # (glibc "corrupted double-linked list" at teardown); the results are written, so skip the teardown.
        os._exit(0)


if __name__ == "__main__":
    main()
