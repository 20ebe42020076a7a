"""The wave measure (gen.traffic.waves) on hand-made fields with a known wave speed, on noise, and on the
real NGSIM fields (the figures the real road gives); the cell-by-cell field correlation."""

import numpy as np
import pytest

from gen.traffic.macro import CELL_M, CELL_S
from gen.traffic.waves import band_rows, band_series, detrend, field_correlation, field_match, wave_measure
from tests.factories import need_shared


def travelling(speed_kmh: float, n_rows: int = 81, n_cols: int = 180, seed: int = 0) -> np.ndarray:
    """A speed field (m/s) whose oscillations (periods 30-90 s) travel at ``speed_kmh`` (negative:
    upstream), plus a slow trend that the measure must ignore."""
    rng = np.random.default_rng(seed)
    periods = rng.uniform(30.0, 90.0, 6)
    phases = rng.uniform(0, 2 * np.pi, 6)
    x = (np.arange(n_rows) + 0.5) * CELL_M  # m
    t = (np.arange(n_cols) + 0.5) * CELL_S  # s
    c = speed_kmh / 3.6  # m/s
    tau = t[None, :] - (x[:, None] - x[-1]) / c  # the time the pattern passed the downstream end
    g = sum(np.sin(2 * np.pi * tau / p + ph) for p, ph in zip(periods, phases))
    return 8.0 + 1.5 * g + 0.01 * t[None, :]  # (rows, cols)


@pytest.mark.parametrize("kmh", [-12.0, -20.0, -40.0])
def test_a_known_wave_is_measured(kmh):
    w = wave_measure(travelling(kmh), CELL_M, CELL_S)
    assert w.speed_kmh == pytest.approx(kmh, rel=0.1)
    assert w.peak_corr > 0.9
    # band centres at 15-25 % and 75-85 % of 81 rows of 20 ft: 60 % of the section apart
    assert w.distance_m == pytest.approx(0.6 * 81 * CELL_M, rel=0.03)


def test_noise_has_no_wave():
    rng = np.random.default_rng(3)
    w = wave_measure(rng.normal(8.0, 2.0, (81, 180)), CELL_M, CELL_S)
    assert w.peak_corr < 0.35


def test_bands_detrend_and_nan_cells():
    assert band_rows(100, 0.15, 0.25).tolist() == list(range(15, 25))
    with pytest.raises(ValueError, match="holds no row"):
        band_rows(3, 0.6, 0.7)
    ramp = np.arange(100.0)
    assert np.abs(detrend(ramp, 12)[10:-10]).max() < 1e-9  # a linear trend is gone inside the series
    assert detrend(np.array([1.0, 2.0, 3.0]), 12).tolist() == [-1.0, 0.0, 1.0]  # a series shorter than the window
    short = wave_measure(travelling(-20.0, n_cols=6), CELL_M, CELL_S)  # 30 s: lags up to 15 s only
    assert np.isfinite(short.peak_corr)
    f = np.ones((10, 4))
    f[2, 1] = np.nan
    f[:, 3] = np.nan
    s = band_series(f, 0.0, 1.0)
    assert s[:3].tolist() == [1.0, 1.0, 1.0] and np.isnan(s[3])


def test_field_correlation():
    a = travelling(-20.0)
    assert field_correlation(a, a) == pytest.approx(1.0)
    assert field_correlation(a, -a) == pytest.approx(-1.0)
    b = a.copy()
    b[:10] = np.nan  # cells missing in one field are left out
    assert field_correlation(a[:, :100], b) == pytest.approx(1.0)
    assert np.isnan(field_correlation(np.full((3, 3), np.nan), a))


def test_field_match_tells_the_mean_profile_from_the_waves():
    real = travelling(-20.0)
    # the same waves on another mean speed profile: 12 m/s faster at the upstream edge, none at the end
    profile = np.linspace(12.0, 0.0, real.shape[0])[:, None]
    m = field_match(real + profile, real)
    assert m.field_corr < 0.75  # the pooled correlation sees the profile
    assert m.anomaly_corr == pytest.approx(1.0)  # each place's deviations from its mean are the real ones
    assert len(m.band_corr) == 10 and min(m.band_corr) > 0.99 and min(m.wave_corr) > 0.99
    assert m.sim_kmh[0] - m.real_kmh[0] == pytest.approx(3.6 * 11.4, abs=1.0) and abs(m.sim_kmh[-1] - m.real_kmh[-1]) < 3.0
    late = np.roll(real, 4, axis=1)  # the same field 20 s late
    assert field_match(late, real).anomaly_corr < field_match(real, real).anomaly_corr
    # slow changes alone (no wave shorter than a few minutes) coincide in band_corr, not in wave_corr
    rng = np.random.default_rng(1)
    t = np.arange(real.shape[1])
    slow = 8.0 + 3.0 * np.sin(2 * np.pi * t / 180.0)[None, :] + np.zeros((real.shape[0], 1))
    noisy = slow + rng.normal(0.0, 1.0, slow.shape)
    m = field_match(noisy, slow + rng.normal(0.0, 1.0, slow.shape))
    assert min(m.band_corr) > 0.8 and max(np.abs(m.wave_corr)) < 0.4
    assert np.isnan(field_match(np.full((20, 30), np.nan), real).field_corr)


def test_real_waves_cross_the_section_upstream():
    """The six real periods: waves at -18 to -23 km/h, peak correlation 0.26-0.61."""
    macro = need_shared("ngsim", "macro")
    from gen.traffic.macro import REAL_FILES, read_real_fields

    got = {}
    for loc, per in REAL_FILES:
        f = read_real_fields(macro, loc, per)
        got[(loc, per)] = wave_measure(f.speed_mps, f.cell_m, f.cell_s)
    assert all(-23.0 <= w.speed_kmh <= -18.0 for w in got.values()), got
    assert all(0.25 <= w.peak_corr <= 0.62 for w in got.values()), got
    assert got[("us101", "0805-0820")].peak_corr == pytest.approx(0.61, abs=0.01)
