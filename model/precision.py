"""Where and how precisely the models compute: the device (:func:`pick_device`), and the precision
of training: bf16 autocast where the hardware runs bf16 matmuls fast (CUDA with bf16 support;
CPUs with AMX or AVX512-BF16), fp32 elsewhere.

Only the forward pass of training runs under autocast: matmuls and convolutions in bf16, while
positions are accumulated in fp32 (each step adds a bf16 correction to fp32 positions), and the
losses and metrics are computed in fp32. Evaluation and inference run in fp32.
"""

from __future__ import annotations

import contextlib
from functools import lru_cache

import torch

PRECISIONS = ("auto", "fp32", "bf16")


def pick_device(name: str) -> torch.device:
    """``auto`` -> CUDA when present, else CPU; ``cpu`` or ``cuda`` as named."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@lru_cache(maxsize=1)
def cpu_has_fast_bf16() -> bool:
    """Whether this CPU has AMX-BF16 or AVX512-BF16 (Linux ``/proc/cpuinfo`` flags)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool({"amx_bf16", "avx512_bf16"} & flags)
    except OSError:
        pass
    return False


def resolve(precision: str, device: torch.device) -> str:
    """``auto`` -> ``bf16`` where the device runs it fast, else ``fp32``; others unchanged."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: choose one of {PRECISIONS}")
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_fast_bf16() else "fp32"


def autocast(precision: str, device: torch.device):
    """A context running the enclosed forward pass at ``precision`` (``fp32``: no autocast)."""
    if precision == "bf16":
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
