"""Every cache, cell and round key keeps its value: recorded outputs, caches, ownership ledgers and
calibration round identities are found again by these keys, so a change to how a key is hashed
must leave each value as it was. The values below were computed by the code before the keys
shared :mod:`sumo_scenarios.keys`."""

from pathlib import Path

import pytest

from gen.output import content_hash
from gen.scenes import WindowConfig, extract_scenes
from sumo_scenarios.keys import bytes_key, content_key, files_key
from tests.factories import make_table


def test_content_key_values():
    assert content_key({"minutes": 1.0, "warmup_s": 60.0, "stride_s": 2.0}) == "0318dd4688df56ee"
    # paths and tuples as the old keys held them (str() and JSON lists)
    assert content_key({"p": Path("/a/b"), "t": (1, 2.5), "n": None}) == "dd818da1afd24637"
    assert bytes_key([]) == "e3b0c44298fc1c14"


def _files(tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_bytes(b"x,y\n1,2\n")
    b.write_bytes(bytes(range(256)) * 5000)  # over one read block
    return a, b


def test_file_and_scenes_keys(tmp_path):
    from study.data import file_digest, scenes_digest

    a, b = _files(tmp_path)
    assert file_digest(b) == files_key([b]) == "7d471e4af16db5a3"
    assert content_hash(b) == "7d471e4af16db5a30ce10aebbc29f5178b2edbad6c7dc2e8ff8ee6e4848a726f"
    tracks = {v: [(f, 1.83 + 3.66 * (v % 3), 5 + 7 * v + 0.3 * f, 1 + v % 3) for f in range(1, 200)] for v in range(1, 5)}
    sc = extract_scenes(make_table(tracks), WindowConfig(stride_s=2.0), source="ngsim")
    assert scenes_digest(sc) == "8348f5bdecbe779a"
    assert scenes_digest(None) == "e3b0c44298fc1c14"


def test_calibration_scored_with_key(tmp_path, monkeypatch):
    import gen.traffic.macro
    from gen.calibration import stages

    a, b = _files(tmp_path)
    monkeypatch.setattr(gen.traffic.macro, "macro_files", lambda loc, per: ["a.csv", "b.csv"])
    got = stages._scored_with("i80", "0400-0415", ["macro", "pairs"], tmp_path, str(b), str(a))
    assert got == {"terms": ["macro", "pairs"], "macro_sha256": "a6ed98f6561aa200", "pairs_sha256": "340becaac8310fac",
                   "behaviour_sha256": "47f8181510d2f69f"}


def test_replay_digest():
    from sumo_scenarios.replay import Replay

    r = Replay("i80", "0400-0415", (5000.0, 5100.5), (300.0, 310.0), (), (20.0, 19.5, 12.25))
    assert r.digest() == "6309fa8949982b0a"


def test_run_keys(monkeypatch):
    """A simulated run's key (its cache directory's name), with the package versions fixed: it also
    rests on the shipped presets, the site and ``NETWORK_VERSION``, each of which is meant to change it."""
    import gen.simulate
    from gen.simulate import RunSpec

    monkeypatch.setattr(gen.simulate, "versions", lambda: {"python": "3.x", "torch": "pinned"})
    assert RunSpec("i80", "0400-0415", None, 15.0, 0, Path("x")).key() == "213b2872b71caf98"
    spec = RunSpec("us101", None, 0.3, 0.5, 101, Path("x"), window=WindowConfig(stride_s=2.0), warmup_s=60.0)
    assert spec.key() == "f74de6b7c3be600d"


@pytest.mark.parametrize("obj", [{"b": 1, "a": [1, 2]}, [1.5, "x", None]])
def test_content_key_is_sorted_json(obj):
    import hashlib
    import json

    assert content_key(obj) == hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]
