"""CPU reports of the kinds of machine the project has run on, for tests that fake the processor."""

from smolmem.numerics.cpu import CpuReport

AMX_XEON = CpuReport(model="Intel(R) Xeon(R) Platinum 8488C", arch="x86_64", cores=2,
                     flags=("avx2", "fma", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"), torch_capability="AVX512")
ZEN3 = CpuReport(model="AMD EPYC 7B13", arch="x86_64", cores=2, flags=("avx2", "fma"), torch_capability="AVX2")
# AVX-512 BF16 without AMX: bf16 matmuls measured 4.2-4.5x fp32 there (benchmarks/results/cpu_numerics_avx512_bf16.json)
ZEN5 = CpuReport(model="AMD EPYC", arch="x86_64", cores=2, flags=("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16"),
                 torch_capability="AVX512", family="family 26, model 2")
