"""A LeRobot policy checkpoint as smolmem reads it: its config (with a clear error when a folder or Hub id is
not one), whether it carries its own layout perception, and the memory gate of a loaded SmolMem policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smolmem.errors import SmolMemError


def load_policy_config(path: str):
    """The checkpoint's LeRobot config, with a clear error when it is not one."""
    import lerobot.policies  # noqa: F401  (registers LeRobot's own policy types: act, diffusion, smolvla, ...)
    from lerobot.configs.policies import PreTrainedConfig

    import smolmem.policy  # noqa: F401  (registers --policy.type=smolmem)

    try:
        cfg = PreTrainedConfig.from_pretrained(path)
    except Exception as err:  # a missing folder, an offline Hub, an unknown type
        raise SmolMemError(f"cannot read a LeRobot policy checkpoint at {path!r} ({type(err).__name__}: "
                           f"{str(err).splitlines()[0][:200] if str(err) else ''}); pass a pretrained_model folder "
                           "or a Hub model id") from err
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
