"""A SmolVLM folder with random weights, for testing the captioning path offline and timing it at the real
model's size. Its answers are noise: it is never a captioner anyone should use.

`save_random_smolvlm(folder)` writes what `AutoProcessor` / `AutoModelForImageTextToText.from_pretrained`
read for a real SmolVLM2 (SigLIP vision tower, pixel shuffle, Llama decoder, SmolVLM processor and chat
template), scaled down by default; `arch=` takes a folder with the real architecture's config.json and
tokenizer.json (such as a stand-in of SmolVLM2-500M's) to build it at full size.
"""

from __future__ import annotations

import json
from pathlib import Path

CHAT_TEMPLATE = ("<|im_start|>{% for m in messages %}{{ m['role'] | capitalize }}:{% for c in m['content'] %}"
                 "{% if c['type'] == 'image' %}<image>{% else %} {{ c['text'] }}{% endif %}{% endfor %}"
                 "<end_of_utterance>\n{% endfor %}{% if add_generation_prompt %}Assistant:{% endif %}")
SPECIAL = ["<|im_start|>", "<|im_end|>", "<end_of_utterance>", "<fake_token_around_image>", "<image>", "<global-img>",
           "<|endoftext|>"]
WORDS = ["pick", "up", "the", "a", "red", "green", "blue", "yellow", "cube", "block", "bowl", "box", "and", "put",
         "place", "it", "in", "on", "into", "onto", "move", "push", "open", "close", "drawer", "cup", "left", "right",
         ".", ",", "robot", "arm", "task"]


def _word_tokenizer(image_seq: int):
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    grid = [f"<row_{r}_col_{c}>" for r in range(1, 7) for c in range(1, 7)]
    vocab = {t: i for i, t in enumerate([*SPECIAL, *grid, *WORDS])}
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<|endoftext|>"))
    tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, bos_token="<|im_start|>", eos_token="<end_of_utterance>",
                                   pad_token="<|im_end|>", unk_token="<|endoftext|>")
    fast.add_special_tokens({"additional_special_tokens": [*SPECIAL[2:6], *grid]})
    return fast


def save_random_smolvlm(folder: Path, arch: Path | None = None, seed: int = 0) -> Path:
    """Write a random-weight SmolVLM (model + processor) to `folder`; returns it."""
    import torch
    from transformers import (
        PreTrainedTokenizerFast,
        SmolVLMConfig,
        SmolVLMForConditionalGeneration,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    folder = Path(folder)
    if arch is not None:
        arch = Path(arch)
        cfg = SmolVLMConfig(**json.loads((arch / "config.json").read_text()))
        tok_cfg = json.loads((arch / "tokenizer_config.json").read_text())
        tok = PreTrainedTokenizerFast(tokenizer_file=str(arch / "tokenizer.json"),
                                      **{k: tok_cfg[k] for k in ("bos_token", "eos_token", "pad_token", "unk_token")})
        for name, value in (tok_cfg.get("extra_special_tokens") or {}).items():
            setattr(tok, name, value)
        size = cfg.vision_config.image_size
        image_seq = (size // cfg.vision_config.patch_size) ** 2 // cfg.scale_factor ** 2
    else:
        size, patch, shuffle = 64, 8, 2
        image_seq = (size // patch) ** 2 // shuffle ** 2
        tok = _word_tokenizer(image_seq)
        cfg = SmolVLMConfig(
            vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                           "image_size": size, "patch_size": patch},
            text_config={"hidden_size": 48, "intermediate_size": 96, "num_hidden_layers": 2, "num_attention_heads": 4,
                         "num_key_value_heads": 2, "vocab_size": len(tok)},
            scale_factor=shuffle, image_token_id=tok.convert_tokens_to_ids("<image>"), vocab_size=len(tok))
    image_processor = SmolVLMImageProcessor(do_image_splitting=False, max_image_size={"longest_edge": size},
                                            size={"longest_edge": size})
    processor = SmolVLMProcessor(image_processor=image_processor, tokenizer=tok, video_processor=SmolVLMVideoProcessor(),
                                 image_seq_len=image_seq, chat_template=CHAT_TEMPLATE)
    torch.manual_seed(seed)
    model = SmolVLMForConditionalGeneration(cfg)
    folder.mkdir(parents=True, exist_ok=True)
    processor.save_pretrained(folder)
    model.save_pretrained(folder)
    return folder
