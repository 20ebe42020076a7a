"""Run directories and files: written under a temporary name and renamed, so a killed run leaves
nothing half-written (:func:`staged_dir` for a directory, :func:`atomic_path` for one file); the
rules that decide whether an existing ``--out`` may be replaced (never a directory holding files
the tools did not write); and the ``meta.json`` that makes a run reproducible."""

from __future__ import annotations

import io
import json
import os
import platform
import re
import shutil
import tempfile
import zipfile
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

if TYPE_CHECKING:  # annotations only: gen.scenes itself writes through atomic_path
    import pandas as pd

    from gen.scenes import Scenes


class OutputError(RuntimeError):
    """The output directory cannot be used."""


class NoDataError(RuntimeError):
    """A run produced nothing to write (no vehicle entered, no complete window)."""


RUN_ENTRIES = frozenset({"trajectories.parquet", "scenes.npz", "meta.json", "trajectories.txt", "scenario"})
"""Every name a ``gen-scenes`` or ``gen-ngsim`` run directory holds. A directory holding anything
else holds a user's files and is never replaced, ``--overwrite`` or not."""

TOOLS = {"sumo": "gen-scenes", "ngsim": "gen-ngsim"}
"""The command that writes run directories of each ``meta.json`` ``source``."""


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("trajadapt", "eclipse-sumo", "libsumo", "sumolib", "numpy", "pandas", "pyarrow", "torch"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def check_writable(out: Path, flag: str = "--out", file: bool = False) -> None:
    """Fail early, before any work, if ``out`` (a directory, or with ``file`` a file) cannot be
    created or replaced: it exists as the other kind, or its nearest existing parent is a file or
    not writable."""
    out = Path(out).absolute()
    if file and out.is_dir():
        raise OutputError(f"{flag} {out}: is a directory, not a file")
    if not file and out.exists() and not out.is_dir():
        raise OutputError(f"{flag} {out}: exists and is not a directory")
    base = out.parent
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        raise OutputError(f"{flag} {out}: {base} is a file, not a directory")
    try:  # a real probe: permission bits say little to root or on read-only mounts
        fd, probe = tempfile.mkstemp(prefix=".trajadapt-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{flag} {out}: {base} is not writable ({e.strerror})") from None


def read_meta(directory: Path) -> dict | None:
    """A run directory's ``meta.json``; None where there is none; :class:`OutputError` where it
    is not a JSON object."""
    p = Path(directory) / "meta.json"
    if not p.is_file():
        return None
    try:
        meta = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise OutputError(f"{p}: unreadable ({e})") from None
    if not isinstance(meta, dict):
        raise OutputError(f"{p}: not a JSON object")
    return meta


def _differences(request: dict, recorded: dict | None) -> list[str]:
    """``key: THERE there, HERE here`` for each of ``request``'s settings ``recorded`` does not share."""
    if recorded is None:
        return ["its settings are not recorded"]

    def show(v) -> str:
        s = json.dumps(v, sort_keys=True, separators=(",", ":"), default=str)
        return s if len(s) <= 60 else s[:57] + "..."

    out = []
    for k, v in request.items():
        here, there = json.loads(json.dumps(v, default=str)), recorded.get(k)
        if here != there:
            out.append(f"{k}: {show(there)} there, {show(here)} here")
    return out


def check_replaceable(out: Path, source: str, request: dict, recorded: Callable[[dict], dict | None],
                      overwrite: bool = False, flag: str = "--out") -> None:
    """Raise :class:`OutputError` unless a run of ``source`` may write ``out``: it is absent or
    empty, or it holds only what the tools write (:data:`RUN_ENTRIES`) and its ``meta.json`` is
    a finished run of ``source`` whose settings (``recorded(meta)``) are ``request``. With
    ``overwrite`` any run directory of the tools may be replaced; a directory holding other files
    never is."""
    out = Path(out)
    tool = TOOLS[source]
    if out.is_symlink():
        raise OutputError(f"{flag} {out}: is a symbolic link; give the directory it points to")
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputError(f"{flag} {out}: exists and is not a directory")
    names = sorted(p.name for p in out.iterdir())
    foreign = [n for n in names if n not in RUN_ENTRIES]
    if foreign:
        shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
        raise OutputError(f"{flag} {out}: holds files {tool} did not write ({shown}); it is never replaced, "
                          f"even with --overwrite: choose another {flag}")
    if not names or overwrite:
        return
    try:
        meta = read_meta(out)
    except OutputError as e:
        raise OutputError(f"{flag} {out}: {e}; pass --overwrite to replace it") from None
    if meta is None:
        raise OutputError(f"{flag} {out}: not a finished run (no meta.json); pass --overwrite to replace it")
    if meta.get("source") != source:
        other = TOOLS.get(meta.get("source"), f"source {meta.get('source')!r}")
        raise OutputError(f"{flag} {out}: holds a {other} run, not a {tool} run; pass --overwrite to replace it")
    diff = _differences(request, recorded(meta))
    if diff:
        raise OutputError(f"{flag} {out}: holds a {tool} run with other settings ({'; '.join(diff)}); "
                          f"pass --overwrite to replace it, or choose another {flag}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process, or a platform that cannot tell: leave it alone
    return True


def _staged(out: Path, what: str, pid: int | None = None) -> Path:
    return out.with_name(f".{out.name}.{what}-{os.getpid() if pid is None else pid}")


def clean_stale(out: Path) -> list[Path]:
    """Remove the hidden ``.NAME.tmp-PID`` directories :func:`staged_dir` left for ``out`` when
    its process was killed (only those whose process is gone); a ``.NAME.old-PID`` (a previous
    run set aside for the swap) goes back to ``NAME`` where the swap was cut short, else it is
    removed. Returns what was removed or restored."""
    out = Path(out)
    if not out.parent.is_dir():
        return []
    pattern = re.compile(rf"\.{re.escape(out.name)}\.(tmp|old)-([1-9][0-9]*)")
    done = []
    for p in out.parent.iterdir():
        m = pattern.fullmatch(p.name)
        if m is None or p.is_symlink() or not p.is_dir():
            continue
        pid = int(m[2])
        if pid == os.getpid() or _alive(pid):
            continue
        if m[1] == "old" and not out.exists():
            p.rename(out)
        else:
            shutil.rmtree(p, ignore_errors=True)
        done.append(p)
    return done


@contextmanager
def staged_dir(out: Path, guard: Callable[[], None] | None = None):
    """Yield a temporary sibling of ``out``; on success it replaces ``out``, on failure (or
    Ctrl-C) it is removed. ``guard``, called just before the swap, may refuse it by raising
    (``out`` may have changed while the run was made). Stale temporaries of killed runs are
    removed first (:func:`clean_stale`)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(out)
    tmp = _staged(out, "tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    old = None
    try:
        yield tmp
        if guard is not None:
            guard()
        if out.exists():
            old = _staged(out, "old")
            if old.exists():
                shutil.rmtree(old)
            out.rename(old)
        try:
            tmp.rename(out)
        except BaseException:
            if old is not None and not out.exists():
                old.rename(out)  # the previous run back in place
                old = None
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield ``NAME.tmp`` beside ``path`` to write; on success it replaces ``path`` (one rename, so
    readers see the old file or the new one, never half of one), on failure or Ctrl-C it is
    removed and ``path`` is left as it was."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        yield tmp
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """``path.write_text(text)`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """``arrays`` as one ``.npz`` (deflated, members in name order, fixed timestamps, no pickles),
    atomically: the same arrays give the same bytes."""
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype.kind == "O":
                arr = arr.astype(str)
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr) if arr.ndim else arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue(), compresslevel=1)


def write_json(path: Path, obj: dict) -> None:
    """``obj`` as indented, key-sorted JSON, atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def write_run(directory: Path, table: pd.DataFrame, scenes: Scenes, meta: dict) -> None:
    """The three outputs of a run (table, scenes, metadata) into ``directory``."""
    table.to_parquet(directory / "trajectories.parquet", index=False, compression="zstd")
    scenes.save(directory / "scenes.npz")
    write_json(directory / "meta.json", meta)
