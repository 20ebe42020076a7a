"""Run directories: written under a temporary name and renamed, so a killed run leaves nothing
half-written, plus the ``meta.json`` that makes a run reproducible."""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

import pandas as pd

from gen.scenes import Scenes


class OutputError(RuntimeError):
    """The output directory cannot be used."""


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("trajadapt", "eclipse-sumo", "libsumo", "sumolib", "numpy", "pandas", "pyarrow", "torch"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def check_writable(out: Path) -> None:
    """Fail early, before any work, if ``out``'s parent cannot take a new directory."""
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    base = out.parent
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        raise OutputError(f"--out {out}: {base} is a file, not a directory")
    try:  # a real probe: permission bits say little to root or on read-only mounts
        fd, probe = tempfile.mkstemp(prefix=".trajadapt-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"--out {out}: {base} is not writable ({e.strerror})") from None


@contextmanager
def staged_dir(out: Path):
    """Yield a temporary sibling of ``out``; on success it replaces ``out``, on failure it is removed."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)


def write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
    tmp.replace(path)


def write_run(directory: Path, table: pd.DataFrame, scenes: Scenes, meta: dict) -> None:
    """The three outputs of a run (table, scenes, metadata) into ``directory``."""
    table.to_parquet(directory / "trajectories.parquet", index=False, compression="zstd")
    scenes.save(directory / "scenes.npz")
    write_json(directory / "meta.json", meta)


def read_meta(directory: Path) -> dict | None:
    p = Path(directory) / "meta.json"
    if not p.exists():
        return None
    return json.loads(p.read_text())

