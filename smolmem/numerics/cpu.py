"""What this CPU computes natively, and the numeric path smolmem takes on it (bf16 or fp32).

bf16 matrix products are fast only where the processor has them in hardware: x86 with AVX-512 BF16 (AMD Zen 4 and 5,
some Xeons) or AMX, ARM with FEAT_BF16. Elsewhere (AMD Zen 2/3, most Intel laptops, older Xeons) PyTorch emulates
them, and a bf16 matmul runs tens of times slower than fp32 (`benchmarks/cpu_numerics.py` measures it). So smolmem uses
bf16 (training autocast, inference weights) only where it is native and fp32 elsewhere; a user who asks for
bf16 on a CPU without it gets it, with one warning that says the cost and the fix.

`ONEDNN_MAX_CPU_ISA` and `ATEN_CPU_CAPABILITY` below AVX-512 hold PyTorch to AVX2 on any x86 machine; the
report honours them, so an AMX Xeon run that way is treated as the AVX2 machine it imitates.
"""

from __future__ import annotations

import functools
import logging
import os
import platform
from dataclasses import asdict, dataclass
from pathlib import Path

logger = logging.getLogger(__name__)

BF16 = "bfloat16"
FP32 = "float32"
AUTO = "auto"
INT8 = "int8"  # dynamic int8 of the frozen backbone's linear layers (inference only; opt-in, never chosen by auto)
DTYPES = (AUTO, FP32, BF16, INT8)
# The flags of /proc/cpuinfo that decide the path, and the ones shown for the record.
X86_BF16 = ("avx512_bf16", "amx_bf16")
ARM_BF16 = ("bf16",)
SHOWN = ("avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8",
         "avx512_fp16", "asimd", "asimddp", "asimdhp", "bf16", "i8mm", "sve")
_HELD_BELOW_AVX512 = ("avx", "sse41", "sse4_1", "default")  # and every "avx2..." value


@dataclass(frozen=True)
class CpuReport:
    """The processor as PyTorch will use it: model name, architecture, the ISA flags that matter, and
    whether an environment variable holds PyTorch below what the hardware has."""

    model: str
    arch: str
    cores: int
    flags: tuple[str, ...]
    torch_capability: str  # torch.backends.cpu.get_cpu_capability(): AVX2, AVX512, NEON, SVE256, DEFAULT
    held_to: str | None = None  # e.g. "ONEDNN_MAX_CPU_ISA=AVX2"
    # x86 "cpu family" and "model": a virtual machine's model name may be only "AMD EPYC", and these tell
    # its generation (family 23 is Zen 2, 25 Zen 3/4, 26 Zen 5)
    family: str = ""

    @property
    def native_bf16(self) -> bool:
        if self.held_to:
            return False
        wanted = ARM_BF16 if self.arch in ("aarch64", "arm64") else X86_BF16
        return any(f in self.flags for f in wanted)

    @property
    def name(self) -> str:
        """The model name with its x86 family and model where known: "AMD EPYC (family 26, model 2)"."""
        return f"{self.model} ({self.family})" if self.family else self.model

    @property
    def isa(self) -> str:
        """A short line for tables: the capability PyTorch runs at and the bf16 units present."""
        extra = [f for f in ("avx512_bf16", "amx_bf16", "bf16") if f in self.flags]
        held = f", held by {self.held_to}" if self.held_to else ""
        return f"{self.torch_capability}" + (f" + {' + '.join(extra)}" if extra else "") + held

    def to_dict(self) -> dict:
        return {**asdict(self), "name": self.name, "native_bf16": self.native_bf16, "isa": self.isa}


@dataclass(frozen=True)
class NumericPath:
    """The dtype the frozen parts run in (inference weights, training autocast) on one CPU, and why."""

    dtype: str  # BF16 or FP32
    reason: str
    cpu: CpuReport

    @property
    def bf16(self) -> bool:
        return self.dtype == BF16

    def to_dict(self) -> dict:
        return {"dtype": self.dtype, "reason": self.reason, "cpu": self.cpu.to_dict()}


def parse_cpuinfo(text: str) -> tuple[str, set[str], str]:
    """(model name, flags, "family F, model M" or "") from the text of /proc/cpuinfo (its first processor)."""
    model, flags, numbers = "", set(), {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key in ("model name", "hardware", "cpu model") and not model:
            model = value.strip()
        elif key in ("flags", "features") and not flags:
            flags = set(value.split())
        elif key in ("cpu family", "model") and key not in numbers:
            numbers[key] = value.strip()
    family = f"family {numbers['cpu family']}, model {numbers.get('model', '?')}" if "cpu family" in numbers else ""
    return model, flags, family


def _cpuinfo() -> tuple[str, set[str], str]:
    try:
        return parse_cpuinfo(Path("/proc/cpuinfo").read_text())
    except OSError:
        return "", set(), ""


def _held_to() -> str | None:
    for var in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY"):
        value = os.environ.get(var, "").strip().lower()
        if value.startswith("avx2") or value in _HELD_BELOW_AVX512:
            return f"{var}={os.environ[var]}"
    return None


@functools.lru_cache(maxsize=1)
def detect_cpu() -> CpuReport:
    """This machine's report (read once per process)."""
    import torch

    model, flags, family = _cpuinfo()
    try:  # PyTorch's own view, where /proc/cpuinfo lacks the flags (macOS, some containers)
        if torch._C._cpu._is_avx512_bf16_supported():
            flags.add("avx512_bf16")
        if torch._C._cpu._is_amx_tile_supported():
            flags.add("amx_tile")
    except AttributeError:
        pass
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except AttributeError:
        capability = "unknown"
    return CpuReport(model=model or platform.processor() or platform.machine(), arch=platform.machine().lower(),
                     cores=os.cpu_count() or 1, flags=tuple(f for f in SHOWN if f in flags),
                     torch_capability=capability, held_to=_held_to(), family=family)


def choose_path(cpu: CpuReport | None = None) -> NumericPath:
    """bf16 where the CPU computes it natively, fp32 everywhere else."""
    cpu = cpu or detect_cpu()
    if cpu.native_bf16:
        units = [f for f in ("amx_bf16", "avx512_bf16", "bf16") if f in cpu.flags]
        return NumericPath(BF16, f"native bf16 ({', '.join(units)})", cpu)
    why = f"held to {cpu.held_to}" if cpu.held_to else f"no native bf16 ({cpu.torch_capability})"
    return NumericPath(FP32, f"{why}: bf16 would be emulated, tens of times slower", cpu)


def resolve_dtype(requested: str, cpu: CpuReport | None = None, what: str = "--policy.inference_dtype") -> str:
    """`auto` becomes this CPU's path; an explicit dtype is kept as asked (bf16 where it is emulated gets
    `warn_slow_bf16` from whatever applies it)."""
    if requested not in DTYPES:
        raise ValueError(f"{what} must be one of {', '.join(DTYPES)}, got {requested!r}")
    return choose_path(cpu).dtype if requested == AUTO else requested


_warned: set[str] = set()


def warn_slow_bf16(what: str, cpu: CpuReport | None = None) -> bool:
    """Once per process and setting: warn that bf16 is emulated on this CPU. Returns whether it warned."""
    cpu = cpu or detect_cpu()
    if cpu.native_bf16 or what in _warned:
        return False
    _warned.add(what)
    logger.warning(f"{what} on {cpu.name} ({cpu.isa}), which has no native bf16: PyTorch emulates it, many "
                   "times slower than float32 (benchmarks/cpu_numerics.py measures it here). Leave it out: the "
                   "nano-cpu preset and --policy.inference_dtype=auto choose float32 on this CPU")
    return True


def machine_record() -> dict:
    """What every benchmark JSON records about the machine it ran on: the CPU, its instruction sets and the
    numeric path chosen there."""
    import torch

    path = choose_path()
    return {"machine": platform.platform(), "cpu": path.cpu.to_dict(), "numeric_path": path.dtype,
            "numeric_path_reason": path.reason, "torch": torch.__version__, "threads": torch.get_num_threads()}
