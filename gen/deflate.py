"""A zip archive of deflated members, compressed on every core: what :func:`gen.output.write_npz`
writes ``.npz`` files with.

zlib compresses one stream on one core, and a run's ``scenes.npz`` is mostly one large member
(``pos.npy``). Here each member is cut into blocks of :data:`BLOCK` bytes, each block deflated on
its own (as pigz does: a fresh compressor per block, every block but a member's last ended with a
sync flush, so the blocks' raw deflate streams joined are the member's one stream), the blocks of
all members in a thread pool (zlib runs without the GIL). The archive is plain zip (no zip64, no
data descriptors, fixed timestamps and attributes): ``zipfile`` and ``numpy.load`` read it, and the
same members give the same bytes with any number of threads (and the same zlib build).
Archives too large for plain zip fields (4 GiB) are written by ``zipfile`` itself, one thread.
All members' compressed blocks are held until the archive is written: about the compressed
archive's size beside the members.
"""

from __future__ import annotations

import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

BLOCK = 1 << 22
"""Bytes per independently deflated block (4 MiB: the ratio stays within a fraction of a per cent
of one stream's)."""

LEVEL = 1
"""zlib's compression level."""

_DOS_DATE = (0 << 9) | (1 << 5) | 1  # 1980-01-01, zipfile's earliest date
_DOS_TIME = 0
_ATTR = 0o600 << 16  # what zipfile.writestr gives a member: rw for the owner
_VERSION = 20  # 2.0: deflate
_MADE_BY = (3 << 8) | _VERSION  # Unix
_LIMIT = 0xFFFFFFFF


def _deflate(block: memoryview, last: bool) -> bytes:
    c = zlib.compressobj(LEVEL, zlib.DEFLATED, -15)
    return c.compress(block) + c.flush(zlib.Z_FINISH if last else zlib.Z_SYNC_FLUSH)


def write_zip(path: str | Path, members: list[tuple[str, bytes]]) -> None:
    """Write ``members`` (name, content), in that order, as a zip archive of deflated members to
    ``path`` (a new file: the caller makes it atomic)."""
    from gen.executor import cores

    if sum(len(d) for _, d in members) >= _LIMIT or len(members) >= 0xFFFF:
        return _write_zipfile(path, members)
    pool = ThreadPoolExecutor(min(cores(), 8))
    try:
        jobs = []
        for _, data in members:
            view = memoryview(data)
            blocks = [pool.submit(_deflate, view[s:s + BLOCK], s + BLOCK >= len(view)) for s in range(0, max(len(view), 1), BLOCK)]
            jobs.append((pool.submit(zlib.crc32, view), blocks))
        packed = [(crc.result(), [b.result() for b in blocks]) for crc, blocks in jobs]
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown()
    names = [name.encode("utf-8") for name, _ in members]
    sizes = [sum(len(b) for b in blocks) for _, blocks in packed]
    end = sum(30 + len(n) + z for n, z in zip(names, sizes)) + sum(46 + len(n) for n in names)
    if end + 22 >= _LIMIT:  # offsets past plain zip's fields: zipfile's zip64
        return _write_zipfile(path, members)
    with open(path, "wb") as f:
        central, offset = [], 0
        for (name, data), raw, size, (crc, blocks) in zip(members, names, sizes, packed):
            flags = 0 if name.isascii() else 0x800  # bit 11: the name is UTF-8
            fields = (_VERSION, flags, zlib.DEFLATED, _DOS_TIME, _DOS_DATE, crc, size, len(data))
            f.write(struct.pack("<I5H3I2H", 0x04034B50, *fields, len(raw), 0) + raw)
            f.writelines(blocks)
            central.append(struct.pack("<I6H3I5H2I", 0x02014B50, _MADE_BY, *fields, len(raw), 0, 0, 0, 0, _ATTR, offset) + raw)
            offset += 30 + len(raw) + size
        cd = b"".join(central)
        f.write(cd + struct.pack("<I4H2IH", 0x06054B50, 0, 0, len(members), len(members), len(cd), offset, 0))


def _write_zipfile(path: str | Path, members: list[tuple[str, bytes]]) -> None:
    """The same archive by ``zipfile`` (zip64 where it needs it), on one thread."""
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, data in members:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, data, compresslevel=LEVEL)
