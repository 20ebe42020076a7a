"""The site descriptions against the CAD geometry, and the networks netconvert builds from them."""

import re

import numpy as np
import pytest

from sumo_scenarios.build import build_scenario, driver_types, write_network
from sumo_scenarios.periods import ALIASES, PERIODS, congestion_settings, resolve_period
from sumo_scenarios.sites import I80, SITES, US101, get_site
from tests.factories import lateral_offsets_m, need_shared, read_polylines, tiny_settings, tiny_site


def test_lane_spacing_matches_cad():
    c80 = read_polylines(need_shared("ngsim", "geometry", "centerlines80.txt"))
    off = lateral_offsets_m(c80, [f"centerline{i}" for i in range(1, 7)])
    assert np.diff(off)[:4] == pytest.approx([I80.lane_width_m] * 4, abs=0.15)
    c101 = read_polylines(need_shared("ngsim", "geometry", "centerlines101.txt"))
    off = lateral_offsets_m(c101, [f"centerline{i}" for i in range(1, 6)])
    assert np.diff(off).mean() == pytest.approx(US101.lane_width_m, abs=0.15)


def test_sites_lanes_and_ramps():
    assert I80.section_length_m == pytest.approx(502.9, abs=1)
    assert US101.section_length_m == pytest.approx(640.1, abs=1)
    assert set(I80.lane_map().values()) == {1, 2, 3, 4, 5, 6, 7}
    assert set(US101.lane_map().values()) == {1, 2, 3, 4, 5, 6, 7, 8}
    assert I80.segment("s1").start_m == pytest.approx(180.0)  # Powell St ramp reaches lane 6
    with pytest.raises(ValueError, match="unknown location"):
        get_site("lankershim")


def test_periods_and_aliases():
    assert len(PERIODS) == 6
    for alias, locs in ALIASES.items():
        for loc, per in locs.items():
            assert resolve_period(loc, alias).period == per
    with pytest.raises(ValueError, match="unknown period"):
        resolve_period("i80", "0750-0805")


def test_congestion_knob_ends_and_monotone():
    free, jam = congestion_settings("i80", 0.0), congestion_settings("i80", 1.0)
    assert free.bottleneck_lanes == 6 and free.bottleneck_speed_mps > jam.bottleneck_speed_mps
    # the knob passes through the calibrated periods at their levels
    for (loc, per), p in PERIODS.items():
        k = congestion_settings(loc, p.congestion)
        assert (k.main_vph, k.bottleneck_speed_mps, k.bottleneck_lanes) == pytest.approx((p.main_vph, p.bottleneck_speed_mps, p.bottleneck_lanes))
    with pytest.raises(ValueError):
        congestion_settings("i80", 1.5)


def _lanes(net_text: str, edge: str):
    return re.findall(rf'<lane id="{edge}_(\d+)" index="\d+"[^>]*width="([\d.]+)"[^>]*shape="([^"]+)"', net_text)


@pytest.mark.parametrize("site", list(SITES.values()), ids=list(SITES))
def test_real_site_networks_build(tmp_path, site):
    per = resolve_period(site.name, "congested")
    net = write_network(site, per, tmp_path).read_text()
    for seg in site.segments[:4]:
        lanes = _lanes(net, seg.name)
        assert len(lanes) == len(seg.lanes), seg.name
        # lane i's centre lies at local_x = (lanes - i - 0.5) * width from the left edge (y = 0)
        for i, w, shape in lanes:
            y = float(shape.split()[0].split(",")[1])
            assert -y == pytest.approx((len(seg.lanes) - int(i) - 0.5) * float(w), abs=0.05)


def test_tiny_scenario_files(tmp_path):
    sc = build_scenario(tiny_site(with_ramp=True), tiny_settings(), 1, 0.5, tmp_path)
    assert sc.net_file.exists() and sc.route_file.exists() and sc.config_file.exists()
    a = sc.route_file.read_bytes()
    sc2 = build_scenario(tiny_site(with_ramp=True), tiny_settings(), 1, 0.5, tmp_path / "again")
    assert sc2.route_file.read_bytes() == a  # same seed, same driver types and flows
    sc3 = build_scenario(tiny_site(with_ramp=True), tiny_settings(), 2, 0.5, tmp_path / "other")
    assert sc3.route_file.read_bytes() != a


def test_hov_lane_reserved_only_with_a_hov_share(tmp_path):
    import dataclasses


    site = dataclasses.replace(tiny_site(n_lanes=3), hov_lane=1)
    open_net = write_network(site, tiny_settings(), tmp_path / "open").read_text()
    assert 'allow="hov"' not in open_net  # no share: every lane open to all, the network unchanged
    sc = build_scenario(site, tiny_settings(main_vph=3000.0, hov_share=0.3), 1, 1.0, tmp_path / "hov")
    types = [t for t in driver_types(sc.settings, 1) if t["vClass"] in ("passenger", "hov")]
    assert sum(float(t["probability"]) for t in types if t["vClass"] == "hov") == pytest.approx(0.3 * sum(
        float(t["probability"]) for t in types), rel=1e-4)
    import libsumo

    from sumo_scenarios.build import _bottlenecked, find_binary

    reserved = {f"{seg.name}_{seg.lanes.index(1)}" for seg in _bottlenecked(site, sc.settings)[1:]}
    net = sc.net_file.read_text()
    assert len(reserved) == 5 and all(re.search(f'<lane id="{lane}"[^>]*allow="hov"', net) for lane in reserved)
    libsumo.start([find_binary("sumo"), *sc.sumo_args()])
    try:
        classes = {}
        for _ in range(int(sc.end_s / 0.1)):
            libsumo.simulationStep()
            for v in libsumo.vehicle.getIDList():
                classes.setdefault(libsumo.vehicle.getVehicleClass(v), set()).add(libsumo.vehicle.getLaneID(v) in reserved)
    finally:
        libsumo.close()
    # high-occupancy vehicles use the reserved lane; no other vehicle is ever on it
    assert classes["hov"] == {True, False} and classes["passenger"] == {False}


def test_stratified_drivers_hold_the_same_values_on_every_seed():
    """Stratified, each seed draws the same values of each auto parameter (the strata's midpoints)
    in another pairing; at random the drawn mean T moves from seed to seed. The flag is off by
    default and then absent from the settings' dict, so the runs' keys stay as they were."""
    from sumo_scenarios.periods import with_params

    base = resolve_period("i80", "0500-0515")
    assert "stratified" not in base.to_dict()["drivers"]
    strat = with_params(base, {"stratified": 1.0})
    assert strat.to_dict()["drivers"]["stratified"] is True

    def autos(settings, seed, key):
        return [float(t[key]) for t in driver_types(settings, seed) if t["id"].startswith("auto_")]

    for key in ("length", "minGap", "tau", "accel", "decel"):
        a, b = autos(strat, 0, key), autos(strat, 1, key)
        assert sorted(a) == sorted(b) and a != b
    taus = [np.mean(autos(strat, s, "tau")) for s in range(4)]
    assert max(taus) - min(taus) < 1e-9
    assert np.median(autos(strat, 0, "tau")) == pytest.approx(base.drivers.tau_s[0], abs=0.05)
    random_taus = [np.mean(autos(base, s, "tau")) for s in range(4)]
    assert max(random_taus) - min(random_taus) > 0.05
    # everything else is drawn as before: the speed gains, the trucks
    assert autos(strat, 3, "lcSpeedGain") == autos(base, 3, "lcSpeedGain")
    assert [t for t in driver_types(strat, 3) if not t["id"].startswith("auto_")] == \
           [t for t in driver_types(base, 3) if not t["id"].startswith("auto_")]
