"""Windowing against hand-built tracks with hand-computed expectations."""

import dataclasses

import numpy as np
import pytest

from gen.scenes import Scenes, WindowConfig, extract_scenes, load_scenes
from tests.factories import make_table, straight

CFG = WindowConfig()  # 3 s + 5 s at 5 Hz, 30 m, stride 8 s


def test_window_sizes():
    assert (CFG.history, CFG.future, CFG.step, CFG.stride) == (15, 25, 2, 40)
    with pytest.raises(ValueError):
        WindowConfig(dt_s=0.15)


def test_neighbours_same_and_adjacent_lanes_within_30m():
    frames = range(0, 250)  # current frames c need c-28 >= 0 and c+50 <= 249: 80 and 160
    # ego 1 in lane 3; 2 same lane 20 m ahead; 3 adjacent lane 25 m behind; 4 two lanes away;
    # 5 same lane 35 m ahead (too far); 6 adjacent lane exactly 30 m ahead (counts)
    tracks = straight([(1, 3, 100, 10), (2, 3, 120, 10), (3, 4, 75, 10), (4, 5, 100, 10), (5, 3, 135, 10), (6, 2, 130, 10)], frames)
    sc = extract_scenes(make_table(tracks), CFG)
    ego1 = sc.subset(sc.agent_id[:, 0] == 1)
    assert len(ego1) == 2  # current frames at multiples of 8 s with full windows
    ids = set(ego1.agent_id[0]) - {0}
    assert ids == {1, 2, 3, 6}
    # neighbours ordered by distance: 2 (20 m), 3 (25 m), 6 (30 m)
    assert list(ego1.agent_id[0, :4]) == [1, 2, 3, 6]
    assert ego1.frame.tolist() == [80, 160]
    # positions at the current frame are the hand-computed ones
    h = ego1.history - 1
    assert ego1.pos[0, 0, h].tolist() == pytest.approx([2.5 * 3.66, 100 + 10 * 8.0])
    assert ego1.mask[0, :4].all() and not ego1.mask[0, 4:].any()


def test_thinned_neighbourhoods_hide_the_same_vehicles_everywhere_and_keep_every_ego():
    frames = range(0, 400)
    spec = [(i + 1, 2 + i % 3, 10.0 + 7 * i, 10.0) for i in range(24)]
    sc = extract_scenes(make_table(straight(spec, frames)), dataclasses.replace(CFG, stride_s=0.4))
    assert sc.thin_neighbours(1.0) is sc
    th = sc.thin_neighbours(0.4)
    assert (th.agent_id[:, 0] == sc.agent_id[:, 0]).all() and (th.pos[:, 0] == sc.pos[:, 0]).all()  # the same windows
    seen = lambda x: set(np.unique(x.agent_id[:, 1:])) - {0}
    kept = seen(th)
    assert 0 < len(kept) < len(seen(sc))
    for i in range(len(sc)):  # per scene: the kept vehicles, in their order, each with its own data; then padding
        ids = [v for v in sc.agent_id[i, 1:] if v in kept]
        n = len(ids)
        assert list(th.agent_id[i, 1:1 + n]) == ids and not th.agent_id[i, 1 + n:].any()
        for j, v in enumerate(ids, start=1):
            k = list(sc.agent_id[i]).index(v)
            assert (th.pos[i, j] == sc.pos[i, k]).all() and (th.mask[i, j] == sc.mask[i, k]).all()
        assert not th.mask[i, 1 + n:].any() and not th.pos[i, 1 + n:].any()
    again = sc.thin_neighbours(0.4)
    assert all((getattr(again, k) == getattr(th, k)).all() for k in ("pos", "mask", "agent_id", "lane"))
    assert seen(sc.thin_neighbours(0.4, salt=1)) != kept  # another draw with another salt
    assert not sc.thin_neighbours(0.0).agent_id[:, 1:].any()
    with pytest.raises(ValueError, match="outside"):
        sc.thin_neighbours(1.5)


def test_masks_for_vehicles_entering_and_leaving():
    # ego drives frames 0..199; vehicle 2 enters the section (appears) at frame 90 and
    # vehicle 3 leaves it at frame 100, both near the ego at the current frame 80? only 3 is there.
    tracks = straight([(1, 2, 0, 10)], range(0, 200))
    tracks[2] = [(f, 1.83, 10 + f, 2) for f in range(70, 200)]  # present from frame 70
    tracks[3] = [(f, 5.49, 5.0 + f, 3) for f in range(0, 101)]  # gone after frame 100
    sc = extract_scenes(make_table(tracks), CFG)
    s = sc.subset(sc.agent_id[:, 0] == 1)
    assert s.frame.tolist() == [80]
    a = dict(zip(s.agent_id[0].tolist(), range(s.agent_id.shape[1])))
    t_frames = 80 + 2 * np.arange(-14, 26)
    assert s.mask[0, a[2]].tolist() == (t_frames >= 70).tolist()
    assert s.mask[0, a[3]].tolist() == (t_frames <= 100).tolist()
    assert (s.pos[0, a[3]][~s.mask[0, a[3]]] == 0).all()


def test_incomplete_ego_windows_are_skipped_and_odd_frames_ignored():
    tracks = straight([(1, 1, 0, 10)], range(0, 79))  # too short for a full window at 80
    assert len(extract_scenes(make_table(tracks), CFG)) == 0
    tracks = straight([(1, 1, 0, 10)], range(1, 400, 2))  # only odd frames: no 5 Hz frames
    assert len(extract_scenes(make_table(tracks), CFG)) == 0


def test_flagged_vehicles_leave_scenes_out():
    tracks = straight([(1, 2, 0, 10), (2, 2, 15, 10)], range(0, 250))
    t = make_table(tracks)
    assert len(extract_scenes(t, CFG)) == 4  # two egos at frames 80 and 160
    t.loc[t["vehicle_id"] == 2, "flagged"] = True
    sc = extract_scenes(t, CFG)
    assert len(sc) == 0  # ego 2 is flagged, and ego 1's scenes hold vehicle 2


def test_max_agents_keeps_nearest_and_labels():
    tracks = straight([(i, 2, 100 + 2.5 * i, 10) for i in range(1, 12)], range(0, 200))
    sc = extract_scenes(make_table(tracks), dataclasses.replace(CFG, max_agents=4), source="ngsim")
    s = sc.subset(sc.agent_id[:, 0] == 6)
    assert sorted(s.agent_id[0, 1:].tolist()) == [4, 5, 7] or sorted(s.agent_id[0, 1:].tolist()) == [5, 7, 8]
    assert set(sc.source) == {"ngsim"} and set(sc.location) == {"i80"} and set(sc.period) == {"0400-0415"}


def test_save_load_round_trip_is_byte_reproducible(tmp_path):
    tracks = straight([(1, 2, 0, 10), (2, 3, 10, 12)], range(0, 300))
    sc = extract_scenes(make_table(tracks), CFG, seed=4, congestion=0.5)
    sc.save(tmp_path / "a.npz")
    sc.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    back = load_scenes(tmp_path / "a.npz")
    for k, v in sc._arrays().items():
        assert np.array_equal(getattr(back, k), v), k
    assert back.history == 15 and back.future == 25
    both = Scenes.concat([sc, back])
    assert len(both) == 2 * len(sc)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    """:func:`gen.output.atomic_path`, which every single-file writer in gen/ goes through."""
    from gen.output import atomic_path, write_text_atomic

    target = tmp_path / "out.txt"
    write_text_atomic(target, "old\n")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert target.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    write_text_atomic(target, "new\n")
    assert target.read_text() == "new\n" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_tiny_run_windows(tiny_run):
    from gen.scenes import extract_scenes

    sc, table, _ = tiny_run
    scenes = extract_scenes(table, dataclasses.replace(CFG, stride_s=2.0), site=sc.site, seed=sc.seed)
    assert len(scenes) > 10
    # every agent at the current frame is in the ego's lane or next to it, within 30 m
    h = scenes.history - 1
    dy = np.abs(scenes.pos[:, :, h, 1] - scenes.pos[:, :1, h, 1])
    real = scenes.mask[:, :, h]
    assert (dy[real] <= 30.0 + 1e-4).all()
    assert (np.abs(scenes.lane.astype(int) - scenes.lane[:, :1])[real] <= 1).all()


def test_concat_pads_and_the_normaliser_fits_the_same_in_chunks(monkeypatch):
    """Scenes.concat fills one array per field (zero padding to the widest part) and equals
    padding each part then concatenating; Normalizer.fit's chunked maxima equal one pass's;
    study.data.evenly_of equals evenly on the concatenation."""
    from model import batch
    from study.data import evenly, evenly_of

    frames = range(0, 300)
    wide = extract_scenes(make_table(straight([(i + 1, 2 + i % 3, 10.0 + 7 * i, 10.0) for i in range(12)], frames)), CFG)
    narrow = extract_scenes(make_table(straight([(50 + i, 2, 10.0 + 9 * i, 12.0) for i in range(3)], frames)), CFG)
    assert narrow.pos.shape[1] < wide.pos.shape[1]
    parts = [narrow, wide, narrow]
    cat = Scenes.concat(parts)
    n = wide.pos.shape[1]
    for k, v in cat._arrays().items():
        ref = np.concatenate([getattr(p.pad_agents(n), k) for p in parts])
        assert v.dtype == ref.dtype and v.tobytes() == ref.tobytes(), k
    whole = batch.Normalizer.fit(cat)
    monkeypatch.setattr(batch, "FIT_CHUNK", 3)
    assert batch.Normalizer.fit(cat) == whole
    for most in (0, 1, 7, len(cat), len(cat) + 3):
        ref = evenly(cat, most) if most > 0 else cat.subset(np.zeros(0, np.int64))
        got = evenly_of(parts, most)
        assert all(getattr(got, k).tobytes() == getattr(ref, k).tobytes() for k in ref._arrays())
