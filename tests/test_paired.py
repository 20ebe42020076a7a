"""The clustered bootstrap of the paired differences on hand-made numbers with a known answer."""

import numpy as np
import pytest

from study.paired import WindowErrors, cluster_rule, paired_difference, unit_weights, units_of


def two_runs(source="sumo", per_run=50, frames=None):
    """Run A: model a's squared error 4, b's 1 (RMSE 2 against 1); run B: both 1. Every vehicle of
    a run alike, so only the runs vary."""
    veh, sa, sb = [], [], []
    for run, (ea, eb) in ((0, (4.0, 1.0)), (1, (1.0, 1.0))):
        for v in range(per_run):
            veh.append(f"{source}/us101/0750-0805/{run}/{v}")
            sa.append(ea)
            sb.append(eb)
    n = len(veh)
    fr = np.arange(n) if frames is None else frames
    ok = np.ones((n, 25), bool)
    mk = lambda s: WindowErrors(np.repeat(np.array(s)[:, None], 25, 1), ok, np.array(veh), fr)  # noqa: E731
    return mk(sa), mk(sb)


def test_the_run_bootstrap_spans_what_the_runs_give():
    a, b = two_runs()
    p = paired_difference([a], [b], n_boot=2000, cluster="run")
    # replicates: both runs A -> 2 - 1 = 1; both B -> 0; one of each -> sqrt(2.5) - 1
    assert p.mean["average"] == pytest.approx(np.sqrt(2.5) - 1)
    assert p.low["average"] == pytest.approx(0.0, abs=1e-12) and p.high["average"] == pytest.approx(1.0)
    assert (p.cluster, p.runs, p.units, p.vehicles) == ("run", 2, 100, 100)
    # the vehicles alone, as if independent, give a far narrower interval that misses both ends
    v = paired_difference([a], [b], n_boot=2000, cluster="vehicle")
    assert v.mean["average"] == pytest.approx(p.mean["average"])
    assert 0.0 < v.low["average"] < v.high["average"] < 1.0 and v.high["average"] - v.low["average"] < 0.4
    assert cluster_rule(a.vehicle) == "run"


def test_a_real_target_resamples_one_minute_blocks():
    # one recording; the first 50 windows' current frames in minute 0, the others in minute 1
    frames = np.r_[np.arange(0, 500, 10), 600 + np.arange(0, 500, 10)]
    a, b = two_runs("ngsim", frames=frames)
    a.vehicle = b.vehicle = np.array([k.replace("/1/", "/0/") for k in a.vehicle])  # one period, one "run"
    assert cluster_rule(a.vehicle) == "time"
    assert len(np.unique(units_of(a, "time"))) == 2
    p = paired_difference([a], [b], n_boot=2000)
    assert p.cluster == "time" and p.units == 2 and p.runs == 1
    assert p.low["average"] == pytest.approx(0.0, abs=1e-12) and p.high["average"] == pytest.approx(1.0)


def test_run_weights_draw_whole_runs_then_their_vehicles():
    order = np.array(sorted([f"sumo/x/p/{r}/{v}" for r in range(3) for v in range(4 + r)]))
    w = unit_weights(order, "run", 300, np.random.default_rng(0))
    runs = np.array([k.rsplit("/", 1)[0] for k in order])
    for r in np.unique(runs):
        m = runs == r
        mass = w[:, m].sum(1)
        assert np.all(mass % m.sum() == 0)  # a run is drawn a whole number of times
    assert (w[:, runs == runs[0]].sum(1) == 0).any()  # some replicates leave a run out
    with pytest.raises(ValueError, match="bootstrap scheme"):
        a, b = two_runs()
        paired_difference([a], [b], cluster="windows")
