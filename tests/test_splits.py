"""The study protocol's pieces: leak-free splits, per-vehicle labels, paired differences."""

import dataclasses

import numpy as np
import pytest

from gen.scenes import WindowConfig, extract_scenes
from study.paired import WindowErrors, paired_difference
from study.splits import (duplicate_share, guard_frames, labelled_vehicles, leak_share, mask_unlabelled, time_blocks,
                          vehicle_keys)
from tests.factories import make_table, need_shared, straight

WINDOW = dataclasses.replace(WindowConfig(), stride_s=2.0)


def dense_scenes():
    """Three lanes of vehicles entering every 2 s for 5 minutes: many overlapping windows."""
    tracks = {}
    for k in range(150):
        lane = 1 + k % 3
        start = 20 * k  # frames
        tracks[k + 1] = [(f, 1.83 + 3.66 * (lane - 1), 12.0 * (f - start) / 10, lane) for f in range(start, start + 600)]
    return extract_scenes(make_table(tracks, "i80", "0400-0415"), WINDOW)


def old_rule(scenes, fraction, seed=0):
    """The split by ego vehicle that the protocol replaced (test egos are others' neighbours)."""
    ids = np.unique(scenes.agent_id[:, 0])
    held = np.random.default_rng(seed).permutation(ids)[: int(round(fraction * len(ids)))]
    test = np.isin(scenes.agent_id[:, 0], held)
    return np.flatnonzero(~test), np.flatnonzero(test)


def test_time_blocks_leak_nothing_where_the_old_rule_leaks():
    sc = dense_scenes()
    tr, te = old_rule(sc, 0.5)
    assert leak_share(sc.subset(te), [sc.subset(tr)])["windows"] > 0.3  # the check can fail
    tr, va, te = time_blocks(sc, 0.5, 0.1)
    assert len(tr) and len(va) and len(te)
    assert leak_share(sc.subset(te), [sc.subset(tr), sc.subset(va)]) == {"windows": 0.0, "positions": 0.0, "test_windows": len(te)}
    assert leak_share(sc.subset(va), [sc.subset(tr)])["windows"] == 0.0
    # the guard: a whole window between the last training and the first test current frame
    assert sc.frame[te].min() - sc.frame[tr].max() > guard_frames(sc) - 2
    # about half of the time is held out
    span = sc.frame.max() - sc.frame.min()
    assert sc.frame[te].min() - sc.frame.min() == pytest.approx(span / 2, abs=20)


def test_real_subset_splits_do_not_leak():
    from gen.ngsim.read import read_ngsim

    table, _ = read_ngsim([need_shared("ngsim", "us101_subset_metric.csv.gz")], "us101")
    table = table[table["period"].astype(str) == "0750-0805"]
    sc = extract_scenes(table, WINDOW, source="ngsim")
    tr, te = old_rule(sc, 0.5)
    assert leak_share(sc.subset(te), [sc.subset(tr)])["windows"] > 0.05
    tr, va, te = time_blocks(sc, 0.5, 0.1)
    assert leak_share(sc.subset(te), [sc.subset(tr), sc.subset(va)])["windows"] == 0.0


def test_simulated_seeds_are_different_vehicles():
    sc = dense_scenes()
    a = dataclasses.replace(sc, seed=np.full(len(sc), 0, np.int32), source=np.full(len(sc), "sumo", "<U8"))
    b = dataclasses.replace(a, seed=np.full(len(sc), 1, np.int32))
    assert leak_share(b, [a])["windows"] == 0.0  # the same ids in another run are other vehicles
    assert leak_share(a, [a])["windows"] == 1.0
    # ... but a run that is the same run under another seed label repeats every trajectory: caught
    assert duplicate_share(b, [a]) == 1.0
    shifted = dataclasses.replace(b, pos=b.pos + np.float32(0.5))  # other positions: independent
    assert duplicate_share(shifted, [a]) == 0.0
    half = dataclasses.replace(a, pos=np.where(np.arange(len(a))[:, None, None, None] % 2 == 0, a.pos, a.pos + 1.0).astype(np.float32))
    assert duplicate_share(half, [a]) == pytest.approx(np.mean(np.arange(len(a)) % 2 == 0), abs=0.02)


def test_vehicles_standing_at_one_point_are_not_duplicates():
    """Two independent runs that both stop a vehicle at the end of an acceleration lane at the same
    time repeat its (standing) positions exactly: that is not a copied run; a moving copy still is."""
    frames = range(0, 120, 2)
    stand = {1: [(f, 23.79, 316.0, 7) for f in frames]}
    a = extract_scenes(make_table({**stand, **straight([(2, 2, 0.0, 10.0)], frames)}), WINDOW)
    b = extract_scenes(make_table({**stand, **straight([(2, 2, 3.0, 10.0)], frames)}), WINDOW)
    standing = a.agent_id[:, 0] == 1
    assert standing.any() and (~standing).any()
    assert duplicate_share(b, [a]) == 0.0
    assert duplicate_share(a, [a]) == pytest.approx(float((~standing).mean()))


def test_independent_simulation_seeds_share_no_trajectory(tiny_run):
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario

    sc, table, _ = tiny_run
    other = build_scenario(sc.site, sc.settings, seed=4, minutes=1.0, directory=sc.directory.parent / "seed4")
    t2, _ = record(other, progress=False)
    a = extract_scenes(table, WINDOW, seed=3, site=sc.site)
    b = extract_scenes(t2, WINDOW, seed=4, site=sc.site)
    assert len(a) > 20 and len(b) > 20
    assert duplicate_share(b, [a]) == 0.0 and leak_share(b, [a])["windows"] == 0.0
    moving = np.linalg.norm(a.fut_pos[:, 0, -1] - a.fut_pos[:, 0, 0], axis=-1) >= 0.5  # standing egos are not tested
    assert duplicate_share(a, [a]) == pytest.approx(float(moving.mean())) and moving.mean() > 0.5


def supervised(scenes):
    """Distinct (vehicle, current frame) windows whose future any scene supervises (any agent slot)."""
    out = set()
    for s in range(len(scenes)):
        for n in np.flatnonzero(scenes.fut_mask[s].any(axis=1) & (scenes.agent_id[s] > 0)):
            out.add((int(scenes.agent_id[s, n]), int(scenes.frame[s])))
    return out


def test_labelled_share_is_per_vehicle():
    sc = dense_scenes()
    all_windows = supervised(sc)
    lab = labelled_vehicles([sc], 0.1, seed=3)
    n_veh = len(np.unique(vehicle_keys(sc)))
    assert len(lab) == round(0.1 * n_veh)
    masked, ego_lab = mask_unlabelled(sc, lab)
    got = supervised(masked)
    ids = {int(k.rsplit("/", 1)[1]) for k in lab}
    assert {v for v, _ in got} <= ids  # no unlabelled vehicle's future anywhere, as ego or neighbour
    assert got == {w for w in all_windows if w[0] in ids}
    share = len(got) / len(all_windows)
    assert 0.05 < share < 0.15, share
    assert np.array_equal(ego_lab, np.isin(sc.agent_id[:, 0], list(ids)))
    assert labelled_vehicles([sc], 0.1, seed=3) == lab  # seeded
    assert len(supervised(mask_unlabelled(sc, labelled_vehicles([sc], 0.0, 0))[0])) == 0
    with pytest.raises(ValueError):
        labelled_vehicles([sc], 1.5, 0)


def errors(sq, vehicles):
    sq = np.asarray(sq, np.float64)
    return WindowErrors(sq, np.ones_like(sq, bool), np.asarray(vehicles), np.arange(len(vehicles)))


def test_paired_difference_hand_made():
    S, F = 6, 25
    veh = ["a", "a", "b", "b", "c", "c"]
    a = errors(np.full((S, F), 4.0), veh)  # RMSE 2 m at every horizon
    b = errors(np.full((S, F), 1.0), veh)  # RMSE 1 m
    d = paired_difference([a, a], [b, b], n_boot=200)
    for row in d.mean:
        assert d.mean[row] == pytest.approx(1.0)
        assert d.low[row] == pytest.approx(1.0) and d.high[row] == pytest.approx(1.0)
    assert (d.seeds, d.vehicles, d.windows) == (2, 3, 6)
    # a difference that depends on the vehicle: the interval spans the vehicles' differences
    sq_a = np.repeat(np.array([[1.0], [1.0], [9.0], [9.0], [4.0], [4.0]]), F, axis=1)
    d = paired_difference([errors(sq_a, veh)], [b], n_boot=2000)
    expect = np.sqrt((1 + 1 + 9 + 9 + 4 + 4) / 6) - 1.0
    assert d.mean["average"] == pytest.approx(expect)
    assert 0.0 <= d.low["average"] < expect < d.high["average"] <= 2.0  # all-a: 0 m, all-b: 2 m
    with pytest.raises(ValueError, match="same test windows"):
        paired_difference([a], [errors(np.ones((S, F)), ["a"] * S)])
    # the same model against itself: exactly 0, whatever the vehicles' spread (pairing is per window)
    spread = np.repeat(np.array([[0.1], [50.0], [3.0], [9.0], [0.5], [70.0]]), F, axis=1)
    d = paired_difference([errors(spread, veh)] * 2, [errors(spread, veh)] * 2, n_boot=500)
    assert d.mean["average"] == 0.0 and d.low["average"] == 0.0 and d.high["average"] == 0.0
    # seeds that disagree: +1 m and -1 m; the point estimate is 0, the interval is the seeds' t
    # interval (sd sqrt 2 over sqrt 2 seeds, t at 1 degree of freedom 12.706; no vehicle spread)
    d = paired_difference([a, b], [b, a], n_boot=2000)
    assert d.mean["average"] == pytest.approx(0.0, abs=1e-12)
    assert d.per_seed_average == pytest.approx([1.0, -1.0])
    assert d.low["average"] == pytest.approx(-12.706) and d.high["average"] == pytest.approx(12.706)
    # three seeds differing by 1, 2 and 3 m: 2 m +- 4.303 * 1 / sqrt 3
    c, e = errors(np.full((S, F), 9.0), veh), errors(np.full((S, F), 16.0), veh)
    d = paired_difference([a, c, e], [b, b, b], n_boot=200)
    assert d.per_seed_average == pytest.approx([1.0, 2.0, 3.0])
    assert d.low["5s"] == pytest.approx(2 - 4.303 / np.sqrt(3)) and d.high["5s"] == pytest.approx(2 + 4.303 / np.sqrt(3))
    # both parts: the half-width is the root of the sum of their squares
    sq_c = np.repeat(np.array([[4.0], [4.0], [36.0], [36.0], [16.0], [16.0]]), F, axis=1)
    x = [errors(sq_a, veh), errors(sq_c, veh)]
    d = paired_difference(x, [b, b], n_boot=2000)
    seed_half = 12.706 * np.std(d.per_seed_average, ddof=1) / np.sqrt(2)
    assert d.high["average"] - d.mean["average"] > seed_half


def test_paired_verdict_reads_the_interval_and_the_seeds():
    S, F = 6, 25
    veh = ["a", "a", "b", "b", "c", "c"]
    one, four = errors(np.full((S, F), 1.0), veh), errors(np.full((S, F), 4.0), veh)
    assert paired_difference([one], [four], n_boot=100).verdict().startswith("lower: 0 lies outside")
    assert paired_difference([four], [one], n_boot=100).verdict().startswith("higher: 0 lies outside")
    # +1 m and +2 m at two seeds: the t interval (12.706 x 0.707 / sqrt 2) holds 0, the signs agree
    nine = errors(np.full((S, F), 9.0), veh)
    d = paired_difference([four, nine], [one, one], n_boot=100)
    assert d.low["average"] < 0 < d.high["average"]
    assert d.verdict() == "higher at each of 2 seeds, but 0 lies inside the interval: consistent, not established"
    assert d.verdict("5s") == "0 lies inside the interval: no difference it can tell"  # per-seed signs: the Average's only
    assert paired_difference([four, one], [one, four], n_boot=100).verdict() == "0 lies inside the interval: no difference it can tell"
