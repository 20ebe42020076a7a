"""The spacing-speed relation of car following: spacing and time headway per speed bin.

Car following in congestion is summarised by how far behind its leader a follower drives at each
speed. Per speed bin (:data:`SPEED_BINS_MPS`, m/s, each ``lo < v <= hi``) a :class:`SpacingCurve`
holds the 10th, 50th and 90th percentile of the spacing (front of the leader minus front of the
follower, m: NGSIM's space headway) and the median time headway (spacing / speed, s).

Both sides are measured on the same kind of rows:

- real: the I-80 4:00-4:15 car-following pairs (``i80_0400-0415_carfollowing_pairs.parquet``,
  lanes 1-3), in which each follower keeps one leader for at least 30 s with a time headway
  below 5 s all along (:func:`pairs_curve`);
- simulated: the rows of a canonical trajectory table selected the same way (:func:`following_rows`:
  lanes 1-3, the same leader in the same lane on consecutive frames for at least 30 s, time
  headway below 5 s), then binned alike (:func:`table_curve`).

The calibration term on the curve is :func:`gen.calibration.objective.spacing_error`.

A bin's median moves with where inside the bin the followers drive as well as with how far they
keep at a speed. Each curve also holds the median spacing of fine bins (:data:`FINE_BINS_MPS`,
0.5 m/s wide), and :func:`matched_spacing` reads a simulated curve at the real speeds: per bin,
the fine medians weighted by the real samples each fine bin holds, over the fine bins both
curves fill, with the share of the bin's real samples those cover. It is a diagnosis beside
the bin medians (which stay the calibration's figure): it tells a spacing miss from a speed
miss inside a bin, and it says nothing of the fine bins the simulated followers never fill.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from gen.table import FRAME_DT_S

SPEED_BINS_MPS: tuple[tuple[float, float], ...] = ((2.0, 5.0), (5.0, 8.0), (8.0, 12.0), (12.0, 20.0))
"""Speed bins, m/s: a sample at speed v falls in the bin with ``lo < v <= hi``."""

FOLLOWING_LANES = (1, 2, 3)
"""Lanes of the real pairs (I-80 lanes 1-3)."""

MAX_HEADWAY_S = 5.0
"""A follower counts as car following while its time headway is below this (the real pairs' cut)."""

MIN_PAIR_S = 30.0
"""Shortest stretch behind one leader that counts (the real pairs' shortest is 30.2 s)."""

FINE_STEP_MPS = 0.5
"""Width of the fine speed bins, m/s."""

FINE_BINS_MPS: tuple[tuple[float, float], ...] = tuple((2.0 + FINE_STEP_MPS * i, 2.0 + FINE_STEP_MPS * (i + 1))
                                                       for i in range(36))
"""Fine speed bins from 2 to 20 m/s (``lo < v <= hi``), for :func:`matched_spacing`."""

MATCHED_MIN_SAMPLES = 200
"""A fine bin counts in :func:`matched_spacing` only where both curves hold at least this many
samples (10 Hz rows: 20 vehicle-seconds)."""


@dataclass(frozen=True)
class SpacingCurve:
    """Spacing and time headway per speed bin (one entry per bin of ``bins``; NaN where a bin is empty)."""

    bins: tuple[tuple[float, float], ...]
    """Speed bins, m/s (``lo < v <= hi``)."""
    n: tuple[int, ...]
    """Samples (10 Hz rows) per bin."""
    speed_p50_mps: tuple[float, ...]
    """Median speed of the bin's samples, m/s."""
    spacing_p10_m: tuple[float, ...]
    """10th percentile of the spacing, m (front to front)."""
    spacing_p50_m: tuple[float, ...]
    """Median spacing, m."""
    spacing_p90_m: tuple[float, ...]
    """90th percentile of the spacing, m."""
    headway_p50_s: tuple[float, ...]
    """Median time headway, s."""
    fine_n: tuple[int, ...] = ()
    """Samples per fine bin (:data:`FINE_BINS_MPS`); empty in curves recorded without them."""
    fine_spacing_p50_m: tuple[float, ...] = ()
    """Median spacing per fine bin, m (NaN where the fine bin is empty)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SpacingCurve":
        return cls(bins=tuple(tuple(b) for b in d["bins"]), **{k: tuple(d[k]) for k in d if k != "bins"})


def spacing_curve(speed_mps, spacing_m, headway_s, bins=SPEED_BINS_MPS) -> SpacingCurve:
    """:class:`SpacingCurve` of car-following samples (three aligned 1-D arrays, 10 Hz rows)."""
    v = np.asarray(speed_mps, np.float64)
    s = np.asarray(spacing_m, np.float64)
    h = np.asarray(headway_s, np.float64)
    ok = np.isfinite(v) & np.isfinite(s) & np.isfinite(h)
    v, s, h = v[ok], s[ok], h[ok]
    cols: dict[str, list] = {k: [] for k in ("n", "speed_p50_mps", "spacing_p10_m", "spacing_p50_m", "spacing_p90_m",
                                             "headway_p50_s")}
    for lo, hi in bins:
        m = (v > lo) & (v <= hi)
        cols["n"].append(int(m.sum()))
        if not m.any():
            for k in list(cols)[1:]:
                cols[k].append(float("nan"))
            continue
        p10, p50, p90 = np.percentile(s[m], [10, 50, 90])
        cols["speed_p50_mps"].append(float(np.median(v[m])))
        cols["spacing_p10_m"].append(float(p10))
        cols["spacing_p50_m"].append(float(p50))
        cols["spacing_p90_m"].append(float(p90))
        cols["headway_p50_s"].append(float(np.median(h[m])))
    # fine bins in one pass: each sample's bin (edges[i] < v <= edges[i + 1]), samples grouped by it
    edges = np.array([FINE_BINS_MPS[0][0]] + [hi for _, hi in FINE_BINS_MPS])
    fine = np.searchsorted(edges, v, side="left") - 1
    inside = (fine >= 0) & (fine < len(FINE_BINS_MPS))
    fine, fs = fine[inside], s[inside]
    order = np.argsort(fine, kind="stable")
    fine_n = np.bincount(fine, minlength=len(FINE_BINS_MPS))
    groups = np.split(fs[order], np.cumsum(fine_n)[:-1])
    fine_p50 = tuple(float(np.median(g)) if len(g) else float("nan") for g in groups)
    return SpacingCurve(bins=tuple(tuple(map(float, b)) for b in bins), **{k: tuple(x) for k, x in cols.items()},
                        fine_n=tuple(int(n) for n in fine_n), fine_spacing_p50_m=fine_p50)


def matched_spacing(sim: SpacingCurve, real: SpacingCurve,
                    min_samples: int = MATCHED_MIN_SAMPLES) -> tuple[tuple[float, float, float], ...]:
    """Per bin of ``real``, ``(sim_m, real_m, share)``: the two curves' fine-bin median spacings
    (:data:`FINE_BINS_MPS` inside the bin) averaged with the real curve's sample counts as
    weights, over the fine bins where both hold at least ``min_samples``, and the share of the
    bin's real samples those fine bins hold. ``sim_m`` is the simulated spacing-speed relation
    read at the real followers' speeds (a weighted mean of medians, so ``real_m`` differs from
    the real bin median by up to ~2 %); NaNs, share 0, where no fine bin qualifies or a curve
    has no fine bins of :data:`FINE_BINS_MPS` (a curve recorded without them)."""
    if min_samples < 1:
        raise ValueError(f"min_samples must be at least 1, not {min_samples}")
    if len(sim.fine_n) != len(FINE_BINS_MPS) or len(real.fine_n) != len(FINE_BINS_MPS):
        return tuple((float("nan"), float("nan"), 0.0) for _ in real.bins)
    out = []
    for lo, hi in real.bins:
        inside = [i for i, (a, b) in enumerate(FINE_BINS_MPS) if a >= lo - 1e-9 and b <= hi + 1e-9]
        use = [i for i in inside if sim.fine_n[i] >= min_samples and real.fine_n[i] >= min_samples]
        w = np.array([real.fine_n[i] for i in use], np.float64)
        total = sum(real.fine_n[i] for i in inside)
        if not use or w.sum() == 0:
            out.append((float("nan"), float("nan"), 0.0))
            continue
        sm = float(np.dot(w, [sim.fine_spacing_p50_m[i] for i in use]) / w.sum())
        rm = float(np.dot(w, [real.fine_spacing_p50_m[i] for i in use]) / w.sum())
        out.append((sm, rm, float(w.sum() / total)))
    return tuple(out)


def pairs_curve(pairs: pd.DataFrame, bins=SPEED_BINS_MPS) -> SpacingCurve:
    """The curve of the real car-following pairs file (columns ``v_vel`` m/s, ``space_headway`` m,
    ``time_headway`` s; already selected as car following by its publisher)."""
    return spacing_curve(pairs["v_vel"].to_numpy(), pairs["space_headway"].to_numpy(), pairs["time_headway"].to_numpy(),
                         bins)


def following_rows(table: pd.DataFrame, lanes=FOLLOWING_LANES, max_headway_s: float = MAX_HEADWAY_S,
                   min_pair_s: float = MIN_PAIR_S) -> pd.DataFrame:
    """The rows of a canonical table that are car following as the real pairs are: the follower
    in ``lanes``, behind the same leader in the same lane on consecutive frames for at least
    ``min_pair_s``, its time headway below ``max_headway_s`` on every row of the stretch.
    Leaders are the table's ``preceding_id`` (:func:`gen.table.derive_leaders` for a SUMO run)."""
    cols = ["vehicle_id", "frame", "lane_id", "preceding_id", "speed_mps", "space_headway_m", "time_headway_s"]
    t = table[cols]
    th = t["time_headway_s"].to_numpy(np.float64)
    keep = (t["lane_id"].isin(lanes).to_numpy() & (t["preceding_id"].to_numpy() > 0) & np.isfinite(th)
            & (th < max_headway_s))
    t = t[keep].sort_values(["vehicle_id", "frame"], kind="stable")
    if len(t) == 0:
        return t
    vid, frame = t["vehicle_id"].to_numpy(), t["frame"].to_numpy()
    lead, lane = t["preceding_id"].to_numpy(), t["lane_id"].to_numpy()
    new = np.ones(len(t), bool)  # a stretch starts where vehicle, leader or lane change or a frame is missing
    new[1:] = (vid[1:] != vid[:-1]) | (lead[1:] != lead[:-1]) | (lane[1:] != lane[:-1]) | (frame[1:] != frame[:-1] + 1)
    stretch = np.cumsum(new) - 1
    rows = np.bincount(stretch)
    return t[rows[stretch] * FRAME_DT_S >= min_pair_s]


def table_curve(table: pd.DataFrame, bins=SPEED_BINS_MPS, **select) -> SpacingCurve:
    """The curve of a trajectory table's car-following rows (:func:`following_rows`; ``select``
    passes its cuts)."""
    r = following_rows(table, **select)
    return spacing_curve(r["speed_mps"].to_numpy(), r["space_headway_m"].to_numpy(), r["time_headway_s"].to_numpy(),
                         bins)


def matched_cell(sim_m: float, real_m: float, share: float) -> str:
    """``sim / real (+x %)`` of a :func:`matched_spacing` bin, with ``, y % of the real samples``
    where it covers less than 95 % of them; ``-`` where it covers none."""
    if not (np.isfinite(sim_m) and np.isfinite(real_m)):
        return "-"
    cover = f", {100 * share:.0f} % of the real samples" if share < 0.95 else ""
    return f"{sim_m:.1f} / {real_m:.1f} ({100 * (sim_m - real_m) / real_m:+.0f} %{cover})"


def curve_rows(sim: SpacingCurve, real: SpacingCurve) -> list[str]:
    """Markdown table of a simulated against a real curve, one row per speed bin; the last column
    is the spacing read at the real speeds (:func:`matched_spacing`) with the share of the bin's
    real samples it covers where that is below 95 %."""
    rows = ["| speed bin (m/s) | samples SUMO / real | median speed (m/s) SUMO / real | spacing p10 (m) SUMO / real "
            "| spacing p50 (m) SUMO / real | spacing p90 (m) SUMO / real | time headway p50 (s) SUMO / real "
            "| spacing at the real speeds (m) SUMO / real |", "|---|---|---|---|---|---|---|---|"]
    show = lambda x, fmt="{:.1f}": fmt.format(x) if np.isfinite(x) else "-"  # noqa: E731

    def rel(a, b):
        return f" ({100 * (a - b) / b:+.0f} %)" if np.isfinite(a) and np.isfinite(b) and b else ""

    for i, ((lo, hi), (ms, mr, share)) in enumerate(zip(real.bins, matched_spacing(sim, real))):
        def pair(k, fmt="{:.1f}", change=True):  # "-" for a bin without samples
            a, b = getattr(sim, k)[i], getattr(real, k)[i]
            return f"{show(a, fmt)} / {show(b, fmt)}{rel(a, b) if change else ''}"

        rows.append(f"| {lo:g}-{hi:g} | {sim.n[i]} / {real.n[i]} | {pair('speed_p50_mps', '{:.2f}', False)} | "
                    f"{pair('spacing_p10_m')} | {pair('spacing_p50_m')} | {pair('spacing_p90_m')} | "
                    f"{pair('headway_p50_s', '{:.2f}')} | {matched_cell(ms, mr, share)} |")
    return rows
