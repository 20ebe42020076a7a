"""Content keys: the one way every cache, run, cell and round key of the pipeline is hashed.

A key is the first 16 hex digits of a sha256: of an object's JSON with sorted keys
(:func:`content_key`, values JSON does not hold written as ``str()``), of a stream of bytes
(:func:`bytes_key`) or of files' contents (:func:`files_key`). Simulated runs
(:meth:`gen.simulate.RunSpec.key`), replays (:meth:`sumo_scenarios.replay.Replay.digest`), study
cells and data caches (:mod:`study.data`, :mod:`study.cells`) and calibration validations
(``gen.calibration.stages``) are keyed with these, and recorded outputs are found again by them,
so a change here changes every key (``tests/test_keys.py`` pins their values).

At the bottom of the import order: it imports nothing of the package.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

KEY_DIGITS = 16
"""Hex digits of a key (64 bits)."""

_BLOCK = 1 << 20
"""Bytes read from a file at a time, so large files are hashed without holding them."""


def bytes_key(chunks: Iterable[bytes], digits: int = KEY_DIGITS) -> str:
    """The key of the concatenation of ``chunks`` (``digits`` hex digits; 64: the whole sha256)."""
    h = hashlib.sha256()
    for c in chunks:
        h.update(c)
    return h.hexdigest()[:digits]


def content_key(obj) -> str:
    """The key of ``obj``'s JSON, keys sorted (tuples as lists, other non-JSON values as ``str()``)."""
    return bytes_key([json.dumps(obj, sort_keys=True, default=str).encode()])


def file_chunks(path: Path, name: bool = False) -> Iterable[bytes]:
    """The bytes of the file at ``path`` in blocks, after its name (``path.name``) where ``name``."""
    if name:
        yield Path(path).name.encode()
    with open(path, "rb") as fh:
        yield from iter(lambda: fh.read(_BLOCK), b"")


def files_key(paths: Iterable[Path], names: bool = False, digits: int = KEY_DIGITS) -> str:
    """The key of the files' contents in order, each after its name where ``names``."""
    return bytes_key((c for p in paths for c in file_chunks(p, names)), digits)
