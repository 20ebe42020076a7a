"""Observation noise: NGSIM's video-tracking noise, measured on the real positions and added to
simulated ones (``gen-scenes --observation-noise ngsim``), so that a predictor can train on
simulated positions observed as the real ones are.

The noise is what a position carries about its smoothed track: the residual of ``local_x`` and
``local_y`` about their symmetric 1 s moving average (:func:`gen.ngsim.smooth.smooth_positions`),
per axis (:func:`residual_figures`: its spread and its correlation 1 and 2 frames apart, 10 Hz).
The model (:class:`ObservationNoise`) is white noise averaged over a few frames per vehicle and
axis; :func:`fit_noise` picks its spread and width so that a clean table plus the
noise has the real table's residual figures (the simulated tracks are not free of residual
either: a track that bends leaves some about its moving average). :data:`NGSIM_NOISE` is that
fit of the US-101 metric subset against a simulated run of the installed US-101 7:50-8:05
preset (``python -m gen.ngsim.noise REAL.csv.gz SIM/trajectories.parquet`` prints it).

Only the positions change; speed, acceleration, lane and headways stay as simulated (the scenes
are made of positions alone).
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gen.ngsim.smooth import smooth_positions, track_ends, track_starts
from gen.table import FRAME_DT_S, conform

AXES = ("local_x_m", "local_y_m")
"""The axes the noise is measured and added on: lateral, longitudinal."""

RESIDUAL_WINDOW_S = 1.0
"""The smoothing window the residual is taken about, s."""


@dataclass(frozen=True)
class ObservationNoise:
    """Band-limited noise per vehicle and axis: white noise at 10 Hz averaged over a symmetric
    window of ``width`` frames (narrowing at a track's ends) and scaled to the spread ``sd``, so
    its correlation falls linearly to 0 ``width`` frames apart: tracking noise wobbles over a few
    tenths of a second, not from frame to frame."""

    sd_x_m: float
    """Spread of the lateral (``local_x``) noise, m."""
    sd_y_m: float
    """Spread of the longitudinal (``local_y``) noise, m."""
    width_x: int
    """Frames the lateral noise's white draws are averaged over (odd; 1: white)."""
    width_y: int
    """Frames the longitudinal noise's white draws are averaged over (odd)."""

    def record(self) -> dict:
        """As ``meta.json`` records it."""
        return {"model": "averaged white noise, 10 Hz", **{k: (round(v, 6) if isinstance(v, float) else v)
                                                         for k, v in asdict(self).items()}}


NGSIM_NOISE = ObservationNoise(sd_x_m=0.0044, sd_y_m=0.1201, width_x=7, width_y=7)
"""The NGSIM US-101 subset's tracking noise: the fit of its lanes 1-5 in the behaviour targets'
rows (each period's first half less 8 s) against seed 11 of the installed US-101 7:50-8:05 preset
(module doc; ``docs/behaviour.md``, "Observation noise", gives the figures; tests/test_noise.py
checks the real residual it was fitted to)."""

NGSIM_NOISE_ROWS = ("the US-101 metric subset's lanes 1-5 in the first 50% of each period's time less 8 s "
                    "(the behaviour targets' rows: no row of a study's real test block)")
"""The real rows :data:`NGSIM_NOISE` was fitted to."""

NOISE_MODELS = {"ngsim": NGSIM_NOISE}
"""The models ``--observation-noise`` names."""


def residual_figures(table: pd.DataFrame, window_s: float = RESIDUAL_WINDOW_S) -> dict[str, dict[str, float]]:
    """Per axis, the residual of the positions about their moving average over ``window_s``: its
    spread (``sd``, m) and its correlation 1 and 2 frames apart within a vehicle (``r1``, ``r2``),
    over the rows whose whole window lies inside their track."""
    table = conform(table)
    smooth, _ = smooth_positions(table, window_s)
    first, last = track_ends(*track_starts(table))
    half = int(round(window_s / FRAME_DT_S)) // 2
    i = np.arange(len(table))
    inner = (i - first >= half) & (last - i >= half)
    out = {}
    for col in AXES:
        r = table[col].to_numpy(np.float64) - smooth[col].to_numpy(np.float64)
        fig = {"sd": float(r[inner].std())}
        for lag in (1, 2):
            ok = inner[lag:] & inner[:-lag] & (i[lag:] - first[lag:] >= lag)
            a, b = r[lag:][ok], r[:-lag][ok]
            fig[f"r{lag}"] = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else float("nan")
        out[col] = fig
    return out


def band_noise(start: np.ndarray, size: np.ndarray, sd: float, width: int, z: np.ndarray) -> np.ndarray:
    """:class:`ObservationNoise` of one axis for tracks laid end to end (``start``, ``size``),
    from ``z`` (standard normal draws, one per row): each row the mean of the draws of its track
    within ``width // 2`` rows either side, times ``sd`` and the square root of their number."""
    n = len(z)
    half = int(width) // 2
    i = np.arange(n)
    first, last = track_ends(start, size)
    lo, hi = np.maximum(i - half, first), np.minimum(i + half, last)
    cs = np.r_[0.0, np.cumsum(z)]
    k = hi - lo + 1
    return sd * (cs[hi + 1] - cs[lo]) / np.sqrt(k)


def add_noise(table: pd.DataFrame, noise: ObservationNoise, seed: int) -> pd.DataFrame:
    """A copy of ``table`` (conformed) with ``noise`` added to its positions, drawn from a
    generator seeded by ``seed`` in the table's row order: the same table and seed give the same
    values. The caller's table is not changed."""
    out = conform(table).copy()
    start, size = track_starts(out)
    rng = np.random.default_rng([seed, 0x6E6F6973])  # "nois": apart from the simulation's own draws
    for col, sd, width in (("local_x_m", noise.sd_x_m, noise.width_x), ("local_y_m", noise.sd_y_m, noise.width_y)):
        z = rng.standard_normal(len(out))
        out[col] = (out[col].to_numpy(np.float64) + band_noise(start, size, sd, width, z)).astype("float32")
    return out


def fit_noise(real: pd.DataFrame, clean: pd.DataFrame, seed: int = 0,
              widths: tuple[int, ...] = tuple(range(1, 16, 2))) -> ObservationNoise:
    """The :class:`ObservationNoise` whose addition to ``clean`` gives ``real``'s residual figures
    (:func:`residual_figures`), per axis: for each width of ``widths`` the spread that matches the
    residual's spread (residual variances add, the noise being independent of the motion: the
    clean table's plus the noise's, the latter measured with unit noise of that width on the clean
    table's tracks held still), then the width whose 1- and 2-frame residual correlations are
    nearest the real's."""
    want = residual_figures(real)
    base = residual_figures(clean)
    still = conform(clean).copy()
    still[list(AXES)] = 0.0  # the clean table's tracks without their motion: the noise's residual alone
    best: dict[str, tuple[float, float, int]] = {}
    for w in widths:
        unit = residual_figures(add_noise(still, ObservationNoise(1.0, 1.0, w, w), seed))
        sds = {}
        for col in AXES:
            gain = unit[col]["sd"] ** 2  # the residual variance unit noise adds
            sds[col] = float(np.sqrt(max(want[col]["sd"] ** 2 - base[col]["sd"] ** 2, 0.0) / gain)) if gain > 0 else 0.0
        got = residual_figures(add_noise(clean, ObservationNoise(sds["local_x_m"], sds["local_y_m"], w, w), seed))
        for col in AXES:
            err = (got[col]["r1"] - want[col]["r1"]) ** 2 + (got[col]["r2"] - want[col]["r2"]) ** 2
            if col not in best or err < best[col][0]:
                best[col] = (err, sds[col], w)
    return ObservationNoise(sd_x_m=round(best["local_x_m"][1], 4), sd_y_m=round(best["local_y_m"][1], 4),
                            width_x=best["local_x_m"][2], width_y=best["local_y_m"][2])


def main(argv: list[str] | None = None) -> int:
    """``python -m gen.ngsim.noise REAL SIM``: the fit of a real metric subset file (its lanes 1-5,
    the rows the behaviour targets measure: each period's first half less 8 s, none a study tests
    on) against a simulated trajectories parquet, the residual figures of both, and the fit held
    to widths of 3, 5 and 9 frames."""
    from gen.calibration.objective import US101_MEASURED_SHARE, measured_real_rows
    from gen.ngsim.read import read_metric_subset

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m gen.ngsim.noise REAL_SUBSET.csv.gz SIM/trajectories.parquet", file=sys.stderr)
        return 2
    meta = Path(argv[1]).with_name("meta.json")
    if meta.is_file() and json.loads(meta.read_text()).get("observation_noise"):
        print(f"{argv[1]}: a run with observation noise added (its meta.json says so); give a run without", file=sys.stderr)
        return 2
    real, _ = read_metric_subset(argv[0], "us101")
    real = measured_real_rows(real[real["lane_id"].between(1, 5).to_numpy()], US101_MEASURED_SHARE)
    sim = pd.read_parquet(argv[1])
    sim = sim[sim["lane_id"].between(1, 5).to_numpy()]
    fit = fit_noise(real, sim)
    print(f"real residual: {residual_figures(real)}")
    print(f"simulated residual: {residual_figures(sim)}")
    print(f"simulated + fit: {residual_figures(add_noise(sim, fit, 0))}")
    print(f"fit: {fit}")
    for w in (3, 5, 9):  # the spread each other width would need for the same residual
        print(f"fit at width {w}: {fit_noise(real, sim, widths=(w,))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
