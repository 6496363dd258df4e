"""The full-size backbone: SmolVLM2-500M-Video-Instruct through transformers, frozen, text model cut to L/2.

At 512 px SigLIP gives 32x32 patches and the model's own pixel shuffle (factor 4) and connector give
64 tokens per frame, as in SmolVLA; both stay frozen and the connector's output is the perceptual
feature. The 256 px CPU mode keeps 64 tokens with a pixel shuffle of factor 2 (16x16 patches) and a
new trainable projection in place of the connector (about 4x less vision compute); its perceptual
feature is the shuffled SigLIP output.
"""

from __future__ import annotations

import logging

from torch import Tensor, nn

from smolmem.errors import SmolMemError
from smolmem.policy.backbone import TOKENS_PER_FRAME, Backbone, _cut_layers

logger = logging.getLogger(__name__)


class SmolVLM2Backbone(Backbone):
    def __init__(self, model_id: str, vlm_layers: int | None = None, image_size: int = 512, load_weights: bool = True,
                 vlm: nn.Module | None = None):
        super().__init__()
        if vlm is None:
            from transformers import AutoConfig, AutoModelForImageTextToText

            try:
                vlm = (AutoModelForImageTextToText.from_pretrained(model_id) if load_weights
                       else AutoModelForImageTextToText.from_config(AutoConfig.from_pretrained(model_id)))
            except OSError as err:
                raise SmolMemError(f"could not load {model_id} ({str(err).splitlines()[0][:160]}): it needs the "
                                   "Hugging Face Hub once (then it is cached), or a local folder; on an offline "
                                   "machine use --policy.backbone=nano") from err
        model = vlm.model
        self.vision = model.vision_model
        self.lm = model.text_model
        _cut_layers(self.lm, vlm_layers or self.lm.config.num_hidden_layers // 2)
        vcfg = model.config.vision_config
        patches = image_size // vcfg.patch_size
        self.scale = int(round((patches * patches / TOKENS_PER_FRAME) ** 0.5))
        if self.scale * self.scale * TOKENS_PER_FRAME != patches * patches:
            raise SmolMemError(f"image_size {image_size} cannot give {TOKENS_PER_FRAME} tokens per frame with "
                               f"{vcfg.patch_size}-px patches: use 512 (as SmolVLA) or 256 (CPU mode)")
        self.image_size = image_size
        # transformers' pixel shuffle uses no weights; keep the function, not the (maybe unused) connector
        self._pixel_shuffle = type(model.connector).pixel_shuffle
        if self.scale == model.connector.scale_factor:
            self.frozen_connector = model.connector  # pretrained, frozen: its 64 outputs are the features
            self.feature_dim = self.lm.config.hidden_size
            self.connector = nn.Identity()
        else:
            self.frozen_connector = None
            self.feature_dim = vcfg.hidden_size * self.scale**2
            self.connector = nn.Linear(self.feature_dim, self.lm.config.hidden_size)  # trained (256 px mode)
        self.freeze()

    def frozen_modules(self) -> list[nn.Module]:
        parts = [self.lm, self.vision]
        return parts + ([self.frozen_connector] if self.frozen_connector is not None else [])

    def vision_features(self, images: Tensor) -> Tensor:
        if images.shape[-1] != self.image_size or images.shape[-2] != self.image_size:
            images = nn.functional.interpolate(images, size=(self.image_size,) * 2, mode="bilinear",
                                               align_corners=False)
        dtype = next(self.vision.parameters()).dtype
        hidden = self.vision(pixel_values=(images * 2 - 1).to(dtype)).last_hidden_state
        if self.frozen_connector is not None:
            return self.frozen_connector(hidden).float()
        return self._pixel_shuffle(None, hidden, self.scale).float()
