"""`FrameEncoder`: a batch of frames to prefix encodings through the frozen backbone, with the training caches.

Without a cache every frame is encoded (images, state and instruction into per-layer K/V, visual tokens and a
cognitive token). During training the frozen parts' outputs are kept per dataset frame (`frame_cache.py`): the
vision features, or with a frozen connector the whole prefix (with the frozen world model's imagined tokens),
so a frame is encoded once however many steps draw it. The encoder holds a reference to the policy's network,
not a copy, and adds no parameters.
"""

from __future__ import annotations

import torch
from torch import Tensor

from smolmem.errors import SmolMemError
from smolmem.policy.backbone import TOKENS_PER_FRAME, PrefixEncoding
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.frame_cache import FrameCache, pack_prefix, unpack_prefix
from smolmem.policy.inputs import PolicyInputs
from smolmem.policy.model import SmolMemModel


class FrameEncoder:
    """Prefix encodings of (B, G) frames, from the caches where they hold them."""

    def __init__(self, model: SmolMemModel, config: SmolMemConfig):
        self.model = model
        self.config = config
        self.feature_cache = FrameCache(config.max_cached_frames)  # frame -> frozen vision features
        self.prefix_cache = FrameCache(config.max_cached_frames)  # frame -> whole prefix (frozen connector)

    @property
    def caches_prefix(self) -> bool:
        """Whether whole prefixes are cached (vision features cached and the connector frozen)."""
        return self.config.cache_vision_features and self.config.freeze_connector

    def encode(self, inputs: PolicyInputs, features: Tensor | None = None) -> PrefixEncoding:
        """Encode all G frames of a (B, G, ...) batch at once -> a B*G batch (row sample * G + frame)."""
        images, cam_mask, state, lang_ids, lang_mask = inputs
        g = images.shape[1]
        return self.model.encode(images.flatten(0, 1), cam_mask.repeat_interleave(g, 0), state.flatten(0, 1),
                                 lang_ids.repeat_interleave(g, 0), lang_mask.repeat_interleave(g, 0), features)

    def cached_prefix(self, keys: list[int], inputs: PolicyInputs) -> PrefixEncoding:
        """Whole prefix encodings (B*G frames) from the RAM cache, computing the missing ones."""
        images, cam_mask, state, lang_ids, lang_mask = inputs
        g = state.shape[1]

        def compute(todo: list[int]) -> list[tuple]:
            if images is None:
                raise SmolMemError(f"dataset frame(s) {[keys[i] for i in todo][:5]} are not in the prefix cache and "
                                   "the batch has no images: encode every frame first (fill_prefix_cache) or keep "
                                   "the cameras in the batch")
            rows = torch.tensor(todo, device=images.device)
            with torch.no_grad():
                enc = self.model.encode(images.flatten(0, 1)[rows], cam_mask[rows // g], state.flatten(0, 1)[rows],
                                        lang_ids[rows // g], lang_mask[rows // g])
                if self.config.use_world_model:  # frozen in the policy stage: its tokens are cached with the prefix
                    enc.imagined = self.model.imagine(enc)
                return pack_prefix(enc)

        return unpack_prefix(self.prefix_cache.lookup(keys, compute), self.model.backbone.lm_dtype)

    def cached_features(self, keys: list[int], images: Tensor) -> Tensor:
        """Vision features (B*G, C, 64, F) from the RAM cache, computing and storing the frames it lacks."""

        def compute(todo: list[int]) -> list[Tensor]:
            bb = self.model.backbone
            flat = images.flatten(0, 1)[todo]
            with torch.no_grad():
                feats = bb.vision_features(flat.flatten(0, 1).to(bb.vision_dtype))
            return list(feats.reshape(len(todo), flat.shape[1], TOKENS_PER_FRAME, -1))

        items = self.feature_cache.lookup(keys, compute, store=lambda f: f.to(torch.bfloat16))
        return torch.stack([f.float() for f in items])

    def training_prefix(self, inputs: PolicyInputs, keys: list[int] | None, every: int) -> PrefixEncoding:
        """A training batch's encodings: from the prefix cache (frozen connector), else encoded from the images
        with the vision features cached where the batch's frames are known."""
        if keys is not None and self.caches_prefix:
            if every > 1 and inputs.images is not None:  # a missing key would be encoded from another frame's images
                raise SmolMemError("--policy.prefix_cache_every > 1 trains on prefixes encoded before the first "
                                   "step: run training through `python -m smolmem.training.prefill`")
            return self.cached_prefix(keys, inputs)
        if inputs.images is None:
            raise SmolMemError("the batch has no images and no frame index to find cached prefixes by")
        features = self.cached_features(keys, inputs.images) if keys is not None else None
        return self.encode(inputs, features)
