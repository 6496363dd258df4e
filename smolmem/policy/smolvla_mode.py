"""SmolMem started from SmolVLA (`--policy.init_from`): the network in SmolVLA's exact shape, its weights loaded.

The VLM, the action expert and the state/action/time projections are LeRobot's own `VLAFlowMatching`, built
from the SmolVLA checkpoint's config and loaded with its weights, so SmolVLA's prefix (images, instruction,
then the state token; block attention), its interleaved expert and its action/time embedding are SmolVLA's
code, not a copy. SmolMem adds what SmolVLA lacks: the memory streams and the world model read the frame's 64
connector tokens per camera and the state token's final hidden state, and their tokens reach the expert
through one cross-attention from the action tokens whose tanh gate starts at 0 (`MemoryRead`). So at the
start of fine-tuning the policy is SmolVLA whether memory is on or off; the gate opens as memory helps.

This module owns: reading a SmolVLA checkpoint (config and safetensors, with errors naming what does not
fit), the flow network with its memory read, and the backbone/expert views `SmolMemPolicy` drives.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from smolmem.console import prints_to_log
from smolmem.errors import SmolMemError
from smolmem.policy.attention import attention
from smolmem.policy.backbone import TOKENS_PER_FRAME, Backbone, PrefixEncoding
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.expert import RMSNorm
from smolmem.policy.model import SmolMemModel

if TYPE_CHECKING:
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

logger = logging.getLogger(__name__)

SMOLVLA_PREFIX = "model."  # SmolVLAPolicy keeps its VLAFlowMatching as `model`
UNSUPPORTED = {"add_image_special_tokens": False, "prefix_length": -1, "adapt_to_pi_aloha": False}


def _config_file(source: str, name: str) -> Path:
    """`name` inside a checkpoint folder, or downloaded from the Hub (cached) for a Hub id."""
    folder = Path(source)
    if folder.is_dir():
        path = folder / name
        if not path.is_file():
            raise SmolMemError(f"{source} has no {name}: --policy.init_from takes a SmolVLA pretrained_model folder "
                               "(config.json and model.safetensors) or its Hub id")
        return path
    from huggingface_hub import hf_hub_download

    try:
        return Path(hf_hub_download(source, name))
    except Exception as err:  # offline, a missing repo or file
        raise SmolMemError(f"cannot read {name} of {source!r} ({type(err).__name__}: {str(err).splitlines()[0][:160]})"
                           ": --policy.init_from needs the Hugging Face Hub once (then it is cached), or a local "
                           "SmolVLA pretrained_model folder") from err


def read_smolvla_config(source: str):
    """The SmolVLA config of a checkpoint; a clear error for another policy type or a layout SmolMem cannot take."""
    import lerobot.policies  # noqa: F401  (registers LeRobot's policy types)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

    file = _config_file(source, "config.json")
    kind = json.loads(file.read_text()).get("type")
    if kind != "smolvla":
        raise SmolMemError(f"{source} is a {kind!r} policy checkpoint: --policy.init_from takes a SmolVLA one "
                           "(e.g. lerobot/smolvla_base or a folder saved by --policy.type=smolvla)")
    cfg = PreTrainedConfig.from_pretrained(str(file.parent))
    assert isinstance(cfg, SmolVLAConfig)
    for name, value in UNSUPPORTED.items():
        if getattr(cfg, name) != value:
            raise SmolMemError(f"{source} sets {name}={getattr(cfg, name)!r}; SmolMem's SmolVLA mode supports "
                               f"{name}={value!r} only (the value of lerobot/smolvla_base)")
    if "cross" not in cfg.attention_mode:
        raise SmolMemError(f"{source} uses attention_mode={cfg.attention_mode!r}; SmolMem's SmolVLA mode takes "
                           "SmolVLA's interleaved cross-attention (attention_mode='cross_attn')")
    return cfg


def read_smolvla_weights(source: str) -> dict[str, Tensor]:
    """The VLAFlowMatching weights of a SmolVLA checkpoint (safetensors, never pickle), keys without `model.`."""
    from safetensors.torch import load_file

    state = load_file(str(_config_file(source, "model.safetensors")))
    return {k[len(SMOLVLA_PREFIX):]: v for k, v in state.items() if k.startswith(SMOLVLA_PREFIX)}


def smolvla_config_of(config: SmolMemConfig):
    """The SmolVLA config a SmolMem config starts from: kept in `config.smolvla_config` once read, so a saved
    checkpoint rebuilds without the SmolVLA one. Takes SmolVLA's tokenizer, instruction length and denoising
    steps into the SmolMem config, so its processors tokenize as SmolVLA's do."""
    import draccus
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

    fresh = not config.smolvla_config
    if fresh:
        cfg = read_smolvla_config(config.init_from)
        cfg.load_vlm_weights = False  # every weight comes from the SmolVLA checkpoint
        config.smolvla_config = json.dumps(draccus.encode(cfg))
    else:
        cfg = draccus.decode(SmolVLAConfig, json.loads(config.smolvla_config))
    _take_cameras(config, cfg, warn=fresh)
    cfg.chunk_size = config.chunk_size  # SmolVLA's weights do not depend on it
    cfg.device = config.device
    config.backbone = "smolvlm2"
    config.vlm_model_name = cfg.vlm_model_name
    config.tokenizer_max_length = cfg.tokenizer_max_length
    config.num_steps = cfg.num_steps
    return cfg


def _take_cameras(config: SmolMemConfig, smolvla: SmolVLAConfig, warn: bool) -> None:
    """Put the dataset's cameras in the SmolVLA's slots: its camera order is the prefix order its pretraining saw
    (`observation.images.camera1..3` for lerobot/smolvla_base). A fresh policy keeps the dataset's camera names
    (lerobot-train applies no rename map to one); names that are the SmolVLA's take its order, others take its
    slots in the dataset's order, with a warning (`warn`: when training starts) that says how to rename them."""
    from lerobot.configs import FeatureType

    own = [k for k, f in config.input_features.items() if f.type is FeatureType.VISUAL]
    theirs = list(smolvla.image_features)
    if not theirs:
        return
    if set(own) <= set(theirs):
        cams = {k: config.input_features[k] for k in theirs if k in own}
        rest = {k: f for k, f in config.input_features.items() if k not in cams}
        config.input_features = {**cams, **rest}
        return
    if not warn:  # a saved checkpoint: its cameras were placed when it was trained
        return
    slots = ", ".join(f"{a} -> {b}" for a, b in zip(own, theirs, strict=False))
    logger.warning("the dataset's cameras are not named as the SmolVLA's (%s); they take its camera slots in the "
                   "dataset's order: %s. To put each where its pretraining saw it, rename them first (smolmem "
                   "curate cameras --style smolvla, or lerobot-edit-dataset)", ", ".join(theirs), slots)


class MemoryRead(nn.Module):
    """Cross-attention from the action tokens to the memory/imagination tokens, added through tanh(gate) with
    the gate at 0 (Flamingo's gated cross-attention): adds nothing until training opens it."""

    def __init__(self, width: int, extra_dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm = RMSNorm(width)
        self.q = nn.Linear(width, width, bias=False)
        self.k, self.v = nn.Linear(extra_dim, width, bias=False), nn.Linear(extra_dim, width, bias=False)
        self.o = nn.Linear(width, width, bias=False)
        self.gate = nn.Parameter(torch.zeros(1))

    def forward(self, x: Tensor, tokens: Tensor, mask: Tensor) -> Tensor:
        b, n, w = x.shape

        def split(t: Tensor) -> Tensor:
            return t.view(b, -1, self.heads, w // self.heads).transpose(1, 2)

        tokens = tokens.to(x.dtype)
        out = attention(split(self.q(self.norm(x))), split(self.k(tokens)), split(self.v(tokens)), mask)
        return x + torch.tanh(self.gate).to(x.dtype) * self.o(out.transpose(1, 2).reshape(b, n, w))


@dataclass
class SmolVLAContext:
    """What every denoising step of one chunk reads: the prefix keys/values per VLM layer and the memory tokens."""

    layer_kv: list[tuple[Tensor, Tensor]]
    prefix_mask: Tensor
    extra: Tensor | None
    extra_mask: Tensor | None


def _flow_class():
    from lerobot.policies.smolvla.modeling_smolvla import VLAFlowMatching, make_att_2d_masks

    class SmolVLAFlow(VLAFlowMatching):
        """LeRobot's SmolVLA network plus `memory_read`; the prefix and the velocity split so that the prefix is
        computed once per frame (and can be cached) and each denoising step reads it."""

        def __init__(self, config, extra_dim: int, heads: int):
            super().__init__(config)
            self.memory_read = MemoryRead(self.vlm_with_expert.expert_hidden_size, extra_dim, heads) if extra_dim else None

        def image_tokens(self, images: Tensor) -> Tensor:
            """(N, 3, H, W) in [0, 1] -> (N, 64, hidden): SmolVLA's padded resize, SigLIP and connector."""
            from lerobot.policies.smolvla.modeling_smolvla import resize_with_pad

            if self.config.resize_imgs_with_padding is not None:
                w, h = self.config.resize_imgs_with_padding
                images = resize_with_pad(images, h, w, pad_value=0)
            return self.vlm_with_expert.embed_image(images * 2.0 - 1.0).float()

        def prefix(self, features: Tensor, camera_mask: Tensor, lang_ids: Tensor, lang_mask: Tensor,
                   state: Tensor) -> tuple[list[tuple[Tensor, Tensor]], Tensor, Tensor]:
            """SmolVLA's `embed_prefix` from image tokens (B, C, 64, hidden): per-layer keys/values (post-RoPE,
            (B, kv_heads, T, head_dim)), the pad mask (B, T) and the state token's final hidden state (B, hidden)."""
            b, c = camera_mask.shape
            vlm = self.vlm_with_expert
            dtype = vlm.get_vlm_model().text_model.dtype
            img = features.to(dtype) * torch.tensor(features.shape[-1] ** 0.5, dtype=dtype)
            lang = vlm.embed_language_tokens(lang_ids)
            lang = lang * (lang.shape[-1] ** 0.5)
            state_emb = self.state_proj(state)[:, None]
            embs = torch.cat([img.flatten(1, 2), lang, state_emb.to(lang.dtype)], dim=1)
            pad = torch.cat([camera_mask[:, :, None].expand(b, c, TOKENS_PER_FRAME).reshape(b, -1), lang_mask.bool(),
                             torch.ones(b, 1, dtype=torch.bool, device=embs.device)], dim=1)
            att = torch.zeros_like(pad)
            att[:, -1] = True  # images and instruction attend to each other; the state token to all
            masks = make_att_2d_masks(pad, att)
            (out, _), cache = vlm.forward(attention_mask=masks, position_ids=torch.cumsum(pad, dim=1) - 1,
                                          past_key_values=None, inputs_embeds=[embs, None], use_cache=True)
            layer_kv = [(cache.layers[i].keys, cache.layers[i].values) for i in range(vlm.num_vlm_layers)]
            return layer_kv, pad, out[:, -1].float()

        def velocity(self, x_t: Tensor, t: Tensor, ctx: SmolVLAContext) -> Tensor:
            """SmolVLA's `denoise_step` on the prefix of `ctx`, the memory read added to the action tokens."""
            from transformers import DynamicCache

            suffix, suffix_pad, suffix_att = self.embed_suffix(x_t, t)
            if self.memory_read is not None and ctx.extra is not None:
                suffix = self.memory_read(suffix, ctx.extra, ctx.extra_mask)
            cache = DynamicCache()  # fresh per step: self-attention layers append the actions' K/V to it
            for i, (k, v) in enumerate(ctx.layer_kv):
                cache.update(k, v, i)
            b, n = suffix_pad.shape
            prefix_pad = ctx.prefix_mask
            masks = torch.cat([prefix_pad[:, None, :].expand(b, n, prefix_pad.shape[1]),
                               make_att_2d_masks(suffix_pad, suffix_att)], dim=2)
            positions = prefix_pad.sum(-1)[:, None] + torch.cumsum(suffix_pad, dim=1) - 1
            (_, out), _ = self.vlm_with_expert.forward(attention_mask=masks, position_ids=positions,
                                                       past_key_values=cache, inputs_embeds=[None, suffix],
                                                       use_cache=True)
            return self.action_out_proj(out[:, -self.config.chunk_size:].float())

    return SmolVLAFlow


class SmolVLABackbone(Backbone):
    """The frozen VLM of a SmolVLA as a SmolMem backbone: owns the whole flow network (the expert is a view)."""

    def __init__(self, flow: nn.Module):
        super().__init__()
        self.flow = flow
        self.feature_dim = self.lm.config.hidden_size  # the connector's 64 tokens are the perceptual features
        self.connector = nn.Identity()
        self.freeze()

    @property
    def lm(self) -> nn.Module:
        return self.flow.vlm_with_expert.get_vlm_model().text_model

    @property
    def vision(self) -> nn.Module:
        return self.flow.vlm_with_expert.get_vlm_model().vision_model

    @property
    def frozen_connector(self) -> nn.Module:
        return self.flow.vlm_with_expert.get_vlm_model().connector

    def frozen_modules(self) -> list[nn.Module]:
        return [self.flow.vlm_with_expert.vlm]

    def vision_features(self, images: Tensor) -> Tensor:
        return self.flow.image_tokens(images)

    def encode(self, images: Tensor, camera_mask: Tensor, state: Tensor, lang_ids: Tensor, lang_mask: Tensor,
               features: Tensor | None = None) -> PrefixEncoding:
        """As `Backbone.encode`, but `state` is the raw (normalised) joint state: SmolVLA pads and projects it."""
        from lerobot.policies.smolvla.modeling_smolvla import pad_vector

        b, c = camera_mask.shape
        if features is None:
            with torch.no_grad():
                features = self.vision_features(images.flatten(0, 1)).reshape(b, c, TOKENS_PER_FRAME, -1)
        # with gradients: SmolVLA trains its state projection through the frozen VLM (train_state_proj)
        layer_kv, pad, cognitive = self.flow.prefix(features, camera_mask, lang_ids, lang_mask,
                                                    pad_vector(state, self.flow.config.max_state_dim))
        return PrefixEncoding(layer_kv, pad, features, camera_mask, cognitive)


class SmolVLAExpert(nn.Module):
    """The flow network's expert seen as SmolMem's `ActionExpert` (its weights live in the backbone's `flow`)."""

    def __init__(self, flow: nn.Module):
        super().__init__()
        object.__setattr__(self, "_flow", flow)  # a reference, not a submodule: one owner per weight

    @property
    def action_in(self) -> nn.Module:
        return self._flow.action_in_proj

    def build_context(self, layer_kv: list[tuple[Tensor, Tensor]], prefix_mask: Tensor, extra: Tensor | None = None,
                      extra_mask: Tensor | None = None) -> SmolVLAContext:
        return SmolVLAContext(layer_kv, prefix_mask, extra, extra_mask)

    def forward(self, x_t: Tensor, t: Tensor, ctx: SmolVLAContext) -> Tensor:
        return self._flow.velocity(x_t, t, ctx)


class SmolVLAMemModel(SmolMemModel):
    """`SmolMemModel` whose backbone and expert are a SmolVLA's; memory and world model as SmolMem's."""

    def __init__(self, config: SmolMemConfig, svla: SmolVLAConfig, action_dim: int, num_cameras: int):
        """`svla`: the SmolVLA config that `smolvla_config_of(config)` gave."""
        nn.Module.__init__(self)
        if config.spatial_keypoints or config.use_environment_state:
            raise SmolMemError("--policy.init_from builds SmolVLA's network, which has no spatial readout or "
                               "environment-state token: leave --policy.spatial_keypoints and "
                               "--policy.use_environment_state at their defaults")
        self.config = config
        if action_dim > svla.max_action_dim:
            raise SmolMemError(f"the dataset's actions have {action_dim} values and the SmolVLA checkpoint takes at "
                               f"most {svla.max_action_dim} (max_action_dim)")
        streams = config.memory_on or config.use_world_model or config.keep_streams
        with prints_to_log(logger):  # LeRobot prints the layer cut and the weights it loads
            flow = _flow_class()(svla, config.memory_dim if streams else 0, config.memory_heads)
        self.backbone = SmolVLABackbone(flow)
        self.num_tokens = num_cameras * TOKENS_PER_FRAME
        self._build_streams(self.backbone.feature_dim, self.backbone.hidden)
        self.expert = SmolVLAExpert(flow)
        self.noise_dim = svla.max_action_dim
        self.action_dim = action_dim

    @property
    def state_proj(self) -> nn.Module:
        return self.backbone.flow.state_proj

    def load_smolvla(self, weights: dict[str, Tensor], source: str) -> None:
        """Put every SmolVLA weight in its place; what SmolMem adds (memory read) keeps its initialisation."""
        flow = self.backbone.flow
        own = flow.state_dict()
        shapes = [f"{k}: checkpoint {tuple(v.shape)}, SmolMem {tuple(own[k].shape)}" for k, v in weights.items()
                  if k in own and own[k].shape != v.shape]
        unexpected = sorted(k for k in weights if k not in own)
        # a checkpoint may leave out a tensor tied to one it has (saved once), and the VLM's unused lm_head
        shared: dict[int, list[str]] = {}
        for k, v in own.items():
            shared.setdefault(v.data_ptr(), []).append(k)
        tied = {k for names in shared.values() if any(n in weights for n in names) for k in names}
        missing = sorted(k for k in own if k not in weights and k not in tied and not k.startswith("memory_read.")
                         and ".lm_head." not in f".{k}")
        if shapes or unexpected or missing:
            raise SmolMemError(f"the weights of {source} do not fit the SmolVLA its config.json describes: "
                               f"{'; '.join(shapes[:3])} missing {missing[:4]} unexpected {unexpected[:4]}")
        flow.load_state_dict(weights, strict=False)
        logger.info("loaded %d SmolVLA tensors from %s", len(weights), source)

    def encode(self, images: Tensor, camera_mask: Tensor, state: Tensor, lang_ids: Tensor, lang_mask: Tensor,
               features: Tensor | None = None) -> PrefixEncoding:
        return self.backbone.encode(images, camera_mask, state, lang_ids, lang_mask, features=features)

    def flow_loss(self, ctx: SmolVLAContext, actions: Tensor, pad: Tensor) -> Tensor:
        """SmolVLA's loss: noise then time drawn as its `forward` draws them, actions zero-padded to its width,
        MSE over the dataset's action values; per sample (B,), the mean over the chunk's valid steps."""
        from lerobot.policies.common.flow_matching import sample_noise, sample_time_beta
        from lerobot.policies.smolvla.modeling_smolvla import pad_vector

        padded = pad_vector(actions, self.noise_dim)
        noise = sample_noise(padded.shape, padded.device)
        t = sample_time_beta(padded.shape[0], padded.device, alpha=1.5, beta=1.0, scale=0.999, offset=0.001)
        x_t = t[:, None, None] * noise + (1 - t[:, None, None]) * padded
        v = self.expert(x_t, t, ctx)
        err = F.mse_loss(v, noise - padded, reduction="none")[..., : self.action_dim].mean(-1)
        keep = (~pad).float()
        return (err * keep).sum(1) / keep.sum(1).clamp(min=1)

    def sample_actions(self, ctx: SmolVLAContext, batch_size: int, action_dim: int, device,
                       noise: Tensor | None = None) -> Tensor:
        from lerobot.policies.common.flow_matching import euler_integrate, sample_noise

        if noise is None:
            noise = sample_noise((batch_size, self.config.chunk_size, self.noise_dim), device)
        out = euler_integrate(lambda x, t: self.expert(x, t, ctx), noise, self.config.num_steps)
        return out[..., :action_dim]


def build_from_smolvla(config: SmolMemConfig, svla: SmolVLAConfig, action_dim: int, num_cameras: int,
                       load_weights: bool) -> SmolVLAMemModel:
    """The network for `--policy.init_from` from the SmolVLA config `svla`, with the SmolVLA checkpoint's weights
    when `load_weights` (a fresh start; a saved SmolMem checkpoint carries them)."""
    model = SmolVLAMemModel(config, svla, action_dim, num_cameras)
    if load_weights:
        model.load_smolvla(read_smolvla_weights(config.init_from), config.init_from)
    return model
