"""The behaviour figures (gen.traffic.behaviour) on hand-made tables with known answers, the real files'
figures, and the behaviour settings reaching the vTypes SUMO runs."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from gen.table import conform
from gen.traffic.behaviour import Behaviour, behaviour, comparison_rows
from tests.factories import need_shared, tiny_settings

LANE_W = 3.6


def _table(tracks: dict[int, dict[str, np.ndarray]]) -> pd.DataFrame:
    """Canonical table of vehicle -> {frame, x, y, v, a, lane} arrays."""
    parts = []
    for vid, t in tracks.items():
        n = len(t["frame"])
        parts.append(pd.DataFrame({
            "location": "i80", "period": "0400-0415", "vehicle_id": vid, "frame": t["frame"], "time_s": t["frame"] / 10,
            "local_x_m": t["x"], "local_y_m": t["y"], "speed_mps": t["v"], "accel_mps2": t.get("a", np.zeros(n)),
            "lane_id": t["lane"], "length_m": 4.5, "width_m": 1.8, "v_class": 2, "preceding_id": 0, "following_id": 0,
            "space_headway_m": np.nan, "time_headway_s": np.nan, "flagged": False}))
    return conform(pd.concat(parts, ignore_index=True))


def _centre(lane):
    return (np.asarray(lane) - 0.5) * LANE_W


def test_constant_motion_is_predicted_exactly():
    f = np.arange(0, 600)
    t = _table({1: {"frame": f, "x": np.full(600, _centre(1)), "y": 10.0 * f / 10, "v": np.full(600, 10.0),
                    "lane": np.ones(600, int)}})
    b = behaviour(t)
    assert b.vehicles == 1 and b.windows > 20
    assert max(b.cv_lon_rmse_m) < 1e-3 and max(b.cv_lat_rmse_m) < 1e-6
    assert b.dv_1s_sd_mps == 0 and b.dv_5s_sd_mps == 0
    assert b.lane_changes == 0 and b.lateral_dev_sd_m < 1e-6
    # 60 s at 10 m/s, less the last frame's step: 0.599 km
    assert b.lane_changes_per_vkm == 0


def test_constant_acceleration_gives_the_known_error():
    """y = a t^2 / 2: the velocity of the last two 5 Hz frames lags by a * 0.1 s, so the error
    at horizon h is a (h^2 / 2 + 0.1 h): 13 a at 5 s, 0.6 a at 1 s."""
    a = 0.2
    f = np.arange(0, 600)
    ts = f / 10
    t = _table({1: {"frame": f, "x": np.full(600, _centre(2)), "y": 5.0 * ts + a * ts ** 2 / 2, "v": 5.0 + a * ts,
                    "a": np.full(600, a), "lane": np.full(600, 2)}})
    b = behaviour(t)
    assert b.cv_lon_rmse_m[-1] == pytest.approx(13 * a, abs=1e-3)  # positions are float32 in the table
    assert b.cv_lon_rmse_m[0] == pytest.approx(0.6 * a, abs=1e-3)
    assert b.dv_1s_sd_mps < 1e-5  # every window gains the same 0.2 m/s


def test_sinusoidal_speed_gives_the_known_spread():
    """v = v0 + A sin(w t + phase) over evenly spaced phases: the k-second speed change has
    spread sqrt(2) A |sin(w k / 2)| exactly."""
    amp, w = 1.5, 2 * math.pi / 23.0
    f = np.arange(0, 900)
    ts = f / 10
    tracks = {}
    for j in range(40):
        ph = 2 * math.pi * j / 40
        tracks[j + 1] = {"frame": f, "x": np.full(900, _centre(1)), "y": 8.0 * ts - amp / w * np.cos(w * ts + ph),
                         "v": 8.0 + amp * np.sin(w * ts + ph), "lane": np.ones(900, int)}
    b = behaviour(_table(tracks))
    assert b.dv_1s_sd_mps == pytest.approx(math.sqrt(2) * amp * abs(math.sin(w / 2)), rel=1e-6)
    assert b.dv_5s_sd_mps == pytest.approx(math.sqrt(2) * amp * abs(math.sin(5 * w / 2)), rel=1e-6)


def _background(frames, lanes=(1, 2, 3), per_lane=3, first_id=100) -> dict:
    """Vehicles on their lane centres the whole time (every lane-and-road bin's centre is theirs,
    as in a run or a real period, where most rows are not changing lanes)."""
    out = {}
    for i, ln in enumerate(lanes):
        for k in range(per_lane):
            n = len(frames)
            out[first_id + per_lane * i + k] = {"frame": frames, "x": np.full(n, _centre(ln)), "y": 10.0 * frames / 10 + 7 * k,
                                                "v": np.full(n, 10.0), "lane": np.full(n, ln)}
    return out


def _lane_change_track(frames, t_start_s, dur_s, lane_from, lane_to):
    """x moving linearly from one lane centre to the other over ``dur_s`` from ``t_start_s``."""
    ts = frames / 10
    u = np.clip((ts - t_start_s) / dur_s, 0, 1)
    x = _centre(lane_from) + u * (_centre(lane_to) - _centre(lane_from))
    lane = np.where(np.abs(x - _centre(lane_from)) <= LANE_W / 2, lane_from, lane_to)
    return x, lane


def test_lane_changes_counted_with_their_duration_and_flicker_ignored():
    f = np.arange(0, 400)  # 40 s at 10 m/s
    y = 10.0 * f / 10
    v = np.full(400, 10.0)
    x1, l1 = _lane_change_track(f, 10.0, 4.0, 1, 2)  # one change, 4 s: 10 % to 90 % is 3.2 s
    l1 = l1.copy()
    l1[300:310] = 3  # 1 s in lane 3: a flicker, not held 3 s
    x2a, l2a = _lane_change_track(f, 5.0, 5.0, 2, 3)  # two changes of 5 s (4.0 s from 10 % to 90 %)
    x2b, _ = _lane_change_track(f, 20.0, 5.0, 3, 2)
    x2 = np.where(f / 10 < 15, x2a, x2b)
    l2 = np.where(np.abs(x2 - _centre(2)) <= LANE_W / 2, 2, 3)
    t = _table({1: {"frame": f, "x": x1, "y": y, "v": v, "lane": l1}, 2: {"frame": f, "x": x2, "y": y, "v": v, "lane": l2},
                **_background(f)})
    b = behaviour(t)
    assert b.lane_changes == 3 and b.vehicles == 11
    assert b.lane_changes_per_vehicle == pytest.approx(3 / 11)
    assert b.lane_changes_per_vkm == pytest.approx(3 / (11 * 0.399))
    assert b.lane_change_duration_s == pytest.approx(4.0, abs=0.11)  # median of 3.2, 4.0, 4.0
    only_12 = behaviour(t, lanes=(1, 2))  # the changes to and from lane 3 are outside
    assert only_12.lane_changes == 1


def test_lateral_deviation_is_measured_away_from_lane_changes():
    f = np.arange(0, 600)
    ts = f / 10
    wander = 0.3 * np.sin(2 * math.pi * ts / 7.0)
    x1, l1 = _lane_change_track(f, 30.0, 4.0, 1, 2)
    t = _table({1: {"frame": f, "x": _centre(2) + wander, "y": 10 * ts, "v": np.full(600, 10.0), "lane": np.full(600, 2)},
                2: {"frame": f, "x": x1, "y": 10 * ts + 50, "v": np.full(600, 10.0), "lane": l1}, **_background(f, (1, 2))})
    b = behaviour(t)
    # vehicle 2 and the background sit on their lane centres away from vehicle 2's change; vehicle 1
    # wanders 0.3 sin about its lane's centre
    n1, n2, nb = 600, 600 - 2 * 40, 6 * 600  # vehicle 2 loses the 80 rows within 4 s of its switch
    dev = np.r_[wander, np.zeros(n2 + nb)]
    assert b.lateral_dev_sd_m == pytest.approx(np.std(dev), rel=1e-3)


def test_flagged_rows_and_gaps_break_windows():
    f = np.r_[np.arange(0, 200), np.arange(260, 600)]  # a 6 s gap
    n = len(f)
    t = _table({1: {"frame": f, "x": np.full(n, 1.8), "y": f / 1.0, "v": np.full(n, 10.0), "lane": np.ones(n, int)}})
    whole = _table({1: {"frame": np.arange(600), "x": np.full(600, 1.8), "y": np.arange(600) / 1.0,
                        "v": np.full(600, 10.0), "lane": np.ones(600, int)}})
    # current frames every 20 frames with 28 frames before and 50 after: 40 .. 540 (26) in the whole
    # track; 40 .. 140 and 300 .. 540 (6 + 13) beside the gap
    assert behaviour(whole).windows == 26 and behaviour(t).windows == 19
    flagged = whole.copy()
    flagged["flagged"] = True
    assert behaviour(flagged).windows == 0


def test_record_round_trip_and_rows():
    f = np.arange(0, 600)
    t = _table({1: {"frame": f, "x": np.full(600, 1.8), "y": f / 1.0, "v": np.full(600, 10.0), "lane": np.ones(600, int)}})
    b = behaviour(t)
    assert Behaviour.from_dict(b.to_dict()) == b
    with pytest.raises(ValueError, match="missing or unknown"):
        Behaviour.from_dict({**b.to_dict(), "extra": 1})
    rows = comparison_rows(b, b)
    assert rows and all(r.startswith("| ") for r in rows)


def test_real_files_give_the_published_figures():
    """The real I-80 pairs (smoothed) and US-101 7:50 subset (smoothed over 1 s): the figures the
    behaviour issue measured."""
    from gen.ngsim.pairs import pairs_table
    from gen.ngsim.read import read_metric_subset
    from gen.ngsim.smooth import smooth_positions

    pairs = pairs_table(pd.read_parquet(need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")))
    b = behaviour(pairs, lanes=(1, 2, 3))
    assert b.vehicles == 142
    assert b.cv_lon_rmse_m[-1] == pytest.approx(5.02, abs=0.05)
    assert b.dv_1s_sd_mps == pytest.approx(0.47, abs=0.01) and b.dv_5s_sd_mps == pytest.approx(1.79, abs=0.02)
    sub, _ = read_metric_subset(need_shared("ngsim", "us101_subset_metric.csv.gz"))
    raw = sub[sub["period"] == "0750-0805"]
    before = raw.copy()
    sm, _ = smooth_positions(raw, 1.0)
    pd.testing.assert_frame_equal(raw, before)  # the input table is not changed
    b = behaviour(sm, lanes=(1, 2, 3, 4, 5))
    assert b.cv_lon_rmse_m[-1] == pytest.approx(7.05, abs=0.05)
    assert b.cv_lat_rmse_m[-1] == pytest.approx(1.32, abs=0.02)
    assert b.lane_changes_per_vkm == pytest.approx(1.26, abs=0.02)
    assert behaviour(raw, lanes=(1, 2, 3, 4, 5)).cv_lon_rmse_m[-1] > b.cv_lon_rmse_m[-1]  # tracking noise


BEHAVIOUR = {"awareness": 0.3, "error_noise": 0.4, "error_time_scale": 20.0, "lc_assertive": 2.5, "lc_impatience": 0.5,
             "lc_sigma": 0.2, "lc_cooperative": 0.3, "speed_dev": 0.2, "lc_speed_gain_right": 1.0, "lc_overtake_right": 0.4,
             "lane_change_duration_s": 5.5}


def test_behaviour_settings_reach_the_vtypes_sumo_runs(tmp_path):
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import with_params
    from tests.factories import tiny_site

    s = with_params(tiny_settings(), BEHAVIOUR)
    sc = build_scenario(tiny_site(section_m=300.0), s, seed=3, minutes=0.5, directory=tmp_path)
    types = ET.parse(sc.route_file).getroot().iter("vType")
    autos = [t for t in types if t.get("id").startswith("auto")]
    assert autos
    for t in autos:
        assert t.get("lcAssertive") == "2.500" and t.get("lcImpatience") == "0.500" and t.get("lcSigma") == "0.200"
        assert t.get("lcSpeedGainRight") == "1.000" and t.get("lcOvertakeRight") == "0.400"
        assert t.get("laneChangeModel") == "LC2013"
        assert t.get("lcCooperative") == "0.30" and t.get("speedFactor") == "normc(1.0,0.2,0.5,1.5)"
        params = {p.get("key"): p.get("value") for p in t.iter("param")}
        assert params == {"has.driverstate.device": "true", "device.driverstate.initialAwareness": "0.300",
                          "device.driverstate.errorNoiseIntensityCoefficient": "0.400",
                          "device.driverstate.errorTimeScaleCoefficient": "20.000"}
    others = [t for t in ET.parse(sc.route_file).getroot().iter("vType") if not t.get("id").startswith("auto")]
    assert all(t.get("lcAssertive") is None and not list(t.iter("param")) for t in others)
    cfg = ET.parse(sc.config_file).getroot()
    assert cfg.find("processing/lanechange.duration").get("value") == "5.5"
    assert cfg.find("processing/lateral-resolution") is None


def test_the_sublane_model_replaces_the_lane_change_duration(tmp_path):
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import with_params
    from tests.factories import tiny_site

    s = with_params(tiny_settings(main_vph=3000.0), {"lateral_resolution_m": 0.9, "lc_sigma": 0.3})
    sc = build_scenario(tiny_site(section_m=300.0), s, seed=3, minutes=0.5, directory=tmp_path)
    cfg = ET.parse(sc.config_file).getroot()
    assert cfg.find("processing/lateral-resolution").get("value") == "0.90"
    assert cfg.find("processing/lanechange.duration") is None
    assert {t.get("laneChangeModel") for t in ET.parse(sc.route_file).getroot().iter("vType")} == {"SL2015"}
    table, _ = record(sc, progress=False)
    # sublanes and lcSigma: the autos wander about their lane centre
    assert behaviour(table).lateral_dev_sd_m > 0.05


def test_driver_state_moves_the_run_and_defaults_keep_the_key(tmp_path):
    """SUMO runs the device (the trajectories change); unset behaviour leaves the settings' key
    and the written routes as they were."""
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import with_params
    from tests.factories import tiny_site

    base = tiny_settings(main_vph=3000.0, bottleneck_lanes=1, bottleneck_speed_mps=8.0)
    assert with_params(base, {}).to_dict() == base.to_dict()
    assert not any(k in base.to_dict()["drivers"] for k in ("awareness", "lc_sigma", "lc_assertive"))
    runs = {}
    for name, params in (("base", {}), ("aware", {"awareness": 0.2})):
        sc = build_scenario(tiny_site(section_m=300.0, with_ramp=True), with_params(base, params), seed=3, minutes=1.0,
                            directory=tmp_path / name)
        runs[name] = record(sc, progress=False)[0]
    a, b = runs["base"], runs["aware"]
    assert len(a) != len(b) or not np.array_equal(a["local_y_m"].to_numpy(), b["local_y_m"].to_numpy())


@pytest.mark.parametrize("key,value", [("awareness", 0.05), ("awareness", float("nan")), ("lc_impatience", 2.0),
                                       ("lc_sigma", -0.1), ("lc_sigma", 1.0), ("lc_cooperative", 1.5), ("speed_dev", 0.9)])
def test_behaviour_settings_out_of_range_are_refused(key, value):
    from sumo_scenarios.periods import with_params

    with pytest.raises(ValueError, match=key):
        with_params(tiny_settings(), {key: value})


def test_congestion_knob_carries_behaviour_of_the_nearer_period(monkeypatch):
    from sumo_scenarios import periods

    rec = {k: v for k, v in periods.PERIODS.items()}
    key = ("i80", "0400-0415")
    rec[key] = periods.with_params(rec[key], {"awareness": 0.25, "lc_sigma": 0.1})
    monkeypatch.setattr(periods, "PERIODS", rec)
    s = periods.congestion_settings("i80", rec[key].congestion)
    assert s.drivers.awareness == 0.25 and s.drivers.lc_sigma == 0.1
    assert dataclasses.replace(s.drivers).speed_factor == rec[key].drivers.speed_factor


def test_the_same_seed_gives_the_same_run_with_perception_errors(tmp_path):
    """The driver-state device draws its errors from SUMO's seeded generator: two runs of one seed
    are the same rows, another seed differs."""
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import with_params
    from tests.factories import tiny_site

    s = with_params(tiny_settings(main_vph=3000.0, bottleneck_lanes=1, bottleneck_speed_mps=8.0),
                    {"awareness": 0.2, "lc_assertive": 3.0, "lc_speed_gain_right": 1.0})
    tables = [record(build_scenario(tiny_site(section_m=300.0, with_ramp=True), s, seed=sd, minutes=1.0,
                                    directory=tmp_path / f"{i}"), progress=False)[0] for i, sd in enumerate((4, 4, 5))]
    pd.testing.assert_frame_equal(tables[0], tables[1])
    assert not tables[0].equals(tables[2])
