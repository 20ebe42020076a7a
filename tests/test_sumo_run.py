"""Real libsumo runs on the tiny freeway: the recorder's table, determinism, the NGSIM export."""

import numpy as np
import pandas as pd

from gen.ngsim.read import read_raw
from gen.ngsim.write import write_raw
from gen.sumo_run import record
from gen.table import COLUMNS
from sumo_scenarios.build import build_scenario
from tests.factories import tiny_settings, tiny_site


def test_recorded_table_is_canonical_and_plausible(tiny_run):
    sc, table, stats = tiny_run
    assert list(table.columns) == list(COLUMNS)
    assert len(table) > 1000 and table["vehicle_id"].nunique() > 20
    assert table["local_y_m"].between(0, sc.site.section_length_m).all()
    assert set(table["lane_id"].unique()) <= {1, 2, 3}
    assert 3 in set(table["lane_id"].unique())  # the ramp lane is used
    assert table["speed_mps"].between(0, 40).all()
    # lane ids agree with the lateral position (lane n spans ((n-1) w, n w) from the left edge)
    w = sc.site.lane_width_m
    settled = table.groupby("vehicle_id")["lane_id"].transform(lambda s: s.rolling(31, center=True, min_periods=1).std()) == 0
    lane_from_x = np.floor(table.loc[settled, "local_x_m"] / w).astype(int) + 1
    assert (lane_from_x == table.loc[settled, "lane_id"]).mean() > 0.99
    # frames are consecutive 10 Hz steps per vehicle, time_s = frame / 10
    d = table.groupby("vehicle_id")["frame"].diff().dropna()
    assert (d == 1).mean() > 0.99
    assert np.allclose(table["time_s"], table["frame"] / 10)
    # leaders are ahead in the same lane
    lead = table[table["preceding_id"] > 0]
    assert (lead["space_headway_m"] > 0).all()
    assert stats.inserted > 0


def test_same_seed_same_table_other_seed_differs(tmp_path, tiny_run):
    sc, table, _ = tiny_run
    again = build_scenario(sc.site, sc.settings, sc.seed, 1.0, tmp_path / "a")
    t2, _ = record(again, progress=False)
    pd.testing.assert_frame_equal(table, t2)
    other = build_scenario(sc.site, sc.settings, sc.seed + 1, 1.0, tmp_path / "b")
    t3, _ = record(other, progress=False)
    assert len(t3) != len(table) or not np.array_equal(t3["local_y_m"].to_numpy(), table["local_y_m"].to_numpy())


def test_ngsim_export_reads_back_the_same_table(tmp_path, tiny_run):
    _, table, _ = tiny_run
    t = table.copy()
    t["location"] = "i80"
    t["period"] = "0400-0415"
    from gen.table import conform

    t = conform(t)
    write_raw(t, tmp_path / "trajectories.txt")
    back, summary = read_raw(tmp_path / "trajectories.txt", location="i80")
    assert summary.periods == {"0400-0415": len(t)}
    for c in ["vehicle_id", "frame", "lane_id", "v_class", "preceding_id", "following_id"]:
        assert np.array_equal(back[c].to_numpy(), t[c].to_numpy()), c
    for c, tol in [("local_x_m", 1e-3), ("local_y_m", 1e-3), ("speed_mps", 5e-3), ("length_m", 5e-3), ("space_headway_m", 5e-3)]:
        a, b = back[c].to_numpy(np.float64), t[c].to_numpy(np.float64)
        assert np.allclose(np.nan_to_num(a), np.nan_to_num(b), atol=tol), c


def test_teleports_are_flagged_and_left_out(tmp_path):
    """A dead-end bottleneck of one lane at 1 m/s with a 5 s teleport time forces teleports."""
    import dataclasses

    from gen.scenes import WindowConfig, extract_scenes

    site = tiny_site()
    sc = build_scenario(site, tiny_settings(main_vph=3600.0, bottleneck_lanes=1, bottleneck_speed_mps=1.0), 5, 1.5, tmp_path)
    sc.config_file.write_text(sc.config_file.read_text().replace('time-to-teleport value="120"', 'time-to-teleport value="5"'))
    table, stats = record(sc, progress=False)
    assert stats.teleports > 0 and len(stats.teleported) > 0
    flagged = set(table.loc[table["flagged"], "vehicle_id"])
    assert flagged
    scenes = extract_scenes(table, dataclasses.replace(WindowConfig(), stride_s=0.2), site=site)
    assert not np.isin(scenes.agent_id, list(flagged)).any()


def test_the_binary_and_libsumo_record_the_same_run_and_the_same_teleports(tmp_path):
    """A run without a control is the ``sumo`` binary: the same FCD bytes and counts as libsumo
    stepping it, the teleported vehicles read from its warnings."""
    from gen.sumo_run import run_binary, run_libsumo, run_sumo

    site = tiny_site()
    sc = build_scenario(site, tiny_settings(main_vph=3600.0, bottleneck_lanes=1, bottleneck_speed_mps=1.0), 5, 1.5, tmp_path / "s")
    sc.config_file.write_text(sc.config_file.read_text().replace('time-to-teleport value="120"', 'time-to-teleport value="5"'))
    a = run_binary(sc, tmp_path / "a.parquet", progress=True)
    b = run_libsumo(sc, tmp_path / "b.parquet", progress=False)
    c = run_sumo(sc, tmp_path / "c.parquet", progress=False)
    assert a.teleported and a.teleported == b.teleported == c.teleported and a.collided == b.collided
    assert a.to_dict() == b.to_dict() == c.to_dict()
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes() == (tmp_path / "c.parquet").read_bytes()


def test_a_failing_sumo_binary_is_one_error_naming_its_message(tmp_path):
    import pytest

    from gen.sumo_run import run_binary

    sc = build_scenario(tiny_site(), tiny_settings(), 0, 0.5, tmp_path / "s")
    sc.route_file.write_text("<routes><vehicle/></routes>")
    with pytest.raises(RuntimeError, match="sumo exited with"):
        run_binary(sc, tmp_path / "a.parquet", progress=False)
