"""`SmolMemModel`, the network: backbone prefix, memory streams, world-model imagination and the flow-matching
action expert. `SmolMemPolicy` (modeling_smolmem.py) wraps it with LeRobot's interface and episode state."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from lerobot.policies.common.flow_matching import euler_integrate, sample_noise, sample_time_beta
from torch import Tensor, nn

from smolmem.policy.backbone import TOKENS_PER_FRAME, Backbone, NanoBackbone, PrefixEncoding, TinyBackbone
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.expert import ActionExpert, ExpertShape
from smolmem.policy.memory import BankState, MemoryStream, append_and_consolidate
from smolmem.policy.readout import SpatialReadout
from smolmem.policy.world_model import ImaginationFusion, LatentWorldModel


def make_backbone(config: SmolMemConfig) -> Backbone:
    if config.backbone == "tiny":
        return TinyBackbone(vlm_layers=2 * config.vlm_layers if config.vlm_layers else 4,
                            vision_positions=config.vision_positions, fine_grid=config.spatial_stride == 8)
    if config.backbone == "nano":
        return NanoBackbone(config.vlm_layers, config.image_size, config.vision_positions,
                            fine_grid=config.spatial_stride == 8)
    if config.spatial_stride == 8:
        raise ValueError("--policy.spatial_stride=8 needs --policy.backbone=nano (its 128-px stride-8 grid); "
                         "smolvlm2's 64 tokens per frame are its only grid")
    from smolmem.policy.backbone_smolvlm2 import SmolVLM2Backbone

    return SmolVLM2Backbone(config.vlm_model_name, config.vlm_layers, config.image_size, config.load_vlm_weights)


def expert_intermediate_size(width: int, multiple: int = 256) -> int:
    """SmolVLA's rule: 2/3 * 4 * width, rounded up to a multiple of 256."""
    size = int(2 * (4 * width) / 3)
    return multiple * ((size + multiple - 1) // multiple)


def perceptual_mask(camera_mask: Tensor) -> Tensor:
    """(B, C) camera mask -> (B, C*64) mask of the frame's visual tokens."""
    return camera_mask[:, :, None].expand(-1, -1, TOKENS_PER_FRAME).reshape(camera_mask.shape[0], -1)


def select_frames(enc: PrefixEncoding, idx: Tensor | slice) -> PrefixEncoding:
    """The rows `idx` of every tensor of a prefix encoding."""
    return PrefixEncoding([(k[idx], v[idx]) for k, v in enc.layer_kv], enc.prefix_mask[idx], enc.visual_features[idx],
                          enc.camera_mask[idx], enc.cognitive[idx],
                          None if enc.imagined is None else enc.imagined[idx],
                          None if enc.fine_features is None else enc.fine_features[idx],
                          None if enc.env_state is None else enc.env_state[idx])


class SmolMemModel(nn.Module):
    """The network; `SmolMemPolicy` wraps it with LeRobot's interface, batching and episode state."""

    def __init__(self, config: SmolMemConfig, state_dim: int, action_dim: int, num_cameras: int):
        super().__init__()
        self.config = config
        self.backbone = make_backbone(config)
        bb = self.backbone
        self.state_proj = nn.Linear(state_dim, bb.hidden)
        self.num_tokens = num_cameras * TOKENS_PER_FRAME
        self._build_streams(bb.feature_dim, bb.hidden)
        d = config.memory_dim
        width = int(bb.hidden * config.expert_width_multiplier)
        shape = ExpertShape(width=width, layers=bb.num_layers, heads=bb.heads, kv_heads=bb.kv_heads,
                            head_dim=bb.head_dim, ffn=expert_intermediate_size(width),
                            context_kv_dim=bb.kv_heads * bb.head_dim, extra_dim=d,
                            self_attn_every=config.self_attn_every_n_layers,
                            prefix_self_attn=config.prefix_self_attn)
        self.expert = ActionExpert(shape, action_dim, config.chunk_size)
        self.noise_dim = action_dim  # the width of the noise a chunk is integrated from
        if config.spatial_keypoints:  # built last: the other parts keep their seeded initialisation
            fine = config.spatial_stride == 8
            self.readout = SpatialReadout(bb.fine_dim if fine else bb.feature_dim, bb.kv_heads * bb.head_dim, d,
                                          num_cameras, config.spatial_keypoints, side=bb.fine_side if fine else 8,
                                          fine=fine)
        if config.use_environment_state:  # built last too
            self.env_state_in = nn.Sequential(nn.Linear(config.env_state_feature.shape[0], d), nn.GELU(),
                                              nn.Linear(d, d))

    def _build_streams(self, feature_dim: int, hidden: int) -> None:
        """The perceptual/cognitive streams, memory and world model, read from the backbone's frame tokens."""
        config, d = self.config, self.config.memory_dim
        # perceptual/cognitive tokens reach the expert
        self.streams = config.memory_on or config.use_world_model or config.keep_streams
        self.uses_extra = self.streams or config.spatial_keypoints > 0 or config.use_environment_state
        if self.streams:
            self.per_in = nn.Linear(feature_dim, d)
            self.cog_in = nn.Linear(hidden, d)
        if config.use_memory and config.perceptual_memory:
            self.per_memory = MemoryStream(d, config.memory_heads, config.memory_layers, config.memory_fusion,
                                           config.timestep_encoding)
        if config.use_memory and config.cognitive_memory:
            self.cog_memory = MemoryStream(d, config.memory_heads, config.memory_layers, config.memory_fusion,
                                           config.timestep_encoding)
        if config.use_world_model:
            self.world_model = LatentWorldModel(feature_dim, self.num_tokens, config.world_model_dim,
                                                config.world_model_layers, horizon=config.world_model_horizon)
            self.imagination = ImaginationFusion(feature_dim, d, config.memory_heads, config.memory_fusion)

    def encode(self, images: Tensor, camera_mask: Tensor, state: Tensor, lang_ids: Tensor, lang_mask: Tensor,
               features: Tensor | None = None) -> PrefixEncoding:
        return self.backbone.encode(images, camera_mask, self.state_proj(state), lang_ids, lang_mask, features=features)

    def _stream_tokens(self, enc: PrefixEncoding) -> tuple[Tensor, Tensor, Tensor]:
        """The perceptual (B, C*64, d) and cognitive (B, 1, d) tokens of each frame, and the perceptual mask."""
        per = self.per_in(enc.visual_features.flatten(1, 2).float())
        return per, self.cog_in(enc.cognitive)[:, None], perceptual_mask(enc.camera_mask)

    def _extra_tokens(self, enc: PrefixEncoding, per_fused: Tensor | None, cog_fused: Tensor | None,
                      per_mask: Tensor | None) -> tuple[Tensor, Tensor]:
        """Join the imagined tokens to the perceptual stream, and the keypoints after both; the expert's extra
        tokens and their mask."""
        tokens, masks = [], []
        if self.streams:
            if self.config.use_world_model:
                imagined = enc.imagined if enc.imagined is not None else self.imagine(enc)
                per_fused = self.imagination(per_fused, imagined.float(), per_mask)
            ones = torch.ones(per_mask.shape[0], 1, dtype=torch.bool, device=per_mask.device)
            tokens += [per_fused, cog_fused]
            masks += [per_mask, ones]
        if hasattr(self, "readout"):
            keypoints, keypoint_mask, _ = self.readout(enc)
            tokens.append(keypoints)
            masks.append(keypoint_mask)
        if hasattr(self, "env_state_in"):
            tokens.append(self.env_state_in(enc.env_state.float())[:, None])
            masks.append(torch.ones(enc.env_state.shape[0], 1, dtype=torch.bool, device=enc.env_state.device))
        return torch.cat(tokens, dim=1), torch.cat(masks, dim=1)

    def memory_step(self, enc: PrefixEncoding, bank: BankState, t: Tensor
                    ) -> tuple[Tensor | None, Tensor | None, BankState]:
        """Retrieve from the bank of earlier frames, fuse, imagine; return the expert's extra tokens and the
        bank with this frame written."""
        if not self.uses_extra:
            return None, None, bank
        if not self.streams:
            return *self._extra_tokens(enc, None, None, None), bank
        cfg = self.config
        b = enc.cognitive.shape[0]
        per, cog, per_mask = self._stream_tokens(enc)
        per_fused, cog_fused = per, cog
        if hasattr(self, "per_memory"):
            per_fused = self.per_memory(per, bank.entries.get("per"), bank.times, bank.mask("per"))
        if hasattr(self, "cog_memory"):
            cog_fused = self.cog_memory(cog, bank.entries.get("cog"), bank.times, bank.mask("cog"))
        if cfg.memory_on:
            # the bank stays fp32 also when this runs under the bf16 fast path's autocast
            written = {"per": (per_fused if cfg.memory_write_fused else per).float(),
                       "cog": (cog_fused if cfg.memory_write_fused else cog).float()}
            written = {k: v for k, v in written.items() if hasattr(self, f"{k}_memory")}
            masks = {"per": per_mask, "cog": torch.ones(b, 1, dtype=torch.bool, device=per.device)}
            bank = append_and_consolidate(bank, written, t, cfg.memory_capacity, cfg.memory_consolidation,
                                          masks={k: masks[k] for k in written})
        extra, extra_mask = self._extra_tokens(enc, per_fused, cog_fused, per_mask)
        return extra, extra_mask, bank

    def reads_group_at_once(self, frames: int) -> bool:
        """Whether `memory_group` equals `frames` memory steps: the bank stores unfused tokens and holds the
        whole group without consolidating."""
        cfg = self.config
        return not cfg.memory_on or (not cfg.memory_write_fused and frames - 1 <= cfg.memory_capacity)

    def memory_group(self, enc: PrefixEncoding, times: Tensor) -> tuple[Tensor | None, Tensor | None]:
        """The extra tokens of G frames of B episodes at once (frame-major rows, times (G, B)), frame i reading the
        bank of frames 0..i-1: what G `memory_step`s give when `reads_group_at_once(G)`, in one pass."""
        if not self.uses_extra:
            return None, None
        if not self.streams:
            return self._extra_tokens(enc, None, None, None)
        g, b = times.shape
        per, cog, per_mask = self._stream_tokens(enc)
        per_fused, cog_fused = per, cog
        if hasattr(self, "per_memory"):
            per_fused = self.per_memory.read_earlier_frames(per.unflatten(0, (g, b)), times,
                                                            per_mask.unflatten(0, (g, b))).flatten(0, 1)
        if hasattr(self, "cog_memory"):
            cog_fused = self.cog_memory.read_earlier_frames(cog.unflatten(0, (g, b)), times).flatten(0, 1)
        return self._extra_tokens(enc, per_fused, cog_fused, per_mask)

    @torch.no_grad()
    def imagine(self, enc: PrefixEncoding) -> Tensor:
        """The frozen world model's tokens of the frame `world_model_horizon` steps ahead (B, C*64, feature_dim)."""
        return self.world_model(enc.visual_features.flatten(1, 2).float(), token_mask=perceptual_mask(enc.camera_mask))

    def context(self, enc: PrefixEncoding, extra: Tensor | None, extra_mask: Tensor | None):
        return self.expert.build_context(enc.layer_kv, enc.prefix_mask, extra, extra_mask)

    def flow_loss(self, ctx, actions: Tensor, pad: Tensor) -> Tensor:
        """Flow matching: t ~ Beta(1.5, 1), x_t = t*noise + (1-t)*actions, target noise - actions; masked MSE
        per sample (B,)."""
        cfg = self.config
        b = actions.shape[0]
        t = sample_time_beta(b, actions.device, alpha=cfg.time_beta_alpha, beta=cfg.time_beta_beta, scale=0.999,
                             offset=0.001)
        noise = sample_noise(actions.shape, actions.device)
        x_t = t[:, None, None] * noise + (1 - t[:, None, None]) * actions
        v = self.expert(x_t, t, ctx)
        err = F.mse_loss(v, noise - actions, reduction="none").mean(-1)
        keep = (~pad).float()
        return (err * keep).sum(1) / keep.sum(1).clamp(min=1)

    def sample_actions(self, ctx, batch_size: int, action_dim: int, device, noise: Tensor | None = None) -> Tensor:
        if noise is None:
            noise = sample_noise((batch_size, self.config.chunk_size, action_dim), device)
        return euler_integrate(lambda x, t: self.expert(x, t, ctx), noise, self.config.num_steps)
