"""A LeRobot policy checkpoint as smolmem reads it: its config (with a clear error when a folder or Hub id is
not one), whether it carries its own layout perception, and the memory gate of a loaded SmolMem policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError

HUB_OPTIONS = ("revision", "local_files_only", "token", "cache_dir")  # of `from_pretrained`, passed to the Hub


def read_policy_config(path: str | Path, **hub_options):
    """A checkpoint's LeRobot config (any policy type), with a clear error when the folder or Hub id is not one.
    `hub_options`: those of `from_pretrained` named in HUB_OPTIONS; others are ignored."""
    import lerobot.policies  # noqa: F401  (registers LeRobot's own policy types: act, diffusion, smolvla, ...)
    from lerobot.configs.policies import PreTrainedConfig

    import smolmem.policy  # noqa: F401  (registers --policy.type=smolmem)

    try:
        return PreTrainedConfig.from_pretrained(path, **{k: v for k, v in hub_options.items() if k in HUB_OPTIONS})
    except Exception as err:  # a missing folder, an offline Hub, an unknown or mismatching type
        raise SmolMemError(f"cannot read a LeRobot policy checkpoint at {str(path)!r} ({type(err).__name__}: "
                           f"{str(err).splitlines()[0][:200] if str(err) else ''}); pass a pretrained_model folder "
                           "or a Hub model id") from err


def load_policy_config(path: str):
    """The checkpoint's LeRobot config, ready for LeRobot's `make_policy` (its pretrained_path set)."""
    cfg = read_policy_config(path)
    cfg.pretrained_path = Path(path) if Path(path).exists() else path
    return cfg


def perceives_layout(policy_cfg) -> bool:
    """A checkpoint that carries its own layout perception: it reads pixels only, no environment state."""
    return bool(getattr(policy_cfg, "layout_perception", None))


def memory_gate(policy) -> float | None:
    """Mean memory gate of the policy's last memory read (None when the policy has no gated memory)."""
    model = getattr(policy, "model", None)
    gates = []
    for name in ("per_memory", "cog_memory"):
        stream = getattr(model, name, None)
        gate = getattr(getattr(stream, "fusion", None), "last_gate", None)
        if gate is not None:
            gates.append(float(gate.float().mean()))
    return float(np.mean(gates)) if gates else None


def has_memory(policy) -> bool:
    model = getattr(policy, "model", None)
    return any(hasattr(model, name) for name in ("per_memory", "cog_memory"))
