"""Data-path pieces against what they replace, alternated in one process:

1. ``scenes.npz`` of a run written by :func:`gen.output.write_npz` (members deflated in blocks on
   every core, :mod:`gen.deflate`) against ``zipfile`` deflating each member in one stream at the
   same level;
2. a raw NGSIM text file's bytes parsed through :func:`gen.ngsim.read._read_text` (a sealed
   in-memory copy read by path, where pandas' parallel reader runs) against ``pandas.read_csv`` of
   the same bytes from a buffer.

    python bench/data_path_bench.py RUN_DIR RAW_FILE [--rounds 6]

RUN_DIR: a gen-scenes output (its ``scenes.npz``); RAW_FILE: an 18-column raw NGSIM text file
(``bench/window_bench.py`` makes a 1.2 M-row one).
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd


def _zipfile_npz(path: Path, arrays: dict) -> None:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue(), compresslevel=1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("run", type=Path)
    p.add_argument("raw", type=Path)
    p.add_argument("--rounds", type=int, default=6)
    a = p.parse_args(argv)
    from gen.memory import configure_memory
    from gen.ngsim.fileformat import RAW_COLUMNS
    from gen.ngsim.read import _read_text
    from gen.output import write_npz
    from gen.scenes import load_scenes

    configure_memory()
    sc = load_scenes(a.run)
    arrays = {**sc._arrays(), "history": np.array(sc.history, np.int32), "dt_s": np.array(sc.dt_s)}
    data = a.raw.read_bytes()
    kw = dict(sep=r"\s+", header=None, names=RAW_COLUMNS, engine="c")
    t_new, t_old, p_new, p_old = [], [], [], []
    with tempfile.TemporaryDirectory() as td:
        for _ in range(a.rounds):
            t = time.perf_counter(); write_npz(Path(td) / "new.npz", arrays); t_new.append(time.perf_counter() - t)
            t = time.perf_counter(); _zipfile_npz(Path(td) / "old.npz", arrays); t_old.append(time.perf_counter() - t)
            t = time.perf_counter(); _read_text(data, **kw); p_new.append(time.perf_counter() - t)
            t = time.perf_counter(); pd.read_csv(io.BytesIO(data), **kw); p_old.append(time.perf_counter() - t)
        sizes = os.path.getsize(Path(td) / "new.npz"), os.path.getsize(Path(td) / "old.npz")
    print(f"scenes.npz of {a.run} ({len(sc):,} scenes): write_npz {np.median(t_new):.3f} s, zipfile {np.median(t_old):.3f} s "
          f"= {np.median(t_old) / np.median(t_new):.2f} x as long; {sizes[0]:,} against {sizes[1]:,} bytes "
          f"(medians of {a.rounds} alternated rounds)")
    print(f"parse of {a.raw} ({len(data) / 2**20:.0f} MiB): in-memory copy by path {np.median(p_new):.3f} s, buffer "
          f"{np.median(p_old):.3f} s = {np.median(p_new) / np.median(p_old):.2f} x the buffer's time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
