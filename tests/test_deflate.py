"""The parallel-deflated zip writer behind every ``.npz`` (:mod:`gen.deflate`)."""

import struct
import zipfile

import numpy as np

from gen import deflate
from gen.output import write_npz


def _members(rng):
    smooth = np.cumsum(rng.normal(size=300_000)).astype(np.float32).tobytes()
    return [("a.npy", smooth), ("empty.npy", b""), ("noise.npy", rng.bytes(70_000)), ("b.npy", memoryview(b"x" * 5)),
            ("π-Ω.npy", b"unicode name")]


def _offsets_are_the_file_positions(path):
    """Every central-directory entry's local-header offset, and the directory's own, are where
    those records are in the file (zipfile alone would read an archive shifted by a constant)."""
    raw = path.read_bytes()
    end = raw.rindex(b"PK\x05\x06")
    n, cd_size, cd_at = struct.unpack("<HII", raw[end + 10:end + 20])
    assert cd_at + cd_size == end and raw[cd_at:cd_at + 4] == b"PK\x01\x02"
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
    assert len(infos) == n
    for i in infos:
        assert raw[i.header_offset:i.header_offset + 4] == b"PK\x03\x04"
        name_len = struct.unpack("<H", raw[i.header_offset + 26:i.header_offset + 28])[0]
        assert raw[i.header_offset + 30:i.header_offset + 30 + name_len] == i.filename.encode("utf-8")


def test_blocks_joined_make_one_readable_member_and_the_same_bytes(tmp_path, monkeypatch):
    monkeypatch.setattr(deflate, "BLOCK", 1 << 16)  # several blocks per member
    members = _members(np.random.default_rng(0))
    deflate.write_zip(tmp_path / "x.zip", members)
    with zipfile.ZipFile(tmp_path / "x.zip") as zf:
        assert zf.testzip() is None
        assert zf.namelist() == [n for n, _ in members]  # the UTF-8 name read back as written
        assert all(zf.read(n) == bytes(d) for n, d in members)
        assert all(i.date_time == (1980, 1, 1, 0, 0, 0) and i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
        assert zf.getinfo("a.npy").compress_size < len(members[0][1])  # deflated, not stored
    _offsets_are_the_file_positions(tmp_path / "x.zip")
    deflate.write_zip(tmp_path / "y.zip", members)
    assert (tmp_path / "x.zip").read_bytes() == (tmp_path / "y.zip").read_bytes()
    monkeypatch.setattr("gen.executor.cores", lambda: 1)  # one thread: the same bytes
    deflate.write_zip(tmp_path / "z.zip", members)
    assert (tmp_path / "z.zip").read_bytes() == (tmp_path / "x.zip").read_bytes()


def test_archives_past_plain_zip_fields_are_written_by_zipfile(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    written = []
    real = deflate._write_zipfile
    monkeypatch.setattr(deflate, "_write_zipfile", lambda path, m: written.append(path) or real(path, m))
    smooth, noise = _members(rng), [("noise.npy", rng.bytes(100_000))]
    # the members' own size past the limit; then members within it whose headers and deflate's
    # overhead on incompressible bytes put the layout past it
    for members, limit in ((smooth, sum(len(d) for _, d in smooth)), (noise, 100_001)):
        monkeypatch.setattr(deflate, "_LIMIT", limit)
        deflate.write_zip(tmp_path / f"{limit}.zip", members)
        with zipfile.ZipFile(tmp_path / f"{limit}.zip") as zf:
            assert zf.testzip() is None and all(zf.read(n) == bytes(d) for n, d in members)
    assert len(written) == 2


def test_npz_round_trip(tmp_path):
    arrays = {"pos": np.arange(12, dtype=np.float32).reshape(3, 4), "label": np.array(["i80", "us101"]), "n": np.array(3)}
    write_npz(tmp_path / "s.npz", arrays)
    with np.load(tmp_path / "s.npz", allow_pickle=False) as z:
        assert sorted(z.files) == ["label", "n", "pos"]
        assert all(np.array_equal(z[k], v) and z[k].dtype == v.dtype for k, v in arrays.items())
