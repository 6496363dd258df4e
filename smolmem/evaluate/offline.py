"""A checkpoint's action chunks on recorded dataset frames, for the offline diagnostics under `benchmarks/`."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def load_checkpoint(checkpoint: str) -> tuple[Any, Any, Any]:
    """A SmolMem checkpoint in eval mode on the CPU, with its saved pre- and postprocessor."""
    from lerobot.policies.factory import make_pre_post_processors

    from smolmem.policy.modeling_smolmem import SmolMemPolicy

    policy = SmolMemPolicy.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy_cfg=policy.config, pretrained_path=checkpoint,
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})
    return policy, pre, post


def chunk_at(policy: Any, pre: Any, post: Any, dataset: Any, index: int, noise: torch.Tensor) -> np.ndarray:
    """The chunk (chunk_size, action_dim), in the dataset's units, that the policy predicts from dataset frame
    `index` at the start of an episode (empty memory)."""
    item = dataset[index]
    batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()
             if k.startswith("observation") or k == "task"}
    policy.reset()
    with torch.no_grad():
        out = policy.predict_action_chunk(pre(batch), noise=noise)
    return post(out)[0].numpy()
