"""What the machine computes with: the CPU's vector extensions and whether a device runs
bfloat16 natively. Two machines both called "AMD EPYC" can differ here, and it changes
what runs compute (Cycles picks its kernels by them, so renders of one spec can differ in a
few pixels) and how fast (bfloat16 without AVX-512 BF16 or AMX is emulated: a U-Net step
was 7.4x slower than in float32 on a 2-core AVX2 machine, ``benchmarks/bench_bf16_step.py``)."""

from __future__ import annotations

from functools import lru_cache

VECTOR_UNITS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16")
NATIVE_BF16_UNITS = ("avx512_bf16", "amx_bf16")


@lru_cache(maxsize=1)
def cpu_flags() -> tuple[str, ...] | None:
    """The CPU's feature flags (Linux's ``/proc/cpuinfo``), None where unknown."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), None)
    except OSError:
        return None
    return None if flags is None else tuple(flags)


def cpu_vector_units() -> list[str] | None:
    """Which of :data:`VECTOR_UNITS` the CPU has, None where unknown."""
    flags = cpu_flags()
    return None if flags is None else [u for u in VECTOR_UNITS if u in flags]


def native_bf16(device) -> bool:
    """Whether ``device`` (a ``torch.device``) computes bfloat16 natively: a CUDA GPU that
    supports it, or a CPU with AVX-512 BF16 or AMX (an unknown CPU counts as not)."""
    if device.type == "cuda":
        import torch

        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and any(u in (cpu_flags() or ()) for u in NATIVE_BF16_UNITS)
