"""The fp32 CPU inference path's packed linear layers: same actions, same checkpoint, training untouched."""

import copy

import pytest
import torch
from cpu_reports import AMX_XEON
from policy_batches import frame_batch, make_policy, train_batch
from torch import nn

from smolmem.numerics import cpu as numerics
from smolmem.numerics.packed import PackedLinear, packing_available, unpack_linears

pytestmark = pytest.mark.skipif(not packing_available(), reason="this PyTorch has no oneDNN packed linear")


def _packed_layers(module: nn.Module) -> int:
    return sum(type(m) is PackedLinear for m in module.modules())


def test_fp32_inference_packs_the_experts_linear_layers_and_gives_the_same_actions():
    noise = torch.randn(1, 10, 6, generator=torch.Generator().manual_seed(3))
    plain = make_policy(inference_dtype="float32").eval()
    unpack_linears(plain)  # what the policy computed before packing existed
    plain._packed = True  # keep it unpacked
    packed = make_policy(inference_dtype="float32").eval()
    keys = list(packed.state_dict())
    got = packed.predict_action_chunk(frame_batch(), noise=noise)
    assert _packed_layers(packed.model.expert) == sum(isinstance(m, nn.Linear) for m in packed.model.expert.modules())
    assert _packed_layers(packed.model.backbone) == 0  # large products gain little; its weights would double in RAM
    assert _packed_layers(plain) == 0
    ref = plain.predict_action_chunk(frame_batch(), noise=noise)
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)  # float rounding only
    assert list(packed.state_dict()) == keys  # the checkpoint does not change
    # a weight changed in place (load_state_dict) is packed again: the actions follow it
    with torch.no_grad():
        packed.model.expert.action_out.bias.add_(1.0)
        packed.model.expert.action_out.weight.mul_(2.0)
    packed.reset()
    moved = packed.predict_action_chunk(frame_batch(), noise=noise)
    plain.load_state_dict(packed.state_dict())
    plain.reset()
    torch.testing.assert_close(moved, plain.predict_action_chunk(frame_batch(), noise=noise), atol=1e-5, rtol=1e-5)
    # a copy repacks at its first call instead of failing on oneDNN's opaque layout
    twin = copy.deepcopy(packed)
    twin.reset()
    packed.reset()
    torch.testing.assert_close(twin.predict_action_chunk(frame_batch(), noise=noise),
                               packed.predict_action_chunk(frame_batch(), noise=noise))


def test_training_after_packed_inference_unpacks_and_learns():
    policy = make_policy(inference_dtype="float32", use_world_model=False).eval()
    policy.predict_action_chunk(frame_batch())
    assert _packed_layers(policy) > 0
    policy.train()
    assert _packed_layers(policy) == 0
    loss, _ = policy.forward(train_batch(policy))
    loss.backward()
    grads = [p.grad for p in policy.model.expert.parameters() if p.requires_grad]
    assert grads and all(g is not None for g in grads)


def test_bf16_and_int8_paths_are_not_packed(monkeypatch):
    monkeypatch.setattr(numerics, "detect_cpu", lambda: AMX_XEON)
    bf16 = make_policy(inference_dtype="auto").eval()
    bf16.predict_action_chunk(frame_batch())
    assert _packed_layers(bf16) == 0 and bf16.model.expert.action_in.weight.dtype == torch.bfloat16
    int8 = make_policy(inference_dtype="int8").eval()
    int8.predict_action_chunk(frame_batch())
    frozen = [m for part in int8.model.backbone.frozen_modules() for m in part.modules()]
    assert any(isinstance(m, torch.ao.nn.quantized.dynamic.Linear) for m in frozen)
    assert _packed_layers(int8.model.expert) > 0  # the expert, which int8 leaves in fp32, is packed
