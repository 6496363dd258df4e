"""The smolvlm2 backbone through transformers' real SmolVLM classes, at toy size (offline, random weights)."""

import pytest
import torch
from transformers import SmolVLMConfig, SmolVLMForConditionalGeneration

from smolmem.errors import SmolMemError
from smolmem.policy.backbone_smolvlm2 import SmolVLM2Backbone


def toy_vlm():
    torch.manual_seed(0)
    cfg = SmolVLMConfig(
        vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                       "image_size": 128, "patch_size": 4},
        text_config={"hidden_size": 48, "intermediate_size": 96, "num_hidden_layers": 4, "num_attention_heads": 4,
                     "num_key_value_heads": 2, "vocab_size": 300},
        scale_factor=4,
    )
    return SmolVLMForConditionalGeneration(cfg)


def encode(bb, size):
    return bb.encode(torch.rand(1, 2, 3, size, size), torch.ones(1, 2, dtype=torch.bool), torch.zeros(1, bb.hidden),
                     torch.randint(0, 300, (1, 5)), torch.ones(1, 5, dtype=torch.long))


def test_full_resolution_uses_the_models_pixel_shuffle_and_frozen_connector():
    bb = SmolVLM2Backbone("toy", image_size=128, vlm=toy_vlm())  # 32x32 patches, shuffle x4 -> 64 tokens
    enc = encode(bb, 128)
    assert bb.num_layers == 2  # L/2 of the text model
    assert enc.visual_features.shape == (1, 2, 64, 48)
    assert len(enc.layer_kv) == 2 and enc.layer_kv[0][0].shape[2] == 2 * 64 + 1 + 5
    assert not any(p.requires_grad for p in bb.frozen_connector.parameters())
    assert not list(bb.connector.parameters())


def test_half_resolution_keeps_64_tokens_with_a_trainable_projection():
    bb = SmolVLM2Backbone("toy", image_size=64, vlm=toy_vlm())  # 16x16 patches, shuffle x2 -> 64 tokens
    enc = encode(bb, 64)
    assert enc.visual_features.shape == (1, 2, 64, 32 * 4)
    assert bb.frozen_connector is None and all(p.requires_grad for p in bb.connector.parameters())


def test_an_image_size_that_cannot_give_64_tokens_is_a_clear_error():
    with pytest.raises(SmolMemError, match="64 tokens per frame"):
        SmolVLM2Backbone("toy", image_size=80, vlm=toy_vlm())  # 20x20 patches


def test_unreachable_model_id_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(SmolMemError, match="backbone=nano"):
        SmolVLM2Backbone("HuggingFaceTB/not-a-cached-model", image_size=512)
