"""The smolvlm2 backbone through transformers' real SmolVLM classes, at toy size (offline, random weights)."""

import pytest
import torch
from transformers import SmolVLMConfig, SmolVLMForConditionalGeneration

from smolmem.errors import SmolMemError
from smolmem.policy.backbone_smolvlm2 import SmolVLM2Backbone


def toy_vlm(vocab_size: int = 300):
    torch.manual_seed(0)
    cfg = SmolVLMConfig(
        vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                       "image_size": 128, "patch_size": 4},
        text_config={"hidden_size": 48, "intermediate_size": 96, "num_hidden_layers": 4, "num_attention_heads": 4,
                     "num_key_value_heads": 2, "vocab_size": vocab_size},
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


def test_a_saved_model_folder_goes_through_the_same_loading_code_as_a_hub_id(tmp_path):
    """What a user's `--policy.vlm_model_name=HuggingFaceTB/SmolVLM2-500M-Video-Instruct` runs, minus the download:
    weights and tokenizer by `from_pretrained`, the tokenizer step in the processor, and a checkpoint that
    leaves the frozen backbone out and reloads it from the same source."""
    from lerobot.utils.constants import OBS_LANGUAGE_TOKENS

    from smolmem.policy.modeling_smolmem import SmolMemPolicy
    from smolmem.policy.nano_parts import load_smollm2_tokenizer
    from smolmem.policy.processor_smolmem import make_smolmem_pre_post_processors
    from smolmem.policy.report import example_batch, policy_config

    vlm_dir = tmp_path / "toy-smolvlm2"
    vlm = toy_vlm(vocab_size=49152)  # SmolLM2's vocabulary, whose tokenizer stands in for SmolVLM2's
    vlm.save_pretrained(vlm_dir)
    load_smollm2_tokenizer().save_pretrained(vlm_dir)
    cfg = policy_config("smolvlm2", image_size=128, vlm_model_name=str(vlm_dir), chunk_size=10, n_action_steps=10,
                        memory_dim=32, memory_heads=2, world_model_dim=32, world_model_layers=1)
    torch.manual_seed(0)
    policy = SmolMemPolicy(cfg).eval()
    saved = vlm.model.text_model.layers[0].self_attn.q_proj.weight
    assert torch.equal(policy.model.backbone.lm.layers[0].self_attn.q_proj.weight, saved)  # loaded, not re-drawn
    assert not any(p.requires_grad for p in policy.model.backbone.lm.parameters())

    pre, _ = make_smolmem_pre_post_processors(cfg)
    frame = {k: v[0] for k, v in example_batch(policy).items() if not k.startswith("observation.language")}
    tokens = pre({**frame, "task": "touch the spot that lit up"})[OBS_LANGUAGE_TOKENS][0]
    expected = load_smollm2_tokenizer()("touch the spot that lit up\n")["input_ids"]
    assert tokens[: len(expected)].tolist() == expected

    batch = example_batch(policy)
    torch.manual_seed(1)
    with torch.no_grad():
        before = policy.predict_action_chunk(batch)
    policy.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "model.safetensors").stat().st_size < 0.2 * (vlm_dir / "model.safetensors").stat().st_size
    loaded = SmolMemPolicy.from_pretrained(tmp_path / "ckpt").eval()
    policy.reset()
    torch.manual_seed(1)
    with torch.no_grad():
        assert torch.allclose(loaded.predict_action_chunk(batch), before, atol=1e-5)
