"""The numeric path of a SmolMem policy's inference: float32, bf16 (frozen backbone and action expert in bf16;
memory and world model under bf16 autocast, their weights and the bank in float32) or dynamic int8 of the frozen
backbone's linear layers. `--policy.inference_dtype` (`auto` is bf16 only on a CPU with native bf16) takes effect
at the first inference call in eval mode; training always runs in float32 (or LeRobot's `--policy.use_amp`)."""

from __future__ import annotations

import logging
import warnings
from contextlib import AbstractContextManager, nullcontext

import torch

from smolmem.errors import SmolMemError
from smolmem.numerics import BF16, INT8, resolve_dtype, warn_slow_bf16
from smolmem.policy.configuration_smolmem import SmolMemConfig
from smolmem.policy.model import SmolMemModel

logger = logging.getLogger(__name__)


class InferenceNumerics:
    """Which dtype a policy's network runs inference in, and the switch between it and training."""

    def __init__(self, model: SmolMemModel, config: SmolMemConfig):
        self.model = model
        self.config = config
        self.bf16 = False
        self.int8 = False

    @property
    def on_cpu(self) -> bool:
        return self.model.expert.action_in.weight.device.type == "cpu"

    def apply_requested(self) -> None:
        """The config's `inference_dtype`, once (call in eval mode); on another device than the CPU `auto` stays
        float32."""
        if self.bf16 or self.int8:
            return
        requested = self.config.inference_dtype
        if requested == "auto" and not self.on_cpu:
            return
        resolved = resolve_dtype(requested)
        if resolved == BF16:
            self.set(torch.bfloat16)
        elif resolved == INT8:
            self.set(INT8)

    def set(self, dtype: torch.dtype | str) -> None:
        """bf16, float32 or `"int8"` (irreversible: the policy can no longer train)."""
        if dtype == INT8:
            self._quantise_int8()
            return
        dtype = getattr(torch, dtype) if isinstance(dtype, str) else dtype
        if dtype == torch.bfloat16 and self.on_cpu:
            warn_slow_bf16("bf16 inference (--policy.inference_dtype=bfloat16)")
        for module in self.model.backbone.frozen_modules():
            module.to(dtype)
        self.model.expert.to(dtype)
        self.bf16 = dtype == torch.bfloat16

    def _quantise_int8(self) -> None:
        if not self.on_cpu:
            raise SmolMemError("--policy.inference_dtype=int8 runs on the CPU only (dynamic int8 kernels)")
        if self.config.smolvla_config:
            raise SmolMemError("--policy.inference_dtype=int8 does not apply to a policy started from SmolVLA "
                               "(LeRobot's SmolVLA layers read their weights' dtype): use float32, or bfloat16 "
                               "on a CPU with native bf16")
        quantize = getattr(getattr(torch.ao, "quantization", None), "quantize_dynamic", None)
        if quantize is None:
            raise SmolMemError(f"--policy.inference_dtype=int8 needs torch.ao.quantization, which torch "
                               f"{torch.__version__} no longer has; use float32")
        with warnings.catch_warnings():  # its deprecation notice: smolmem pins a torch that still has it
            warnings.simplefilter("ignore", DeprecationWarning)
            for module in self.model.backbone.frozen_modules():
                quantize(module, {torch.nn.Linear}, dtype=torch.qint8, inplace=True)
        self.int8 = True

    def autocast(self, device_type: str) -> AbstractContextManager:
        """Retrieval, consolidation and imagination under bf16 autocast on the bf16 path (fp32 weights and bank)."""
        return torch.autocast(device_type, dtype=torch.bfloat16) if self.bf16 else nullcontext()

    def for_training(self) -> None:
        """Back to float32 before training; an int8 backbone cannot train."""
        if self.int8:
            raise SmolMemError("this policy's backbone was quantised to int8 for inference; reload the checkpoint "
                               "to train it")
        if self.bf16:
            logger.warning("training after bf16 inference: the action expert goes back to float32")
            self.model.expert.float()
            self.bf16 = False
