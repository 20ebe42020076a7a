"""Measures only the experiments use: a field's density per speed bin and the lag at which one
series follows another (a replay's end band behind the speed its control imposes)."""

from __future__ import annotations

import numpy as np

from gen.traffic.macro import Fields
from gen.traffic.spacing import SPEED_BINS_MPS
from gen.traffic.waves import DETREND_S, detrend, lagged_corr, peak_lag


def density_by_speed(f: Fields, bins: tuple[tuple[float, float], ...] = SPEED_BINS_MPS) -> tuple[float, ...]:
    """Median density, veh/km (all lanes), of the cells whose speed lies in each speed bin
    (m/s, ``lo < v <= hi``; default :data:`gen.traffic.spacing.SPEED_BINS_MPS`): the field's density
    against speed, to set beside the car-following spacing at that speed. NaN for an empty bin."""
    v, k = f.speed_mps, f.density_vpm
    ok = np.isfinite(v) & np.isfinite(k)
    out = []
    for lo, hi in bins:
        sel = ok & (v > lo) & (v <= hi)
        out.append(float(1000.0 * np.median(k[sel])) if sel.any() else float("nan"))
    return tuple(out)


def response_delay(inp: np.ndarray, out: np.ndarray, cell_s: float, max_lag_s: float = 60.0,
                   detrend_s: float = DETREND_S) -> float:
    """The lag, s, at which ``out`` follows ``inp`` best: the peak of the Pearson correlation of
    ``inp[t]`` with ``out[t + lag]`` over lags of 0-``max_lag_s``, both series detrended as
    :func:`gen.traffic.waves.wave_measure` detrends them, refined by a parabola; NaN where no lag
    correlates. A series that leads instead (a negative lag) shows as 0."""
    window = int(round(detrend_s / cell_s))
    n = min(len(inp), len(out))
    c = lagged_corr(detrend(np.asarray(inp[:n], np.float64), window), detrend(np.asarray(out[:n], np.float64), window),
                    int(round(max_lag_s / cell_s)))
    if not np.isfinite(c).any():
        return float("nan")
    k, shift = peak_lag(c)
    return float((k + shift) * cell_s)
