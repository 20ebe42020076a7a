"""How the console scripts ask the kernel for memory: numpy's transparent huge pages off, and
glibc's allocator keeping freed memory for the next allocation.

numpy advises the kernel (``madvise``) to back large arrays with 2 MB transparent huge pages. Where
the kernel honours that (``/sys/kernel/mm/transparent_hugepage/enabled`` = ``madvise`` or
``always``) every fresh large array is first zeroed 2 MB at a time on first touch, and the data
path writes mostly fresh arrays once (the table, the windows, the files): measured, that zeroing
was most of ``gen-ngsim``'s time and a fifth of ``gen-scenes``'s (``bench/gen_bench.py`` and
``bench/window_bench.py`` time both settings; docs/benchmarks.md). numpy's switch takes effect at
any time, so each console script's ``main`` calls :func:`configure_memory` first.

glibc's ``malloc`` gives large freed blocks back to the kernel at once (``munmap``, or trimming
the heap's top), so the next array of that size is fresh memory again, faulted in and zeroed page
by page; on the machines measured that first touch costs as much as the work on the array.
:func:`keep_freed_memory` raises glibc's thresholds (``mallopt``) so that freed blocks of up to
32 MiB stay in the process and are reused: ``gen-ngsim`` on a 1.2 M-row file then takes about
0.68-0.92 x the time, 0.87 x in the median of six pairs (``bench/window_bench.py`` times both
settings in fresh processes, alternated; bench/records/window_bench.txt). The resident set stays
near its peak instead of shrinking between allocations, and the peak is higher (1.26-1.57 GB
against 1.03-1.07 GB in that benchmark). Only the console scripts' main processes set it, not
their workers: no benchmark measures it on a training step.
"""

from __future__ import annotations

import ctypes
import os

import numpy as np

ENV = "NUMPY_MADVISE_HUGEPAGE"
"""numpy's own environment variable; where it is set, its value is left to rule."""


def set_huge_pages(enabled: bool) -> bool:
    """Whether numpy asks for huge pages on new large arrays from now on; returns the previous
    setting."""
    core = getattr(np, "_core", None) or np.core
    return bool(core.multiarray._set_madvise_hugepage(bool(enabled)))


M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
"""glibc's ``mallopt`` parameters (malloc.h)."""

KEPT = {M_MMAP_THRESHOLD: 32 << 20, M_TRIM_THRESHOLD: 1 << 30, M_TOP_PAD: 64 << 20}
"""What :func:`keep_freed_memory` sets: blocks up to 32 MiB (glibc's largest mmap threshold) come
from the heap, which is trimmed only where 1 GiB at its top is free, and grows 64 MiB at a time."""

MALLOC_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")
"""glibc's own environment settings of the same (and ``glibc.malloc.`` tunables in
``GLIBC_TUNABLES``); where any is set, it is left to rule."""


def _glibc() -> bool:
    try:
        return os.confstr("CS_GNU_LIBC_VERSION") is not None
    except (ValueError, OSError, AttributeError):
        return False


def keep_freed_memory() -> bool:
    """Raise glibc's allocator thresholds to :data:`KEPT` for this process (where it runs on glibc
    and the environment sets none of its own malloc settings); returns whether all took."""
    if not _glibc() or any(k in os.environ for k in MALLOC_ENV) or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    took = [mallopt(k, v) == 1 for k, v in KEPT.items()]
    return all(took)


def configure_memory() -> None:
    """The console scripts' memory settings: numpy's huge pages off, unless ``NUMPY_MADVISE_HUGEPAGE``
    is set in the environment (set there too, so worker processes start with the same setting);
    glibc keeping freed memory in this process (:func:`keep_freed_memory`)."""
    if ENV not in os.environ:
        os.environ[ENV] = "0"
        set_huge_pages(False)
    keep_freed_memory()
