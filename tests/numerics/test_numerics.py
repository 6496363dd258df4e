"""The numeric path per processor: bf16 only where the CPU has it natively, a warning where a user asks for it
anyway, caches that cross dtypes, and the CPU presets and demo plan that follow the path."""

from __future__ import annotations

import logging

import pytest
import torch
from cpu_reports import AMX_XEON, ZEN3, ZEN5
from policy_batches import frame_batch, make_policy

from smolmem.errors import SmolMemError
from smolmem.numerics import cpu as numerics
from smolmem.numerics.cpu import CpuReport, choose_path, detect_cpu, parse_cpuinfo, resolve_dtype, warn_slow_bf16

HELD_XEON = CpuReport(model=AMX_XEON.model, arch="x86_64", cores=2, flags=AMX_XEON.flags, torch_capability="AVX2",
                      held_to="ONEDNN_MAX_CPU_ISA=AVX2")
ARM_BF16 = CpuReport(model="Neoverse-V1", arch="aarch64", cores=4, flags=("asimd", "asimddp", "bf16", "i8mm"),
                     torch_capability="SVE256")
PI4 = CpuReport(model="Cortex-A72", arch="aarch64", cores=4, flags=("asimd",), torch_capability="NEON")


@pytest.fixture(autouse=True)
def _fresh_warnings():
    numerics._warned.clear()
    yield
    numerics._warned.clear()


@pytest.mark.parametrize("cpu, dtype", [(AMX_XEON, "bfloat16"), (ZEN5, "bfloat16"), (ARM_BF16, "bfloat16"),
                                        (ZEN3, "float32"), (HELD_XEON, "float32"), (PI4, "float32")])
def test_path_is_bf16_only_where_the_cpu_has_it(cpu, dtype):
    path = choose_path(cpu)
    assert path.dtype == dtype
    assert resolve_dtype("auto", cpu) == dtype
    assert resolve_dtype("float32", cpu) == "float32" and resolve_dtype("bfloat16", cpu) == "bfloat16"
    assert path.to_dict()["cpu"]["native_bf16"] == (dtype == "bfloat16")
    with pytest.raises(ValueError, match="auto, float32, bfloat16"):
        resolve_dtype("fp16", cpu)


def test_environment_holds_to_avx2_are_honoured(monkeypatch):
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert numerics._held_to() == "ONEDNN_MAX_CPU_ISA=AVX2"
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE_AMX")
    monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    assert numerics._held_to() is None


def test_cpuinfo_gives_the_model_its_flags_and_x86_generation():
    text = ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n"
            "flags\t\t: fpu avx2 avx512f avx512_bf16\n\nprocessor\t: 1\ncpu family\t: 99\nmodel\t\t: 7\n")
    model, flags, family = parse_cpuinfo(text)
    assert (model, family) == ("AMD EPYC", "family 26, model 2")
    assert {"avx2", "avx512_bf16"} <= flags
    assert ZEN5.name == "AMD EPYC (family 26, model 2)" and ZEN3.name == ZEN3.model  # no family known: the name alone
    arm = parse_cpuinfo("processor\t: 0\nFeatures\t: fp asimd bf16\nCPU part\t: 0xd40\n")
    assert arm[2] == "" and "bf16" in arm[1]


def test_this_machine_has_a_report():
    cpu = detect_cpu()
    assert cpu.model and cpu.cores >= 1 and cpu.torch_capability
    assert choose_path(cpu).dtype in ("bfloat16", "float32")


def test_bf16_asked_for_on_a_cpu_without_it_warns_once_with_the_fix(caplog):
    with caplog.at_level(logging.WARNING, logger="smolmem.numerics.cpu"):
        assert warn_slow_bf16("--policy.use_amp=true", ZEN3)
        assert not warn_slow_bf16("--policy.use_amp=true", ZEN3)  # once per setting
        assert not warn_slow_bf16("--policy.inference_dtype=bfloat16", AMX_XEON)  # native: nothing to say
    assert len(caplog.records) == 1
    msg = caplog.records[0].getMessage()
    assert "AMD EPYC 7B13" in msg and "no native bf16" in msg and "auto" in msg


def test_policy_warns_for_explicit_bf16_on_an_emulating_cpu_and_auto_stays_fp32(monkeypatch, caplog):
    monkeypatch.setattr(numerics, "detect_cpu", lambda: ZEN3)
    with caplog.at_level(logging.WARNING, logger="smolmem.numerics.cpu"):
        auto = make_policy(inference_dtype="auto").eval()
        auto.predict_action_chunk(frame_batch())
        assert auto.model.expert.action_in.weight.dtype == torch.float32
        assert not caplog.records
        make_policy(use_amp=True)
        assert "use_amp" in caplog.text and "no native bf16" in caplog.text
        explicit = make_policy(inference_dtype="bfloat16").eval()
        explicit.predict_action_chunk(frame_batch())
    assert explicit.model.expert.action_in.weight.dtype == torch.bfloat16  # asked for: given, with the warning
    assert "inference_dtype=bfloat16" in caplog.text


def test_auto_is_bf16_on_a_native_cpu(monkeypatch):
    monkeypatch.setattr(numerics, "detect_cpu", lambda: AMX_XEON)
    policy = make_policy(inference_dtype="auto").eval()
    policy.predict_action_chunk(frame_batch())
    assert policy.model.expert.action_in.weight.dtype == torch.bfloat16
    policy.train()
    assert policy.model.expert.action_in.weight.dtype == torch.float32


def test_cpu_preset_trains_under_autocast_only_with_native_bf16():
    from smolmem.training.presets import preset_args

    assert "--policy.use_amp=true" in preset_args("nano-cpu", AMX_XEON)
    fp32 = preset_args("nano-cpu", ZEN3)
    assert "--policy.use_amp=false" in fp32 and "--policy.inference_dtype=auto" in fp32
    assert not any("bfloat16" in a for a in fp32)
    assert preset_args("smolvlm2-gpu", ZEN3).count("--policy.use_amp=true") == 1  # a GPU's bf16 is its own


def test_prefix_cache_written_in_bf16_reads_back_on_an_fp32_path(tmp_path):
    from smolmem.policy.frame_cache import load_prefix_items, pack_prefix, save_prefix_items, unpack_prefix

    policy = make_policy(use_world_model=False).eval()
    inputs = policy.inputs(frame_batch())
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):  # as a bf16 machine encodes it
        enc = policy.encoder.encode(inputs)
    save_prefix_items(dict(enumerate(pack_prefix(enc))), tmp_path / "prefix.safetensors", {"fingerprint": "x"})
    items, meta = load_prefix_items(tmp_path / "prefix.safetensors")
    back = unpack_prefix([items[0]], torch.float32)  # an fp32 machine's language-model dtype
    assert meta["fingerprint"] == "x"
    assert all(k.dtype == torch.float32 and v.dtype == torch.float32 for k, v in back.layer_kv)
    assert back.visual_features.dtype == torch.float32
    torch.testing.assert_close(back.layer_kv[0][0][0], enc.layer_kv[0][0][0].float()[:, :back.layer_kv[0][0].shape[2]],
                               atol=2e-2, rtol=2e-2)
    # and it trains there: the expert reads it in fp32
    ctx = policy.model.context(back, None, None)
    assert policy.model.sample_actions(ctx, 1, policy.action_dim, torch.device("cpu")).dtype == torch.float32


def test_int8_quantises_the_frozen_backbone_only_and_stays_close_to_fp32(monkeypatch):
    monkeypatch.setattr(numerics, "detect_cpu", lambda: ZEN3)
    noise = torch.randn(1, 10, 6, generator=torch.Generator().manual_seed(3))
    fp32 = make_policy().eval()
    int8 = make_policy(inference_dtype="int8").eval()
    assert not any(isinstance(m, torch.ao.nn.quantized.dynamic.Linear) for m in int8.modules())
    ref = fp32.predict_action_chunk(frame_batch(), noise=noise)
    got = int8.predict_action_chunk(frame_batch(), noise=noise)
    frozen = [m for part in int8.model.backbone.frozen_modules() for m in part.modules()]
    assert any(isinstance(m, torch.ao.nn.quantized.dynamic.Linear) for m in frozen)
    assert not any(isinstance(m, torch.ao.nn.quantized.dynamic.Linear) for m in int8.model.expert.modules())
    assert not torch.equal(got, ref) and (got - ref).abs().max() < 0.1 * ref.abs().max()
    with pytest.raises(SmolMemError, match="reload the checkpoint"):
        int8.train()
    assert make_policy(inference_dtype="auto").config.inference_dtype == "auto"  # auto never picks int8
