"""Frozen, layer-skipped vision-language backbones behind one interface.

Every backbone turns images, the state token and instruction tokens into a prefix and returns what the
rest of the policy needs: the prefix keys/values of each kept language-model layer (for the action
expert's cross-attention), 64 visual tokens per camera frame (the perceptual stream and the world
model's distillation targets) and one cognitive token (the hidden state of the last instruction
token, which has seen the images and the instruction). Prefix order: images, state, instruction.
CNN features do not say where in the image a token sits; with `vision_positions` nano and tiny feed the
connector each token's grid cell as well (`grid_positions`).

- `tiny`: random weights, for unit tests.
- `nano`: EfficientNet-Lite0 (ImageNet) whose 8x8 grid at 256 px gives 64 tokens, and SmolLM2-135M-
  Instruct cut to its first 15 of 30 layers, with its real tokenizer; both install offline from PyPI.
- `smolvlm2`: SmolVLM2-500M-Video-Instruct through transformers (`backbone_smolvlm2.py`).
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

logger = logging.getLogger(__name__)

TOKENS_PER_FRAME = 64


@dataclass
class PrefixEncoding:
    layer_kv: list[tuple[Tensor, Tensor]]  # per kept LM layer: (B, kv_heads, T, head_dim) keys and values
    prefix_mask: Tensor  # (B, T) True where a prefix position is real
    visual_features: Tensor  # (B, C, 64, feature_dim): frozen vision features (world-model targets)
    camera_mask: Tensor  # (B, C) True where the camera was present
    cognitive: Tensor  # (B, hidden)
    imagined: Tensor | None = None  # (B, C*64, feature_dim): the frozen world model's tokens, when cached
    fine_features: Tensor | None = None  # (B, C, side*side, fine_dim): a finer frozen grid, for the spatial readout
    env_state: Tensor | None = None  # (B, E): the sim's privileged state, from the batch (never cached)


def grid_positions(side: int = 8, frequencies: int = 4) -> Tensor:
    """(side * side, 4 * frequencies): sines and cosines of each token's column and row, in raster order."""
    coords = torch.linspace(-1.0, 1.0, side)
    angles = coords[:, None] * (torch.pi / 2 * 2.0 ** torch.arange(frequencies))[None]  # (side, F)
    per_axis = torch.cat([angles.sin(), angles.cos()], dim=1)  # (side, 2F)
    rows = per_axis[:, None].expand(side, side, -1)
    cols = per_axis[None, :].expand(side, side, -1)
    return torch.cat([cols, rows], dim=-1).reshape(side * side, -1)


def prefix_pass(lm: nn.Module, embeds: Tensor, mask: Tensor, last: Tensor) -> tuple[list[tuple[Tensor, Tensor]], Tensor]:
    """Every kept layer's prefix keys/values (B, kv_heads, T, head_dim) and the final hidden state of position
    `last` of each row (B, hidden), for a Llama decoder.

    The expert reads only keys and values, so the top layer needs its K/V projections over the prefix and its
    whole computation (attention, MLP) for one token, the cognitive one: for the CPU preset's 2 kept layers that
    is about 45% less language-model compute than the plain forward. Equal to `lm(...)` up to float rounding.
    Other decoders take the plain forward.
    """
    from transformers import LlamaModel

    if not isinstance(lm, LlamaModel) or lm.config.num_hidden_layers < 1:
        out = lm(inputs_embeds=embeds, attention_mask=mask.long(), use_cache=True)
        cache = out.past_key_values
        return ([(layer.keys, layer.values) for layer in cache.layers[:lm.config.num_hidden_layers]],
                out.last_hidden_state[torch.arange(embeds.shape[0], device=embeds.device), last])
    from transformers.cache_utils import DynamicCache
    from transformers.masking_utils import create_causal_mask
    from transformers.models.llama.modeling_llama import apply_rotary_pos_emb

    b, t, _ = embeds.shape
    cache = DynamicCache(config=lm.config)
    positions = torch.arange(t, device=embeds.device)[None]
    causal = create_causal_mask(config=lm.config, inputs_embeds=embeds, attention_mask=mask.long(),
                                past_key_values=cache, position_ids=positions)
    cos, sin = lm.rotary_emb(embeds, position_ids=positions)
    layers = lm.layers[:lm.config.num_hidden_layers]
    h = embeds
    for layer in layers[:-1]:
        h = layer(h, attention_mask=causal, position_embeddings=(cos, sin), position_ids=positions,
                  past_key_values=cache, use_cache=True)
    layer_kv = [(cache.layers[i].keys, cache.layers[i].values) for i in range(len(layers) - 1)]
    top = layers[-1]
    attn = top.self_attn
    x = top.input_layernorm(h)
    k = attn.k_proj(x).view(b, t, -1, attn.head_dim).transpose(1, 2)
    v = attn.v_proj(x).view(b, t, -1, attn.head_dim).transpose(1, 2)
    _, k = apply_rotary_pos_emb(k, k, cos, sin)
    layer_kv.append((k, v))
    rows = torch.arange(b, device=embeds.device)
    q = attn.q_proj(x[rows, last][:, None]).view(b, 1, -1, attn.head_dim).transpose(1, 2)
    q, _ = apply_rotary_pos_emb(q, q, cos[0, last][:, None], sin[0, last][:, None])
    seen = mask.bool() & (torch.arange(t, device=embeds.device)[None] <= last[:, None])  # causal, no padding
    o = F.scaled_dot_product_attention(q, k, v, attn_mask=seen[:, None, None], scale=attn.scaling,
                                       enable_gqa=True)
    h_last = h[rows, last] + attn.o_proj(o.transpose(1, 2).reshape(b, -1))
    h_last = h_last + top.mlp(top.post_attention_layernorm(h_last))
    return layer_kv, lm.norm(h_last)


class Backbone(nn.Module, abc.ABC):
    """Shared prefix logic; subclasses provide `vision_features`, `connector`, `lm` and `tokenizer`."""

    feature_dim: int
    lm: nn.Module
    position_dim: int = 0  # > 0: the connector also sees where each token sits (`grid_positions`)
    fine_side: int = 0  # > 0: `encode` also returns the vision tower's finer (fine_side x fine_side) grid
    fine_dim: int = 0

    def _add_grid_positions(self, enabled: bool) -> None:
        """CNN features carry no explicit position (SigLIP's do): give the connector each token's grid cell."""
        positions = grid_positions() if enabled else torch.zeros(TOKENS_PER_FRAME, 0)
        self.position_dim = positions.shape[1]
        self.register_buffer("token_positions", positions, persistent=False)

    @property
    def hidden(self) -> int:
        return self.lm.config.hidden_size

    @property
    def num_layers(self) -> int:
        return len(self.lm.layers)

    @property
    def kv_heads(self) -> int:
        return self.lm.config.num_key_value_heads

    @property
    def head_dim(self) -> int:
        cfg = self.lm.config
        return getattr(cfg, "head_dim", None) or cfg.hidden_size // cfg.num_attention_heads

    @property
    def heads(self) -> int:
        return self.lm.config.num_attention_heads

    @abc.abstractmethod
    def vision_features(self, images: Tensor) -> Tensor:
        """(N, 3, H, W) in [0, 1] -> (N, 64, feature_dim), frozen."""

    def fine_grid(self, images: Tensor) -> Tensor:
        """(N, 3, H, W) in [0, 1] -> (N, fine_side**2, fine_dim), frozen; only backbones with `fine_side`."""
        raise ValueError(f"the {type(self).__name__} has no finer grid: --policy.spatial_stride=8 needs "
                         "--policy.backbone=nano --policy.image_size=128")

    def _fine_features(self, images: Tensor, b: int, c: int) -> Tensor | None:
        if not self.fine_side:
            return None
        with torch.no_grad():
            return self.fine_grid(images.flatten(0, 1).to(self.vision_dtype)).float().reshape(b, c, -1, self.fine_dim)

    def _connector_dtype(self) -> torch.dtype:
        params = list(self.connector.parameters())
        return params[0].dtype if params else torch.float32

    def embed_language(self, ids: Tensor) -> Tensor:
        return self.lm.embed_tokens(ids)

    def freeze(self) -> None:
        for module in self.frozen_modules():
            module.requires_grad_(False)
            module.eval()

    def frozen_modules(self) -> list[nn.Module]:
        return [self.lm]

    def train(self, mode: bool = True):
        super().train(mode)
        for module in self.frozen_modules():
            module.eval()  # frozen parts stay in eval mode (dropout, batch norm)
        return self

    def encode(self, images: Tensor, camera_mask: Tensor, state_token: Tensor, lang_ids: Tensor,
               lang_mask: Tensor, features: Tensor | None = None) -> PrefixEncoding:
        """images (B, C, 3, H, W) in [0, 1]; state_token (B, hidden); lang (B, L). `features` skips the vision tower."""
        b, c = camera_mask.shape
        fine = None
        if features is None:
            with torch.no_grad():
                if self.fine_side:  # both grids in one pass through the tower
                    features, fine = self._both_grids(images.flatten(0, 1).to(self.vision_dtype))
                    fine = fine.float().reshape(b, c, -1, self.fine_dim)
                else:
                    features = self.vision_features(images.flatten(0, 1).to(self.vision_dtype))
                features = features.float().reshape(b, c, TOKENS_PER_FRAME, -1)
        else:
            fine = self._fine_features(images, b, c)
        connector_in = features
        if self.position_dim:
            positions = self.token_positions.to(features.dtype).expand(b, c, -1, -1)
            connector_in = torch.cat([features, positions], dim=-1)
        tokens = self.connector(connector_in.to(self._connector_dtype()))
        lang = self.embed_language(lang_ids)
        embeds = torch.cat([tokens.flatten(1, 2), state_token[:, None], lang], dim=1)
        vis_mask = camera_mask[:, :, None].expand(b, c, TOKENS_PER_FRAME).reshape(b, -1)
        mask = torch.cat([vis_mask, torch.ones(b, 1, dtype=torch.bool, device=embeds.device), lang_mask.bool()], 1)
        last = c * TOKENS_PER_FRAME + lang_mask.long().sum(1)  # last instruction token (or the state token)
        layer_kv, cognitive = prefix_pass(self.lm, embeds.to(self.lm_dtype), mask, last)
        return PrefixEncoding(layer_kv, mask, features, camera_mask, cognitive.float(), fine_features=fine)

    def _both_grids(self, images: Tensor) -> tuple[Tensor, Tensor]:
        return self.vision_features(images), self.fine_grid(images)

    @property
    def lm_dtype(self) -> torch.dtype:
        return next(self.lm.parameters()).dtype

    @property
    def vision_dtype(self) -> torch.dtype:
        return next(self.vision.parameters()).dtype


def _cut_layers(lm: nn.Module, keep: int) -> None:
    """Keep the first `keep` decoder layers (SmolVLA keeps L/2)."""
    lm.layers = lm.layers[:keep]
    lm.config.num_hidden_layers = keep
    if hasattr(lm.config, "layer_types") and lm.config.layer_types:
        lm.config.layer_types = lm.config.layer_types[:keep]


class TinyBackbone(Backbone):
    """Random weights at toy size: the same interface for unit tests (not for real training)."""

    VOCAB = 256 + 4  # bytes + pad/bos/eos/unk

    def __init__(self, vlm_layers: int = 4, hidden: int = 64, vision_positions: bool = False,
                 fine_grid: bool = False):
        super().__init__()
        from transformers import LlamaConfig, LlamaModel

        self.feature_dim = 32
        if fine_grid:
            self.fine_side, self.fine_dim = 16, 16
        self.vision = nn.Sequential(
            nn.Conv2d(3, 16, 4, stride=4), nn.GELU(), nn.Conv2d(16, self.feature_dim, 2, stride=2), nn.GELU(),
            nn.AdaptiveAvgPool2d(8),
        )
        cfg = LlamaConfig(hidden_size=hidden, num_hidden_layers=vlm_layers, num_attention_heads=4, num_key_value_heads=2,
                          intermediate_size=2 * hidden, vocab_size=self.VOCAB, max_position_embeddings=1024)
        self.lm = LlamaModel(cfg)
        _cut_layers(self.lm, max(1, vlm_layers // 2))
        self._add_grid_positions(vision_positions)
        self.connector = nn.Linear(self.feature_dim + self.position_dim, hidden)
        self.freeze()

    def frozen_modules(self) -> list[nn.Module]:
        return [self.lm, self.vision]

    def vision_features(self, images: Tensor) -> Tensor:
        return self.vision(images * 2 - 1).flatten(2).transpose(1, 2)

    def fine_grid(self, images: Tensor) -> Tensor:
        return F.adaptive_avg_pool2d(self.vision[:2](images * 2 - 1), self.fine_side).flatten(2).transpose(1, 2)


class NanoBackbone(Backbone):
    """EfficientNet-Lite0 + SmolLM2-135M-Instruct (first 15 of 30 layers), both pretrained and offline.

    At 256 px the 8x8 grid is the network's last (stride-32, 1280-channel) feature map; the 128 px CPU
    mode takes the stride-16 grid (8x8, 112 channels) and skips the last stages: 64 tokens either way,
    about 8x less vision compute.
    """

    STRIDE16_BLOCKS = 11  # blocks up to the last one at stride 16 (112 channels)
    STRIDE8_BLOCKS = 5  # blocks up to the last one at stride 8 (40 channels; 16x16 at 128 px)

    def __init__(self, vlm_layers: int | None = None, image_size: int = 256, vision_positions: bool = False,
                 fine_grid: bool = False):
        super().__init__()
        from smolmem.policy.nano_parts import load_efficientnet_lite0, load_smollm2

        if image_size not in (128, 256):
            raise ValueError(f"the nano backbone takes --policy.image_size 256 (default) or 128 (CPU mode), "
                             f"got {image_size}")
        if fine_grid and image_size != 128:
            raise ValueError("--policy.spatial_stride=8 (the stride-8 grid) needs --policy.image_size=128")
        self.image_size = image_size
        if fine_grid:
            self.fine_side, self.fine_dim = image_size // 8, 40
        self.vision = load_efficientnet_lite0().to(memory_format=torch.channels_last)  # faster depthwise convs on CPU
        self.feature_dim = 1280 if image_size == 256 else 112
        lm = load_smollm2()
        _cut_layers(lm, vlm_layers or lm.config.num_hidden_layers // 2)
        self.lm = lm
        self._add_grid_positions(vision_positions)
        self.connector = nn.Sequential(nn.Linear(self.feature_dim + self.position_dim, self.hidden), nn.GELU(),
                                       nn.Linear(self.hidden, self.hidden))
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)
        self.freeze()

    def frozen_modules(self) -> list[nn.Module]:
        return [self.lm, self.vision]

    def _normalised(self, images: Tensor) -> Tensor:
        size = self.image_size
        if images.shape[-1] != size or images.shape[-2] != size:
            images = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False)
        return ((images - self.mean.to(images.dtype)) / self.std.to(images.dtype)).contiguous(
            memory_format=torch.channels_last)

    def _stem(self, images: Tensor) -> Tensor:
        net = self.vision
        return net._swish(net._bn0(net._conv_stem(self._normalised(images))))

    def _blocks(self, x: Tensor, start: int, stop: int) -> Tensor:
        net = self.vision
        rate = net._global_params.drop_connect_rate or 0.0
        for idx in range(start, stop):
            x = net._blocks[idx](x, drop_connect_rate=rate * idx / len(net._blocks) if rate else None)
        return x

    @staticmethod
    def _tokens(x: Tensor) -> Tensor:
        return x.flatten(2).transpose(1, 2).contiguous()

    def vision_features(self, images: Tensor) -> Tensor:
        if self.image_size == 256:
            return self._tokens(self.vision.extract_features(self._normalised(images)))  # (N, 64, 1280)
        return self._tokens(self._blocks(self._stem(images), 0, self.STRIDE16_BLOCKS))  # (N, 64, 112)

    def fine_grid(self, images: Tensor) -> Tensor:
        return self._tokens(self._blocks(self._stem(images), 0, self.STRIDE8_BLOCKS))  # (N, 256, 40)

    def _both_grids(self, images: Tensor) -> tuple[Tensor, Tensor]:
        fine = self._blocks(self._stem(images), 0, self.STRIDE8_BLOCKS)
        return self._tokens(self._blocks(fine, self.STRIDE8_BLOCKS, self.STRIDE16_BLOCKS)), self._tokens(fine)
