"""Small SmolMem configs, policies and batches the policy, numerics, perception and env-state tests share."""

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import OBS_ENV_STATE, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.modeling_smolmem import SmolMemPolicy
from smolmem.policy.tokenizer import ByteTokenizer
from smolmem.schema import ENVIRONMENT_STATE_NAMES

CAMS = ("observation.images.top", "observation.images.wrist")


def make_config(**kw) -> SmolMemConfig:
    cfg = {"backbone": "tiny", "chunk_size": 10, "n_action_steps": 5, "memory_group_size": 3, "memory_group_stride": 2,
               "memory_dim": 32, "memory_heads": 2, "world_model_dim": 32, "world_model_layers": 1, "world_model_horizon": 4,
               "memory_capacity": 4, "device": "cpu", "push_to_hub": False}
    cfg.update(kw)
    config = SmolMemConfig(**cfg)
    config.input_features = {k: PolicyFeature(FeatureType.VISUAL, (3, 64, 64)) for k in CAMS}
    config.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (6,))
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (6,))}
    return config


def make_policy(**kw) -> SmolMemPolicy:
    torch.manual_seed(0)
    return SmolMemPolicy(make_config(**kw))


def lang(b=2, text="touch the spot that lit up\n"):
    t = ByteTokenizer()([text] * b, max_length=48, padding="longest")
    return {OBS_LANGUAGE_TOKENS: t["input_ids"], OBS_LANGUAGE_ATTENTION_MASK: t["attention_mask"]}


def train_batch(policy, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    frames = len(cfg.group_offsets)
    n_act = len(cfg.action_delta_indices)
    batch = {k: torch.rand(b, frames, 3, 64, 64, generator=g) for k in CAMS}
    batch["observation.state"] = torch.randn(b, frames, 6, generator=g)
    batch["action"] = torch.randn(b, n_act, 6, generator=g)
    batch["action_is_pad"] = torch.zeros(b, n_act, dtype=torch.bool)
    batch["observation.state_is_pad"] = torch.zeros(b, frames, dtype=torch.bool)
    batch["frame_index"] = torch.tensor([10, 20])[:b]
    return {**batch, **lang(b)}


def frame_batch(b=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    batch = {k: torch.rand(b, 3, 64, 64, generator=g) for k in CAMS}
    batch["observation.state"] = torch.randn(b, 6, generator=g)
    return {**batch, **lang(b)}


def env_state_config(**kw) -> SmolMemConfig:
    """A memory-off config that reads the twin's observation.environment_state."""
    config = make_config(use_memory=False, use_world_model=False, **kw)
    config.input_features[OBS_ENV_STATE] = PolicyFeature(FeatureType.ENV, (len(ENVIRONMENT_STATE_NAMES),))
    return config
