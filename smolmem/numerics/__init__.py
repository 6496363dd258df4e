"""The numeric path per processor: which dtype the CPU computes fast, and the choice made from it."""

from smolmem.numerics.cpu import (
    BF16,
    FP32,
    INT8,
    CpuReport,
    NumericPath,
    choose_path,
    detect_cpu,
    machine_record,
    resolve_dtype,
    warn_slow_bf16,
)

__all__ = ["BF16", "FP32", "INT8", "CpuReport", "NumericPath", "choose_path", "detect_cpu", "machine_record",
           "resolve_dtype", "warn_slow_bf16"]
