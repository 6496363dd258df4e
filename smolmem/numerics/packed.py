"""fp32 linear layers whose weights are packed once for oneDNN, for CPU inference.

`torch.nn.functional.linear` on a CPU re-lays its weight out for the matrix kernel at every call. For the
products a policy runs at inference, tens of tokens against a large weight (the action expert's 50 action
tokens, a prefix of a few hundred), that copy is a large share of the call: packing once and calling oneDNN's
linear on the packed weight is 1.2-1.4x faster on a 2-core AVX2 CPU for those shapes, and the same within
float rounding (`benchmarks/packed_linear.py` measures it on the machine it runs on). It is what
`torch.compile`'s CPU weight prepacking does, without the compile.

`pack_linears` turns a module's `nn.Linear`s into `PackedLinear`s in place: same class hierarchy, same
parameters and state-dict keys, the packed copy is an attribute outside the state dict. A packed layer
computes with `F.linear` whenever autograd records (training), and packs again if its weight changed in place
(`load_state_dict`). `unpack_linears` turns them back. The packed copy costs the weight's size again in RAM.
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from torch import Tensor, nn

logger = logging.getLogger(__name__)


def packing_available() -> bool:
    """Whether this PyTorch build has oneDNN's packed linear (x86 and ARM builds do)."""
    return (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_reorder_linear_weight")
            and hasattr(torch.ops.mkldnn, "_linear_pointwise"))


class PackedLinear(nn.Linear):
    """An `nn.Linear` that calls oneDNN with a packed copy of its fp32 weight when no gradient is recorded."""

    _packed: Tensor | None = None
    _packed_version: int = -1

    def _pack(self) -> Tensor:
        weight = self.weight.detach()
        self._packed = torch.ops.mkldnn._reorder_linear_weight(weight, None)
        self._packed_version = self.weight._version
        return self._packed

    def __getstate__(self) -> dict:
        """Copies and pickles leave the packed weight out (oneDNN's layout has no storage to copy); it is packed
        again at the copy's first call."""
        state = dict(self.__dict__)
        state.pop("_packed", None)
        state["_packed_version"] = -1
        return state

    def forward(self, x: Tensor) -> Tensor:
        weight = self.weight
        if ((torch.is_grad_enabled() and (weight.requires_grad or x.requires_grad)) or x.dtype != torch.float32
                or weight.dtype != torch.float32 or x.device.type != "cpu" or x.dim() < 2):
            return F.linear(x, weight, self.bias)
        packed = self._packed if self._packed_version == weight._version else self._pack()
        return torch.ops.mkldnn._linear_pointwise(x, packed, self.bias, "none", [], "")


def pack_linears(module: nn.Module) -> int:
    """Turn every fp32 CPU `nn.Linear` under `module` into a `PackedLinear`, in place; returns how many."""
    if not packing_available():
        logger.info("this PyTorch has no oneDNN packed linear: the linear layers stay as they are")
        return 0
    count = 0
    for layer in module.modules():
        if (type(layer) is nn.Linear and layer.weight.dtype == torch.float32
                and layer.weight.device.type == "cpu"):
            layer.__class__ = PackedLinear
            layer._pack()
            count += 1
    return count


def unpack_linears(module: nn.Module) -> int:
    """Turn `PackedLinear`s under `module` back into `nn.Linear`s (their packed copies freed); returns how many."""
    count = 0
    for layer in module.modules():
        if type(layer) is PackedLinear:
            layer.__class__ = nn.Linear
            layer.__dict__.pop("_packed", None)
            layer.__dict__.pop("_packed_version", None)
            count += 1
    return count
