"""`make_smolmem_pre_post_processors`: LeRobot's default steps plus the backbone's tokenizer."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    NewLineTaskProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.tokenizer import SmolMemTokenizerStep


def make_smolmem_pre_post_processors(
    config: SmolMemConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None, **_: Any,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    padding = "longest"
    if config.init_from or config.smolvla_config:  # tokenize as the SmolVLA it starts from
        from smolmem.policy.smolvla_mode import smolvla_config_of

        padding = smolvla_config_of(config).pad_language_to
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        NewLineTaskProcessorStep(),
        SmolMemTokenizerStep(backbone=config.backbone, vlm_model_name=config.vlm_model_name,
                             max_length=config.tokenizer_max_length, padding=padding),
        steps.to_device,
        steps.normalize,
    ]
    return make_policy_processor_pipelines(input_steps, [steps.unnormalize, steps.to_cpu])
