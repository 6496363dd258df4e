"""Named lerobot-train argument sets for SmolMem (`smolmem train --preset NAME`), shared by the demo and recipes."""

from __future__ import annotations

from dataclasses import dataclass, field

from smolmem.errors import SmolMemError
from smolmem.numerics import CpuReport, choose_path
from smolmem.training.policy_args import policy_args, train_args


@dataclass(frozen=True)
class Preset:
    """A named training setting: SmolMemConfig fields and lerobot-train's own options, as typed values."""

    policy: dict[str, object]
    train: dict[str, object] = field(default_factory=dict)

    def args(self) -> list[str]:
        return [*policy_args(**self.policy), *train_args(**self.train)]


PRESETS: dict[str, Preset] = {
    # The CPU recipe the demo trains, measured on a 2-core machine (notes/results-history.md): nano at 128 px (the
    # stride-16 8x8 grid), 2 language-model layers, frozen connector with cached prefixes, bf16 autocast where
    # the CPU has native bf16 and fp32 elsewhere (`preset_args` adds it; smolmem.numerics),
    # groups of 5 frames 25 apart (a 100-frame span: every frame of a CueRecall demonstration after the
    # release still has the cue in its group), a 50-action chunk every 25 steps with a memory write at each
    # (matching the training groups).
    "nano-cpu": Preset(
        policy={"backbone": "nano", "image_size": 128, "vlm_layers": 2, "memory_group_size": 5,
                "memory_group_stride": 25, "n_action_steps": 25, "observe_every": 25, "cache_vision_features": True,
                "freeze_connector": True, "inference_dtype": "auto", "optimizer_lr": 4e-4,
                "scheduler_decay_lr": 4e-5},
        train={"num_workers": 1}),
    # The full-size backbone on one consumer GPU: SmolVLM2-500M frozen, 16 of 32 layers, 512 px, bf16 autocast,
    # state projection frozen too, so no gradient flows back through the frozen language model and its
    # activations are not kept: ~6.6 GiB instead of ~10.5 GiB at batch 8 x group 8
    # (benchmarks/gpu_train_memory.py; docs/policy.md). On a 12 GB+ card --policy.freeze_connector=false trains it.
    "smolvlm2-gpu": Preset(
        policy={"backbone": "smolvlm2", "image_size": 512, "use_amp": True, "freeze_connector": True},
        train={"batch_size": 8, "num_workers": 4}),
}


CPU_PRESETS = ("nano-cpu",)  # their training autocast follows the CPU's numeric path


def preset_args(name: str | None, cpu: CpuReport | None = None) -> list[str]:
    """The preset's arguments; a CPU preset trains under bf16 autocast only on a CPU with native bf16
    (`cpu`: this machine's report by default)."""
    if name is None:
        return []
    if name not in PRESETS:
        raise SmolMemError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    args = PRESETS[name].args()
    if name in CPU_PRESETS:
        args += policy_args(use_amp=choose_path(cpu).bf16)
    return args
