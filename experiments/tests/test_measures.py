"""The experiments' measures (experiments.measures) on hand-made fields and series."""

import numpy as np
import pytest

from experiments.measures import density_by_speed, response_delay
from gen.traffic.macro import Fields, fields
from tests.factories import make_table


def test_density_by_speed():
    # A drives 100 m at 10 m/s in 10 s; B drives 50 m at 5 m/s in the same 10 s
    t = make_table({1: [(f, 1.8, 1.0 * f, 1) for f in range(100)], 2: [(f, 5.5, 0.5 * f, 2) for f in range(100)]})
    t.loc[t["vehicle_id"] == 1, "speed_mps"] = 10.0
    t.loc[t["vehicle_id"] == 2, "speed_mps"] = 5.0
    f = fields(t, length_m=100.0, duration_s=10.0, cell_m=50.0, cell_s=5.0)
    # the cells at 5 (B alone), 7.5 and 10 m/s fall in the 2-5, 5-8 and 8-12 m/s bins; none is faster
    d = density_by_speed(f)
    assert d[0] == pytest.approx(1000 * 5.0 / 250.0) and d[1] == pytest.approx(1000 * 10.0 / 250.0)
    assert d[2] == pytest.approx(1000 * f.density_vpm[1, 1]) and np.isnan(d[3])
    g = Fields(np.array([[3.0, 3.5, 4.0]]), np.array([[0.01, 0.02, 0.06]]), np.zeros((1, 3)))
    assert density_by_speed(g, bins=((2.0, 5.0),)) == (20.0,)  # the median cell, veh/km


def test_response_delay():
    rng = np.random.default_rng(5)
    x = np.convolve(rng.normal(0, 1, 400), np.ones(6) / 6, mode="same")  # a wavy series, 5 s steps
    assert response_delay(x, np.concatenate([np.zeros(3), x[:-3]]), 5.0) == pytest.approx(15.0, abs=2.0)
    assert response_delay(x, x, 5.0) == pytest.approx(0.0, abs=1.0)
    assert np.isnan(response_delay(np.full(50, np.nan), x[:50], 5.0))
