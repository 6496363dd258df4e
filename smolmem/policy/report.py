"""Parameter and FLOP tables of a SmolMem policy, per part (what `smolmem info policy` prints)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from smolmem.policy.configuration_smolmem import SmolMemConfig

SMOLVLA_PARAMS = 450.0e6  # LeRobot's SmolVLA (lerobot/smolvla_base), lm_head included

PARTS = {  # table row -> module path prefixes inside the policy
    "vision encoder (frozen)": ("model.backbone.vision.",),
    "connector": ("model.backbone.connector.", "model.backbone.frozen_connector."),
    "language model, kept layers (frozen)": ("model.backbone.lm.layers.", "model.backbone.lm.norm.",
                                             "model.backbone.lm.rotary_emb."),
    "token embeddings (frozen)": ("model.backbone.lm.embed_tokens.",),
    "state projection": ("model.state_proj.",),
    "action expert": ("model.expert.",),
    "memory (PCMB)": ("model.per_in.", "model.cog_in.", "model.per_memory.", "model.cog_memory."),
    "world model (frozen in stage 2)": ("model.world_model.",),
    "imagination fusion": ("model.imagination.",),
}


@dataclass
class Row:
    part: str
    params: int
    gflops: float


def policy_config(backbone: str, cameras: int = 2, image_size: int | None = None, state_dim: int = 6,
                  action_dim: int = 6, **kw) -> SmolMemConfig:
    size = image_size or (512 if backbone == "smolvlm2" else 256)
    cfg = SmolMemConfig(backbone=backbone, image_size=size, device="cpu", push_to_hub=False, **kw)
    cfg.input_features = {f"observation.images.cam{i}": PolicyFeature(FeatureType.VISUAL, (3, size, size))
                          for i in range(cameras)}
    cfg.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (state_dim,))
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (action_dim,))}
    return cfg


def example_batch(policy, words: int = 11) -> dict[str, torch.Tensor]:
    from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

    size = policy.config.image_size
    batch = {k: torch.rand(1, 3, size, size) for k in policy.camera_keys}
    batch["observation.state"] = torch.zeros(1, policy.state_dim)
    vocab = policy.model.backbone.lm.embed_tokens.num_embeddings
    batch[OBS_LANGUAGE_TOKENS] = torch.randint(3, min(1000, vocab), (1, words))
    batch[OBS_LANGUAGE_ATTENTION_MASK] = torch.ones(1, words, dtype=torch.long)
    return batch


def training_batch(policy, batch_size: int, words: int = 12) -> dict[str, torch.Tensor]:
    """A random training batch shaped as LeRobot's data-loader gives it (memory groups, action chunk, indices)."""
    from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

    cfg, b = policy.config, batch_size
    g, n, size = len(cfg.group_offsets), len(cfg.action_delta_indices), cfg.image_size
    batch = {k: torch.rand(b, g, 3, size, size) for k in policy.camera_keys}
    batch |= {"observation.state": torch.randn(b, g, policy.state_dim), "action": torch.randn(b, n, policy.action_dim),
              "action_is_pad": torch.zeros(b, n, dtype=torch.bool), "frame_index": torch.full((b,), 100),
              "index": torch.arange(b) * 1000 + 100,
              OBS_LANGUAGE_TOKENS: torch.randint(3, 1000, (b, words)),
              OBS_LANGUAGE_ATTENTION_MASK: torch.ones(b, words, dtype=torch.bool)}
    return batch


def part_of(name: str) -> str:
    for part, prefixes in PARTS.items():
        if name.startswith(prefixes):
            return part
    return "other"


def _gflop(fn) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    fast = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)  # the fused encoder-layer kernel is invisible to the counter
    try:
        with counter, torch.no_grad():
            fn()
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
    return counter.get_total_flops() / 1e9


def full_bank(policy, batch_size: int = 1):
    """A bank at capacity (random entries), so retrieval and consolidation cost what they cost mid-episode."""
    from smolmem.policy.memory import BankState

    cfg, m = policy.config, policy.model
    n = m.num_tokens
    length = cfg.memory_capacity
    entries = {}
    if hasattr(m, "per_memory"):
        entries["per"] = torch.randn(batch_size, length, n, cfg.memory_dim)
    if hasattr(m, "cog_memory"):
        entries["cog"] = torch.randn(batch_size, length, 1, cfg.memory_dim)
    times = torch.arange(length, dtype=torch.float32).expand(batch_size, length).clone()
    return BankState(entries=entries, times=times)


def tables(policy) -> list[Row]:
    """Parameters per part, and GFLOP per part for one fresh chunk with a full memory bank (torch's FLOP counter)."""
    params: dict[str, int] = {}
    for name, p in policy.named_parameters():
        params[part_of(name)] = params.get(part_of(name), 0) + p.numel()
    policy.eval()
    policy.reset()
    m, bb = policy.model, policy.model.backbone
    images, cam_mask, state, ids, lang_mask = policy.inputs(example_batch(policy))
    flat = images.flatten(0, 2)
    with torch.no_grad():
        feats = bb.vision_features(flat).reshape(1, len(policy.camera_keys), -1, bb.feature_dim)
        enc = bb.encode(images[:, 0], cam_mask, m.state_proj(state[:, 0]), ids, lang_mask, features=feats)
    flops = {
        "vision encoder (frozen)": _gflop(lambda: bb.vision_features(flat)),
        "connector": _gflop(lambda: bb.connector(feats)),
        "state projection": _gflop(lambda: m.state_proj(state[:, 0])),
    }
    lm_total = _gflop(lambda: bb.encode(images[:, 0], cam_mask, m.state_proj(state[:, 0]), ids, lang_mask, features=feats))
    flops["language model, kept layers (frozen)"] = lm_total - flops["connector"]
    bank = full_bank(policy)
    t = torch.tensor([float(policy.config.memory_capacity)])
    step_total = _gflop(lambda: m.memory_step(enc, bank, t))
    if policy.config.use_world_model:
        tokens = feats.flatten(1, 2)
        flops["world model (frozen in stage 2)"] = _gflop(lambda: m.world_model(tokens))
        per = torch.randn(1, m.num_tokens, policy.config.memory_dim)
        with torch.no_grad():
            imagined = m.world_model(tokens)
        flops["imagination fusion"] = _gflop(lambda: m.imagination(per, imagined))
    flops["memory (PCMB)"] = step_total - flops.get("world model (frozen in stage 2)", 0) - flops.get(
        "imagination fusion", 0)
    with torch.no_grad():
        extra, extra_mask, _ = m.memory_step(enc, bank, t)

    def expert_chunk():
        ctx = m.context(enc, extra, extra_mask)
        m.sample_actions(ctx, 1, policy.action_dim, images.device)

    flops["action expert"] = _gflop(expert_chunk)
    return [Row(part, params.get(part, 0), max(0.0, flops.get(part, 0.0))) for part in [*PARTS, "other"]
            if params.get(part, 0) or flops.get(part, 0.0)]


def format_tables(rows: list[Row]) -> str:
    total_p = sum(r.params for r in rows)
    extra = sum(r.params for r in rows if r.part.startswith(("memory", "world model", "imagination")))
    lines = [f"{'part':40s} {'params (M)':>11s} {'GFLOP/chunk':>12s}"]
    lines += [f"{r.part:40s} {r.params / 1e6:11.2f} {r.gflops:12.2f}" for r in rows]
    lines.append(f"{'total':40s} {total_p / 1e6:11.2f} {sum(r.gflops for r in rows):12.2f}")
    extra_f = sum(r.gflops for r in rows if r.part.startswith(("memory", "world model", "imagination")))
    total_f = sum(r.gflops for r in rows)
    lines.append(f"memory + world model: {extra / 1e6:.2f} M params ({100 * extra / max(1, total_p - extra):.1f}% on top), "
                 f"{extra_f:.2f} GFLOP ({100 * extra_f / max(1e-9, total_f - extra_f):.1f}% on top of a chunk)")
    lines.append(f"total parameters vs SmolVLA's 450 M: {100 * (total_p / SMOLVLA_PARAMS - 1):+.1f}%")
    return "\n".join(lines)
