"""Run directories and files: written under a temporary name and renamed, so a killed run leaves
nothing half-written (:func:`staged_dir` for a directory, :func:`atomic_path` for one file,
:func:`written_in_order` for a set of files); the ``meta.json`` that makes a run reproducible.

One ownership rule for every command that writes: what it writes is recorded with content hashes
(a run directory's record in its ``meta.json``, :func:`file_record`; loose files in the
directory's :data:`LEDGER`, :func:`note`), and an existing file is replaced only where the record
proves the tools wrote it, unchanged (:func:`check_replaceable` for run directories, :func:`claim`
for loose files); anything else is refused with one line naming it, ``--overwrite`` or not. A run
is complete when every recorded file is present with its hash (:func:`is_complete`)."""

from __future__ import annotations

import io
import json
import os
import platform
import re
import shutil
import tempfile
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

from sumo_scenarios.keys import files_key

if TYPE_CHECKING:  # annotations only: gen.scenes itself writes through atomic_path
    import pandas as pd

    from gen.scenes import Scenes


class OutputError(RuntimeError):
    """The output directory cannot be used."""


class NoDataError(RuntimeError):
    """A run produced nothing to write (no vehicle entered, no complete window)."""


TOOLS = {"sumo": "gen-scenes", "ngsim": "gen-ngsim"}
"""The command that writes run directories of each ``meta.json`` ``source``."""

RECORD_KEY = "written"
"""The key of a run's ``meta.json`` that records what the run wrote: ``{relative name: sha256}``
of every file in the run directory but ``meta.json`` itself (:func:`file_record`)."""

LEDGER = ".trajadapt-written.json"
"""The record of the loose files the commands wrote into a directory they share with other files
(``study results --out``, a study's tables, ``study live``, ``calibration-report``, the shipped
models): ``{file name: {"sha256": ..., "tool": ...}}``. :func:`claim` refuses to replace a file
it does not record with the file's current hash; :func:`note` records what was written."""

STAGING_MARKER = ".trajadapt-staging"
"""The file :func:`staged_dir` puts in its temporary directory at once; :func:`clean_stale`
removes a temporary directory only where it holds this marker."""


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


# ---------------------------------------------------------------- ownership records


def content_hash(path: Path) -> str:
    """The sha256 of a file's bytes (hex)."""
    return files_key([path], digits=64)


def _files_under(directory: Path) -> list[str]:
    """Every file under ``directory`` (symbolic links included, not followed), as sorted relative
    POSIX names."""
    directory = Path(directory)
    out = []
    for root, dirs, files in os.walk(directory):
        r = Path(root)
        out += [(r / f).relative_to(directory).as_posix() for f in files]
        out += [(r / d).relative_to(directory).as_posix() for d in dirs if (r / d).is_symlink()]
    return sorted(out)


def file_record(directory: Path, exclude: tuple[str, ...] = ("meta.json",)) -> dict[str, str]:
    """The ownership record of a run directory the caller has just written: ``{relative name:
    sha256}`` of every file under it but ``exclude`` (its meta, which holds the record)."""
    directory = Path(directory)
    return {n: content_hash(directory / n) for n in _files_under(directory) if n not in exclude}


def unproven(directory: Path, record: dict | None, names: list[str] | None = None) -> list[str]:
    """Of ``names`` (default: every file under ``directory``), those present that ``record`` does
    not hold with their current content: files the tools cannot prove they wrote."""
    directory = Path(directory)
    record = record if isinstance(record, dict) else {}
    names = _files_under(directory) if names is None else names
    out = []
    for n in names:
        p = directory / n
        if not (p.exists() or p.is_symlink()):
            continue
        if p.is_symlink() or not p.is_file() or record.get(n) != content_hash(p):
            out.append(n)
    return out


def incomplete(directory: Path, record: dict | None) -> list[str]:
    """What a run directory lacks to be complete: every file of its ``record`` present with its
    recorded hash (``["its record"]`` where there is none). Empty: the run is complete."""
    if not isinstance(record, dict) or not record:
        return ["its record of written files"]
    directory = Path(directory)
    return [n for n, h in sorted(record.items())
            if not (directory / n).is_file() or (directory / n).is_symlink() or content_hash(directory / n) != h]


def run_record(meta: dict | None) -> dict | None:
    """The ownership record a run's ``meta.json`` holds (None where it holds none)."""
    rec = meta.get(RECORD_KEY) if isinstance(meta, dict) else None
    return rec if isinstance(rec, dict) and all(isinstance(v, str) for v in rec.values()) else None


def is_complete(directory: Path, meta: dict | None = None) -> bool:
    """A run directory is complete when every file its ``meta.json`` records is present with its
    hash (not because ``meta.json`` exists)."""
    if meta is None:
        try:
            meta = read_meta(directory)
        except OutputError:
            return False
    return meta is not None and not incomplete(directory, run_record(meta))


def _shown(names: list[str]) -> str:
    return ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")


def _ledger(directory: Path) -> dict:
    p = Path(directory) / LEDGER
    try:
        js = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return js if isinstance(js, dict) else {}


def claim(paths, flag: str, tool: str) -> None:
    """Refuse (:class:`OutputError`, one line naming the file and ``flag``) to replace any of
    ``paths`` that exists and is not recorded, with its current content, in the :data:`LEDGER` of
    its directory: a file the tools did not write, or one changed since. Call before any work."""
    for p in map(Path, paths):
        if not (p.exists() or p.is_symlink()):
            continue
        entry = _ledger(p.parent).get(p.name)
        if (p.is_symlink() or not p.is_file() or not isinstance(entry, dict)
                or entry.get("sha256") != content_hash(p)):
            raise OutputError(f"{flag}: {p} exists and was not written by {tool} (or has changed since); it is "
                              f"never replaced: move it away or choose another {flag}")


def note(paths, tool: str) -> None:
    """Record ``paths`` (just written by ``tool``) in the :data:`LEDGER` of their directories;
    entries of files that are gone are dropped."""
    by_dir: dict[Path, list[Path]] = {}
    for p in map(Path, paths):
        by_dir.setdefault(p.parent, []).append(p)
    for d, ps in by_dir.items():
        led = {k: v for k, v in _ledger(d).items() if (d / k).is_file()}
        for p in ps:
            led[p.name] = {"sha256": content_hash(p), "tool": tool}
        write_json(d / LEDGER, led)


def forget_stale(directory: Path, keep, patterns: tuple[str, ...], tool: str) -> list[Path]:
    """Remove the files matching ``patterns`` in ``directory`` that ``tool`` wrote earlier (its
    :data:`LEDGER` records them, unchanged) and did not write this time (not in ``keep``): the
    outputs of earlier settings. Files it cannot prove it wrote are left alone."""
    directory = Path(directory)
    keep = {Path(k).name for k in keep}
    led = _ledger(directory)
    gone = []
    for pat in patterns:
        for p in sorted(directory.glob(pat)):
            e = led.get(p.name)
            if (p.name not in keep and p.is_file() and not p.is_symlink() and isinstance(e, dict)
                    and e.get("tool") == tool and e.get("sha256") == content_hash(p)):
                p.unlink()
                gone.append(p)
    if gone:
        write_json(directory / LEDGER, {k: v for k, v in led.items() if (directory / k).is_file()})
    return gone


@contextmanager
def owned_outputs(directory: Path, patterns: tuple[str, ...], tool: str, flag: str = "--out") -> Iterator[None]:
    """Around a command that writes loose files matching ``patterns`` into ``directory`` (a study's
    tables, a report's Markdown and figures): before it, every existing match must be one ``tool``
    recorded (:func:`claim`); after it succeeds, the matches it wrote are recorded (:func:`note`)
    and the ones it wrote on an earlier run but not now (outputs of earlier settings) are removed
    (:func:`forget_stale`). What it wrote is told by modification time against a probe file made
    in ``directory`` at the start (the file system's own clock)."""
    directory = Path(directory)
    claim(sorted({p for pat in patterns for p in directory.glob(pat)}), flag, tool)
    existed = directory.is_dir()
    t0 = 0  # a directory made by the block holds only what it wrote
    if existed:
        fd, probe = tempfile.mkstemp(prefix=".trajadapt-start-", dir=directory)
        os.close(fd)
        try:
            t0 = os.stat(probe).st_mtime_ns
        finally:
            os.unlink(probe)
    try:
        yield
    except BaseException:
        if not existed and directory.is_dir() and not any(directory.iterdir()):
            directory.rmdir()  # nothing written: no empty --out left behind
        raise
    now = sorted({p for pat in patterns for p in directory.glob(pat)
                  if p.is_file() and not p.is_symlink() and p.stat().st_mtime_ns >= t0})
    note(now, tool)
    forget_stale(directory, now, patterns, tool)


@contextmanager
def written_in_order(paths, tool: str) -> Iterator[dict[Path, Path]]:
    """Yield ``{path: temporary name}`` for a set of files to write; once the block succeeds every
    temporary is renamed onto its path and the set recorded (:func:`note`); on failure or Ctrl-C
    the temporaries are removed and the paths are left as they were. A path whose temporary the
    block did not write loses an earlier run's file there (only one the ledger proves ours)."""
    tmps = {Path(p): Path(p).with_name(f".{Path(p).name}.tmp-{os.getpid()}") for p in paths}
    try:
        yield tmps
        for p, t in tmps.items():
            if t.is_file():
                t.replace(p)
            elif p.is_file() and _ledger(p.parent).get(p.name, {}).get("sha256") == content_hash(p):
                p.unlink()  # not written this time (nothing to write): an earlier run's would not match the set
    except BaseException:
        for t in tmps.values():
            t.unlink(missing_ok=True)
        raise
    note([p for p in tmps if p.is_file()], tool)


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
    empty, or every file in it is one the tools provably wrote (its ``meta.json`` is a run's and
    records each other file with its current hash, :func:`unproven`) and that run's settings
    (``recorded(meta)``) are ``request``. With ``overwrite`` a run of other settings or of the
    other tool may be replaced; a directory holding anything else never is, whatever its names."""
    out = Path(out)
    tool = TOOLS[source]
    if out.is_symlink():
        raise OutputError(f"{flag} {out}: is a symbolic link; give the directory it points to")
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputError(f"{flag} {out}: exists and is not a directory")
    names = _files_under(out)
    if not names:
        return
    try:
        meta = read_meta(out)
    except OutputError:
        meta = None
    rec = run_record(meta) if isinstance(meta, dict) and meta.get("source") in TOOLS else None
    foreign = names if rec is None else unproven(out, rec, [n for n in names if n != "meta.json"])
    if foreign:
        raise OutputError(f"{flag} {out}: holds files {tool} did not write or that changed since ({_shown(sorted(foreign))}); "
                          f"it is never replaced, even with --overwrite: move them away or choose another {flag}")
    if overwrite:
        return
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
    its process was killed (only those whose process is gone and that hold
    :data:`STAGING_MARKER`); a ``.NAME.old-PID`` (a previous run set aside for the swap) goes back
    to ``NAME`` where the swap was cut short, else it is removed if it is a run the tools provably
    wrote (:func:`unproven`). Anything else of those names is a user's and is left alone. Returns
    what was removed or restored."""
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
        elif m[1] == "tmp" and (p / STAGING_MARKER).is_file() and not (p / STAGING_MARKER).is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        elif m[1] == "old" and _provably_run(p):
            shutil.rmtree(p, ignore_errors=True)
        else:
            continue
        done.append(p)
    return done


def _provably_run(directory: Path) -> bool:
    """Every file in ``directory`` written by the tools: a run's ``meta.json`` recording the others."""
    try:
        meta = read_meta(directory)
    except OutputError:
        return False
    rec = run_record(meta)
    return rec is not None and not unproven(directory, rec, [n for n in _files_under(directory) if n != "meta.json"])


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
    if tmp.exists():  # this very process's own, from an earlier call cut short
        if not (tmp / STAGING_MARKER).is_file():
            raise OutputError(f"{tmp}: exists and is not a temporary directory of the tools; move it away")
        shutil.rmtree(tmp)
    tmp.mkdir()
    (tmp / STAGING_MARKER).write_text("a temporary directory of trajadapt; removed when its run ends\n")
    old = None
    try:
        yield tmp
        (tmp / STAGING_MARKER).unlink()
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
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")  # hidden and per process: never a user's NAME.tmp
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
    """``arrays`` as one ``.npz`` (deflated on every core by :func:`gen.deflate.write_zip`, members
    in name order, fixed timestamps, no pickles), atomically: the same arrays give the same bytes."""
    from gen.deflate import write_zip

    members = []
    for name in sorted(arrays):
        arr = np.asarray(arrays[name])
        if arr.dtype.kind == "O":
            arr = arr.astype(str)
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.ascontiguousarray(arr) if arr.ndim else arr, allow_pickle=False)
        members.append((f"{name}.npy", buf.getbuffer()))
    with atomic_path(path) as tmp:
        write_zip(tmp, members)


def write_json(path: Path, obj: dict) -> None:
    """``obj`` as indented, key-sorted JSON, atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def write_run(directory: Path, table: pd.DataFrame, scenes: Scenes, meta: dict) -> None:
    """The outputs of a run (table, scenes) into ``directory`` beside what is there already
    (``scenario/``, ``trajectories.txt``), then ``meta.json`` with the record of every one of them
    (:data:`RECORD_KEY`, :func:`file_record`): ``meta`` gains the record. The table and the scenes
    are written at once, the table's parquet in a second thread (Arrow's encoding and zlib's
    compression both run without the GIL); each file's bytes are its own alone."""
    from concurrent.futures import ThreadPoolExecutor, wait

    pool = ThreadPoolExecutor(1)
    parquet = pool.submit(table.to_parquet, directory / "trajectories.parquet", index=False, compression="zstd")
    try:
        scenes.save(directory / "scenes.npz")
    finally:
        # the thread writes into the caller's staging directory: it ends before anything unwinds
        # (a Ctrl-C or SIGTERM meanwhile is raised once it has)
        stop = None
        while not parquet.done():
            try:
                wait([parquet])
            except BaseException as e:  # noqa: B036 - re-raised below
                stop = stop or e
        pool.shutdown()
        if stop is not None:
            raise stop
    parquet.result()  # its error, if any, raised here
    meta[RECORD_KEY] = file_record(directory, ("meta.json", STAGING_MARKER))
    write_json(directory / "meta.json", meta)
