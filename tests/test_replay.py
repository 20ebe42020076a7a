"""The replay mode: boundary series read from the real fields (gen.replay), the flows per minute and
the variable speed sign a replayed scenario is built with, the sign slowing a tiny freeway's end in
libsumo, the run's key (the series, not the folder), and gen-scenes --replay end to end."""

import dataclasses
import hashlib
import json
import shutil
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sumo_scenarios.build import build_scenario, replay_intervals
from sumo_scenarios.replay import Replay, replay_settings
from sumo_scenarios.sites import get_site
from tests.factories import need_shared, tiny_settings, tiny_site


def tiny_replay(**kw) -> Replay:
    base = Replay("tiny", "tiny", main_vph=(1200.0, 2400.0), onramp_vph=(360.0, 0.0),
                  end_speed_mps=(20.0,) * 12 + (3.0,) * 12, lead_s=10.0, warmup_main_vph=600.0, warmup_onramp_vph=120.0)
    return dataclasses.replace(base, **kw)


def test_replayed_scenario_files(tmp_path):
    site, settings = tiny_site(with_ramp=True), tiny_settings()  # warm-up 20 s
    sc = build_scenario(site, settings, 1, 2.0, tmp_path, tiny_replay(control="sign"))
    assert replay_intervals(tiny_replay(), 20.0, sc.end_s) == [("w", 0.0, 10.0, -1), ("m00", 10.0, 70.0, 0),
                                                               ("m01", 70.0, 130.0, 1)]
    flows = {f.get("id"): f for f in ET.parse(sc.route_file).getroot().iter("flow")}
    # lane shares 0.5 / 0.5, counts rounded on each stream's running total: warm-up 300 veh/h per lane
    # for 10 s (0.83 due: 1), then 600 veh/h for 60 s (10.83 due: 11 in all, 10 more), then 1200 (20 more)
    counts = {k: int(f.get("number")) for k, f in flows.items()}
    assert (counts["main_L1_w"], counts["main_L1_m00"], counts["main_L2_m01"]) == (1, 10, 20)
    # on-ramp: 120 veh/h for 10 s (0.33: none yet), 360 veh/h for 60 s (6.33: 6), then nothing
    assert "onramp_main_w" not in flows and counts["onramp_main_m00"] == 6 and "onramp_main_m01" not in flows
    begins = [float(f.get("begin")) for f in flows.values()]
    assert begins == sorted(begins)  # SUMO reads flows in time order
    signs = ET.parse(sc.additional_file).getroot().find("variableSpeedSign")
    assert signs.get("lanes") == "down_0 down_1"
    steps = [(float(s.get("time")), float(s.get("speed"))) for s in signs.iter("step")]
    # the 20 s warm-up shows the record's last 20 s (3 m/s), then the record from its start
    assert steps[:5] == [(0.0, 3.0), (5.0, 3.0), (10.0, 3.0), (15.0, 3.0), (20.0, 20.0)]
    assert steps[-1] == (135.0, 3.0) and len(steps) == 28  # 4 warm-up steps, then the 24 recorded (to 140 s)
    assert tiny_replay(end_speed_mps=(0.2, 5.0)).sign_steps(10.0, 30.0) == [(0.0, 1.0), (5.0, 5.0), (10.0, 1.0),
                                                                          (15.0, 5.0)]
    assert "site.add.xml" in sc.config_file.read_text()
    for other in (build_scenario(site, settings, 1, 2.0, tmp_path / "plain"),  # no replay
                  build_scenario(site, settings, 1, 2.0, tmp_path / "vehicles", tiny_replay(control="vehicles")),
                  build_scenario(site, settings, 1, 2.0, tmp_path / "track", tiny_replay())):  # track: the default
        assert other.additional_file is None and "additional" not in other.config_file.read_text()
    assert tiny_replay().control == "track"
    with pytest.raises(ValueError, match="replay control 'both'"):
        build_scenario(site, settings, 1, 2.0, tmp_path / "bad", tiny_replay(control="both"))


@pytest.mark.parametrize("control", ["vehicles", "sign", "track"])
def test_the_replayed_end_speed_slows_the_end_of_the_section(tmp_path, control):
    from gen.sumo_run import record

    site, settings = tiny_site(), tiny_settings(warmup_s=40.0)
    ends = {}
    for v in (3.0, 25.0):
        rp = tiny_replay(main_vph=(2400.0,), onramp_vph=(), end_speed_mps=(v,) * 12, control=control)
        table, stats = record(build_scenario(site, settings, 1, 1.0, tmp_path / str(v), rp), progress=False)
        ends[v] = table.loc[table["local_y_m"] > 140.0, "speed_mps"].median()
        assert stats.teleports == 0
    assert ends[3.0] < 4.5 and ends[25.0] > 12.0


def test_the_tracking_sign_brings_the_stretch_to_the_replayed_speed(tmp_path):
    """IDM drivers run below a sign's speed; the tracking sign shows more, so the vehicles at the
    section's end drive the replayed speed."""
    from gen.sumo_run import record

    site, settings = tiny_site(), tiny_settings(warmup_s=40.0)
    down = {}
    for control in ("sign", "track"):
        rp = tiny_replay(main_vph=(3000.0,), onramp_vph=(), end_speed_mps=(12.0,) * 12, control=control)
        table, _ = record(build_scenario(site, settings, 1, 1.0, tmp_path / control, rp), progress=False)
        down[control] = table.loc[table["local_y_m"] > 140.0, "speed_mps"].median()
    assert down["sign"] < 0.9 * 12.0  # below the sign (measured 9.7 m/s)
    assert abs(down["track"] - 12.0) < 0.25 * abs(down["sign"] - 12.0)  # measured 11.9 m/s
    # the measure can be the stretch's first metres only: a part no vehicle's front is ever in
    # leaves every step unmeasured, so the sign shows the replayed speed throughout
    rp = tiny_replay(main_vph=(3000.0,), onramp_vph=(), end_speed_mps=(12.0,) * 12, track_measure_m=1e-6)
    _, stats = record(build_scenario(site, settings, 1, 1.0, tmp_path / "none", rp), progress=False)
    assert {v for _, v in stats.sign_shown} == {12.0}
    rp = dataclasses.replace(rp, track_measure_m=30.0)  # half the tiny site's 60 m stretch
    _, stats = record(build_scenario(site, settings, 1, 1.0, tmp_path / "half", rp), progress=False)
    assert max(v for _, v in stats.sign_shown) > 13.0


def test_read_replay_from_the_real_fields(tmp_path):
    macro = need_shared("ngsim", "macro")
    from gen.replay import read_replay

    r = read_replay(macro, "i80", "0400-0415")
    assert len(r.main_vph) == 15 and len(r.onramp_vph) == 15 and r.offramp_vph == () and len(r.end_speed_mps) == 180
    assert 6000 < np.median(r.main_vph) < 8500 and 300 < np.mean(r.onramp_vph) < 1300  # section ~7,660 veh/h
    assert 20.0 <= r.lead_s <= 150.0 and min(r.end_speed_mps) > 0
    early, later = (read_replay(macro, "i80", "0400-0415", end_lead_s=s) for s in (5.0, 20.0))  # 1 and 4 cells ahead
    assert later.end_speed_mps[:-4] == early.end_speed_mps[3:-1] and later.end_speed_mps[-4:] == (early.end_speed_mps[-1],) * 4
    assert r.end_speed_mps[:-3] == early.end_speed_mps[2:-1]  # the default: 15 s, 3 cells
    assert later.digest() != r.digest() and later.main_vph == r.main_vph
    u = read_replay(macro, "us101", "0805-0820")
    assert len(u.offramp_vph) == 15 and min(u.offramp_vph) >= 0
    # the key holds the series, not the folder: a copy of the files gives the same run key
    from gen.simulate import RunSpec
    from gen.traffic.macro import macro_files

    copy = tmp_path / "macro"
    copy.mkdir()
    for f in macro_files("i80", "0400-0415")[:3]:
        shutil.copy(macro / f, copy / f)
    a = RunSpec("i80", "0400-0415", None, 15.0, 0, tmp_path / "a", replay=macro)
    b = RunSpec("i80", "0400-0415", None, 15.0, 0, tmp_path / "a", replay=copy)
    plain = RunSpec("i80", "0400-0415", None, 15.0, 0, tmp_path / "a")
    assert a.key() == b.key() != plain.key()
    assert a.settings().bottleneck_lanes == 6 and a.settings().bottleneck_speed_mps == pytest.approx(29.06)
    with pytest.raises(ValueError, match="at most the 15 recorded minutes"):
        dataclasses.replace(a, minutes=16.0).validate()


def test_a_synthetic_run_keeps_its_key():
    """The replay option leaves the key of every run without it as it was (existing runs stay valid)."""
    from gen.output import versions
    from gen.simulate import RunSpec
    from sumo_scenarios.build import NETWORK_VERSION

    spec = RunSpec("i80", "0500-0515", None, 15.0, 0, Path("x"))
    blob = json.dumps({"settings": spec.settings().to_dict(), "minutes": 15.0, "seed": 0, "site": repr(get_site("i80")),
                       "network": NETWORK_VERSION, "window": asdict(spec.window), "ngsim_txt": False,
                       "versions": versions()}, sort_keys=True, default=str)
    assert spec.key() == hashlib.sha256(blob.encode()).hexdigest()[:16]
    assert replay_settings(spec.settings(), get_site("i80")).bottleneck_lanes == 6


@pytest.mark.slow
def test_gen_scenes_replay_end_to_end(tmp_path, monkeypatch, capsys):
    macro = need_shared("ngsim", "macro")
    from gen.cli import main

    monkeypatch.chdir(tmp_path)
    argv = ["--period", "0400-0415", "--replay", "--macro", str(macro), "--minutes", "1", "--warmup-s", "90",
            "--no-progress"]
    assert main(argv) == 0
    run = tmp_path / "data" / "sumo" / "i80-0400-0415-replay-s0"
    meta = json.loads((run / "meta.json").read_text())
    assert meta["replay"]["macro"] == str(macro) and len(meta["replay"]["main_vph"]) == 15
    assert meta["settings"]["bottleneck_lanes"] == 6
    t = pd.read_parquet(run / "trajectories.parquet")
    assert t["vehicle_id"].nunique() > 50
    assert main(argv) == 0  # the same run again: skipped
    assert main(argv[:5] + ["--out", str(run), "--minutes", "1", "--warmup-s", "90"]) == 0  # the same run by --out
    # the tracking sign (the default) records what it showed: every 5 s step of warm-up and record
    assert meta["replay"]["control"] == "track"
    shown = meta["replay"]["sign_shown"]
    assert len(shown) == (90 + 60) // 5 and all(v >= 1.0 for _, v in shown)
    assert "site.add.xml" not in (run / "scenario" / "site.sumocfg").read_text()
    # another control is another run: its own folder by default, refused in the track run's folder
    assert main(argv + ["--replay-control", "sign"]) == 0
    sign = tmp_path / "data" / "sumo" / "i80-0400-0415-replay-sign-s0"
    assert json.loads((sign / "meta.json").read_text())["replay"]["control"] == "sign"
    assert "sign_shown" not in json.loads((sign / "meta.json").read_text())["replay"]
    before = (run / "meta.json").read_bytes()
    assert main(argv + ["--replay-control", "sign", "--out", str(run)]) == 2
    assert "replay_control" in capsys.readouterr().err
    assert (run / "meta.json").read_bytes() == before
    # a replay written before the controls were named held the sign: refused under the default too
    old = json.loads(before)
    old["key"], old["replay"] = "0" * 16, {k: v for k, v in old["replay"].items() if k not in ("control", "sign_shown")}
    (sign / "meta.json").write_text(json.dumps(old))  # a meta changed by hand: the run is no longer the tool's
    assert main(argv + ["--out", str(sign)]) == 2 and "never replaced" in capsys.readouterr().err
