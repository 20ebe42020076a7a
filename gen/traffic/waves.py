"""Stop-and-go waves in a 20 ft x 5 s speed field: how fast they travel and how coherently.

The measure (:func:`wave_measure`), the same for simulated and real fields (:class:`gen.traffic.macro.Fields`):

1. the speed series of two bands of the section, by default the cells whose centres lie at
   15-25 % and at 75-85 % of its length (mean speed over the band's rows, per 5 s column);
2. trends slower than about 60 s removed from each: the series minus its centred moving mean
   over 13 columns of 5 s (the odd count nearest 60 s, so the mean is centred; shorter at the
   ends);
3. the Pearson correlation of the downstream band's series with the upstream band's series
   ``lag`` later, for lags of 0-120 s (a wave that runs upstream reaches the upstream band after
   the downstream one);
4. the peak of that correlation, and the lag at the peak refined by a parabola through the peak
   and its two neighbours; the wave speed is minus the distance between the band centres over
   that lag (km/h, negative: upstream).

:func:`field_correlation` is the cell-by-cell Pearson correlation of two speed fields (a replayed
run against the real quarter-hour it replays). :func:`field_match` takes it apart place by place
(:class:`FieldMatch`): the same correlation with each row's own mean over time removed from both
fields (what is left is when each place runs faster or slower than its mean, not the mean speed
profile along the section), and per tenth of the section the correlation over time of the two
band series, the same with trends slower than a minute removed (the waves alone) and the two
mean speeds.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np

from gen.traffic.macro import CELL_S, band_rows

BANDS: tuple[tuple[float, float], tuple[float, float]] = ((0.15, 0.25), (0.75, 0.85))
"""(upstream band, downstream band) as fractions of the section length from its upstream edge."""

DETREND_S = 60.0
"""Window of the moving mean removed from each band series, s."""

MAX_LAG_S = 120.0
"""Largest lag of the cross-correlation, s."""

PROFILE_BANDS = 10
"""Equal bands of the section :func:`field_match` reads place by place (tenths)."""


@dataclass(frozen=True)
class Wave:
    """The waves of one speed field."""

    speed_kmh: float
    """Wave speed, km/h (negative: travelling upstream); NaN where the peak lies at lag 0."""
    peak_corr: float
    """Peak correlation between the two bands' detrended series over the lags."""
    lag_s: float
    """Lag at the peak, s (refined between columns)."""
    distance_m: float
    """Distance between the centres of the two bands, m."""

    def to_dict(self) -> dict:
        return asdict(self)


def band_series(speed: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Mean speed over a band's rows per time column (NaN cells left out; a column with no
    finite cell is NaN)."""
    sub = speed[band_rows(speed.shape[0], lo, hi)]
    n = np.isfinite(sub).sum(axis=0)
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, np.nansum(sub, axis=0) / np.maximum(n, 1), np.nan)


def detrend(x: np.ndarray, window: int) -> np.ndarray:
    """``x`` minus its centred moving mean over ``window`` samples (an even ``window`` is widened
    by one so the mean is centred; NaN samples left out of the mean and kept NaN)."""
    x = np.asarray(x, np.float64)
    ok = np.isfinite(x)
    k = np.ones(max(1, int(window)) // 2 * 2 + 1)
    lo = (len(k) - 1) // 2  # the centred part of the full convolution (any length of x)
    s = np.convolve(np.where(ok, x, 0.0), k)[lo:lo + len(x)]
    c = np.convolve(ok.astype(np.float64), k)[lo:lo + len(x)]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok & (c > 0), x - s / c, np.nan)


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of two equal-length series over the samples finite in both."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    x, y = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
    den = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / den) if den > 0 else float("nan")


def lagged_corr(down: np.ndarray, up: np.ndarray, max_lag: int) -> np.ndarray:
    """Pearson correlation of ``down[t]`` with ``up[t + lag]`` for lag 0..max_lag (samples)."""
    out = np.full(max_lag + 1, np.nan)
    n = len(down)
    for lag in range(min(max_lag, n - 3) + 1):
        out[lag] = _pearson(down[:n - lag], up[lag:])
    return out


def peak_lag(c: np.ndarray) -> tuple[int, float]:
    """The sample of a lagged correlation's peak and its refinement by a parabola through the peak
    and its two neighbours (a shift within -0.5..0.5 samples; 0 at an end or a flat top)."""
    k = int(np.nanargmax(c))
    shift = 0.0
    if 0 < k < len(c) - 1 and np.isfinite(c[k - 1]) and np.isfinite(c[k + 1]):
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        shift = 0.5 * (c[k - 1] - c[k + 1]) / den if den < 0 else 0.0
    return k, shift


def wave_measure(speed: np.ndarray, cell_m: float, cell_s: float, bands=BANDS, detrend_s: float = DETREND_S,
                 max_lag_s: float = MAX_LAG_S) -> Wave:
    """The :class:`Wave` of a speed field (rows = space cells from upstream, columns = time
    cells; any unit: only correlations and lags are used)."""
    speed = np.asarray(speed, np.float64)
    (ulo, uhi), (dlo, dhi) = bands
    window = int(round(detrend_s / cell_s))
    up = detrend(band_series(speed, ulo, uhi), window)
    down = detrend(band_series(speed, dlo, dhi), window)
    n_rows = speed.shape[0]
    centre = lambda lo, hi: (band_rows(n_rows, lo, hi).mean() + 0.5) * cell_m  # noqa: E731
    dist = centre(dlo, dhi) - centre(ulo, uhi)
    c = lagged_corr(down, up, int(round(max_lag_s / cell_s)))
    if not np.isfinite(c).any():
        return Wave(float("nan"), float("nan"), float("nan"), float(dist))
    k, shift = peak_lag(c)
    lag_s = (k + shift) * cell_s
    speed_kmh = -3.6 * dist / lag_s if lag_s > 0 else float("nan")
    return Wave(float(speed_kmh), float(c[k]), float(lag_s), float(dist))


def field_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation over the cells both fields hold (the common rows and columns, finite
    in both)."""
    n, m = min(a.shape[0], b.shape[0]), min(a.shape[1], b.shape[1])
    return _pearson(np.asarray(a, np.float64)[:n, :m].ravel(), np.asarray(b, np.float64)[:n, :m].ravel())


@dataclass(frozen=True)
class FieldMatch:
    """How a simulated speed field follows the real one, place by place (:func:`field_match`)."""

    field_corr: float
    """Cell-by-cell Pearson correlation (:func:`field_correlation`)."""
    anomaly_corr: float
    """The same with each row's own mean over time removed from both fields: the correlation of
    when each place runs faster or slower than its mean, whatever its mean speed."""
    band_corr: tuple[float, ...]
    """Per band of the section from upstream (the rows split into equal runs, each row in one
    band): Pearson correlation over time of the two fields' band series (mean speed over the
    band's rows per column)."""
    wave_corr: tuple[float, ...]
    """Per band: the same with trends slower than about a minute removed from both series (as
    :func:`wave_measure` removes them): whether the waves themselves coincide, not the slow
    changes of the quarter-hour."""
    sim_kmh: tuple[float, ...]
    """Per band: the simulated field's mean cell speed, km/h."""
    real_kmh: tuple[float, ...]
    """Per band: the real field's mean cell speed, km/h."""

    def halves(self, name: str) -> tuple[float, float]:
        """The mean of a per-band figure (``"band_corr"``, ``"wave_corr"``, ...) over the upstream
        and over the downstream half of the bands."""
        v = np.asarray(getattr(self, name), np.float64)
        with warnings.catch_warnings():  # a half without a finite band gives NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            return float(np.nanmean(v[:len(v) // 2])), float(np.nanmean(v[len(v) // 2:]))

    def to_dict(self) -> dict:
        return asdict(self)


def field_match(sim: np.ndarray, real: np.ndarray, n_bands: int = PROFILE_BANDS, cell_s: float = CELL_S,
                detrend_s: float = DETREND_S) -> FieldMatch:
    """:class:`FieldMatch` of two speed fields in m/s (the common rows and columns; ``cell_s``:
    the columns' length, s)."""
    n, m = min(sim.shape[0], real.shape[0]), min(sim.shape[1], real.shape[1])
    a, b = np.asarray(sim, np.float64)[:n, :m], np.asarray(real, np.float64)[:n, :m]
    both = np.isfinite(a) & np.isfinite(b)
    a, b = np.where(both, a, np.nan), np.where(both, b, np.nan)
    corr, wave, sk, rk = [], [], [], []
    window = int(round(detrend_s / cell_s))
    edges = np.linspace(0, n, n_bands + 1).round().astype(int)  # the rows, split into n_bands runs
    with warnings.catch_warnings():  # rows, columns or bands without a finite cell give NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        am = a - np.nanmean(a, axis=1, keepdims=True)
        bm = b - np.nanmean(b, axis=1, keepdims=True)
        for lo, hi in zip(edges[:-1], edges[1:]):
            sa, sb = np.nanmean(a[lo:hi], axis=0), np.nanmean(b[lo:hi], axis=0)  # (columns,) m/s
            corr.append(_pearson(sa, sb))
            wave.append(_pearson(detrend(sa, window), detrend(sb, window)))
            sk.append(float(3.6 * np.nanmean(sa)))
            rk.append(float(3.6 * np.nanmean(sb)))
    return FieldMatch(field_correlation(a, b), _pearson(am.ravel(), bm.ravel()), tuple(corr), tuple(wave), tuple(sk),
                      tuple(rk))
