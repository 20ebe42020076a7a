"""How the console scripts ask the kernel for memory: numpy's transparent huge pages off.

numpy advises the kernel (``madvise``) to back large arrays with 2 MB transparent huge pages. Where
the kernel honours that (``/sys/kernel/mm/transparent_hugepage/enabled`` = ``madvise`` or
``always``) every fresh large array is first zeroed 2 MB at a time on first touch, and the data
path writes mostly fresh arrays once (the table, the windows, the files): measured, that zeroing
was most of ``gen-ngsim``'s time and a fifth of ``gen-scenes``'s (``bench/gen_bench.py`` and
``bench/window_bench.py`` time both settings; docs/benchmarks.md). numpy's switch takes effect at
any time, so each console script's ``main`` calls :func:`configure_memory` first.
"""

from __future__ import annotations

import os

import numpy as np

ENV = "NUMPY_MADVISE_HUGEPAGE"
"""numpy's own environment variable; where it is set, its value is left to rule."""


def set_huge_pages(enabled: bool) -> bool:
    """Whether numpy asks for huge pages on new large arrays from now on; returns the previous
    setting."""
    core = getattr(np, "_core", None) or np.core
    return bool(core.multiarray._set_madvise_hugepage(bool(enabled)))


def configure_memory() -> None:
    """The console scripts' memory settings: numpy's huge pages off, unless ``NUMPY_MADVISE_HUGEPAGE``
    is set in the environment; set there too, so worker processes start with the same setting."""
    if ENV not in os.environ:
        os.environ[ENV] = "0"
        set_huge_pages(False)
