"""Per-window errors of a cell, and paired differences between two models with bootstrap intervals.

A cell saves the squared error of every test window (ego, future frame) with its vehicle, so any
RMSE of the tables can be recomputed and resampled. :func:`paired_difference` compares two models
on the same test windows and seeds (for instance GCN-Transformer (DA) against GCN-Transformer):
the point estimate is the mean over seeds of ``RMSE_a - RMSE_b``. Its 95 % interval adds two
parts of its uncertainty: the test set's (a clustered bootstrap, the same draw for both models and
every seed) and the training seeds' (Student's t over the per-seed differences, K - 1 degrees of
freedom: with three seeds its factor is 4.30, which a bootstrap of three seeds would understate).
The half-width is the root of the sum of both half-widths squared.

The bootstrap resamples what is independent (:data:`CLUSTERS`, :func:`cluster_rule`): for a
simulated test set, its SUMO runs and then, within each drawn run, its vehicles (vehicles of one
run share its waves, so run-to-run variability belongs in the interval; with one test run the
run stage resamples nothing and the interval is the vehicles' alone); for a real one, contiguous
time blocks of :data:`BLOCK_S` (all windows whose current frame falls in a block together:
vehicles in one wave are not independent).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gen.output import write_npz

from model.metrics import HORIZONS_S, horizon_frames

ROWS = [f"{h}s" for h in HORIZONS_S] + ["average"]

T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
"""Student's t, 97.5th percentile, 1 to 30 degrees of freedom (1.96 beyond)."""


def t975(df: int) -> float:
    return T975[df - 1] if df <= len(T975) else 1.96


CLUSTERS = ("vehicle", "run", "time")
"""Bootstrap schemes: ``vehicle`` (vehicles, all their windows together), ``run`` (runs, then
vehicles within each drawn run), ``time`` (contiguous time blocks of :data:`BLOCK_S` per run)."""

BLOCK_S = 60.0
"""Length of the time blocks of the ``time`` scheme, s."""

FRAME_HZ = 10.0
"""Rate of :attr:`WindowErrors.frame` (the trajectory table's frames), Hz."""


def cluster_rule(vehicle: np.ndarray) -> str:
    """The scheme for a test set with these vehicle keys (source/location/period/seed/id): ``time``
    for real (NGSIM) windows, ``run`` for simulated ones."""
    return "time" if len(vehicle) and all(str(v).startswith("ngsim") for v in vehicle[:1]) else "run"


def _run_of(keys: np.ndarray) -> np.ndarray:
    """The run part (source/location/period/seed) of vehicle or block keys."""
    return np.array([k.rsplit("/", 1)[0] for k in keys.astype(str)])


def units_of(err: "WindowErrors", cluster: str) -> np.ndarray:
    """(S,) the resampling unit of each window: its vehicle key, or its run and time block."""
    if cluster == "time":
        block = (np.asarray(err.frame) // int(round(BLOCK_S * FRAME_HZ))).astype(np.int64)
        return np.array([f"{r}/{b}" for r, b in zip(_run_of(err.vehicle), block)])
    return err.vehicle.astype(str)


def unit_weights(order: np.ndarray, cluster: str, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, U) how often each unit of ``order`` (sorted unit keys) is drawn per replicate:
    ``vehicle`` and ``time`` draw U units with replacement; ``run`` draws the runs with
    replacement and, for each drawn run, as many of its vehicles as it holds, with replacement."""
    U = len(order)
    if U == 0:
        return np.zeros((n_boot, 0))
    if cluster != "run":
        return rng.multinomial(U, np.full(U, 1.0 / U), size=n_boot).astype(np.float64)
    runs = _run_of(order)
    names, idx = np.unique(runs, return_inverse=True)
    members = [np.flatnonzero(idx == r) for r in range(len(names))]
    w = np.zeros((n_boot, U))
    picks = rng.multinomial(len(names), np.full(len(names), 1.0 / len(names)), size=n_boot)  # (B, R)
    for b in range(n_boot):
        for r, times in enumerate(picks[b]):
            if times:
                m = members[r]
                w[b, m] += rng.multinomial(times * len(m), np.full(len(m), 1.0 / len(m)))
    return w


@dataclass
class WindowErrors:
    """Squared errors of one model on one test set, one row per test window (ego)."""

    sq_m2: np.ndarray
    """(S, F) float64 squared Euclidean error, m^2 (0 where not scored)."""
    scored: np.ndarray
    """(S, F) bool: the position counts."""
    vehicle: np.ndarray
    """(S,) str: the ego vehicle's key (source/location/period/seed/id)."""
    frame: np.ndarray
    """(S,) int: the window's current 10 Hz frame."""
    dt_s: float = 0.2
    """Time step of the future frames, s."""

    def save(self, path: Path) -> None:
        """Write to ``path`` (.npz) atomically, fixed timestamps (same errors, same bytes)."""
        write_npz(path, {"sq_m2": self.sq_m2, "scored": self.scored, "vehicle": self.vehicle.astype(str),
                         "frame": self.frame.astype(np.int64), "dt_s": np.array(self.dt_s)})

    @staticmethod
    def load(path: Path) -> "WindowErrors":
        from gen.inputs import load_npz

        z = load_npz(path, "a cell's window errors", ("sq_m2", "scored", "vehicle", "frame", "dt_s"))
        return WindowErrors(z["sq_m2"], z["scored"], z["vehicle"], z["frame"], float(z["dt_s"]))

    def per_vehicle(self, order: np.ndarray, units: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(sums (V, F) m^2, counts (V, F)) per vehicle of ``order`` (sorted unique keys), or per
        unit of ``order`` where each window's unit is given (``units`` (S,): :func:`units_of`)."""
        keys = self.vehicle if units is None else units
        vi = np.searchsorted(order, keys)
        if not np.array_equal(order[np.minimum(vi, len(order) - 1)], keys):
            raise ValueError("window errors hold a vehicle outside the given order")
        V, F = len(order), self.sq_m2.shape[1]
        sums, counts = np.zeros((V, F)), np.zeros((V, F))
        np.add.at(sums, vi, np.where(self.scored, self.sq_m2, 0.0))
        np.add.at(counts, vi, self.scored.astype(np.float64))
        return sums, counts


@dataclass
class ErrorSums:
    """A test set's squared errors summed per (vehicle, time block) at the six horizon frames: all
    that the tables and every bootstrap scheme need (a vehicle is a set of rows, a time block too),
    in float32 (sums) and uint32 (counts). The results store keeps this form (a few hundred kB per
    cell and test set instead of every window's errors), and the tables render from it always, so a
    page rendered on the machine that trained and one rendered from the store are the same bytes.
    It stands where :class:`WindowErrors` does in :func:`paired_difference`."""

    sums_m2: np.ndarray
    """(R, F) float32 summed squared error, m^2, nonzero only at the horizon frames."""
    counts: np.ndarray
    """(R, F) uint32 scored positions summed."""
    vehicle: np.ndarray
    """(R,) str the rows' vehicle keys."""
    frame: np.ndarray
    """(R,) int the first frame of the row's time block (:data:`BLOCK_S` at :data:`FRAME_HZ`)."""
    n_windows: int
    """Windows summed."""
    dt_s: float = 0.2

    @staticmethod
    def of(err: WindowErrors) -> "ErrorSums":
        """The sums of ``err`` per (vehicle, block), rows in key order."""
        F = err.sq_m2.shape[1]
        keep = np.zeros(F, bool)
        keep[list(horizon_frames(err.dt_s, F).values())] = True
        block = (np.asarray(err.frame, np.int64) // int(round(BLOCK_S * FRAME_HZ))) * int(round(BLOCK_S * FRAME_HZ))
        keys = np.array([f"{v}|{b}" for v, b in zip(err.vehicle.astype(str), block)])
        order, inv = np.unique(keys, return_inverse=True)
        sums, counts = np.zeros((len(order), F)), np.zeros((len(order), F), np.int64)
        np.add.at(sums, inv, np.where(err.scored & keep, err.sq_m2, 0.0))
        np.add.at(counts, inv, (err.scored & keep).astype(np.int64))
        veh = np.array([k.rsplit("|", 1)[0] for k in order])
        frm = np.array([int(k.rsplit("|", 1)[1]) for k in order], np.int64)
        return ErrorSums(sums.astype(np.float32), counts.astype(np.uint32), veh, frm, int(len(err.vehicle)), err.dt_s)

    def save(self, path: Path) -> None:
        """Write to ``path`` (.npz) atomically, fixed timestamps (same sums, same bytes)."""
        write_npz(path, {"sums_m2": self.sums_m2, "counts": self.counts, "vehicle": self.vehicle.astype(str),
                         "frame": self.frame.astype(np.int64), "n_windows": np.array(self.n_windows),
                         "dt_s": np.array(self.dt_s)})

    @staticmethod
    def load(path: Path) -> "ErrorSums":
        with np.load(path, allow_pickle=False) as z:
            return ErrorSums(z["sums_m2"], z["counts"], z["vehicle"], z["frame"], int(z["n_windows"]), float(z["dt_s"]))

    def per_vehicle(self, order: np.ndarray, units: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`WindowErrors.per_vehicle`, over the rows."""
        keys = self.vehicle if units is None else units
        vi = np.searchsorted(order, keys)
        if not np.array_equal(order[np.minimum(vi, len(order) - 1)], keys):
            raise ValueError("error sums hold a vehicle outside the given order")
        sums, counts = np.zeros((len(order), self.sums_m2.shape[1])), np.zeros((len(order), self.sums_m2.shape[1]))
        np.add.at(sums, vi, self.sums_m2.astype(np.float64))
        np.add.at(counts, vi, self.counts.astype(np.float64))
        return sums, counts


def _rmse_rows(sums: np.ndarray, counts: np.ndarray, w: np.ndarray, dt_s: float) -> np.ndarray:
    """(B, 7) RMSE at the six horizons and their mean for vehicle weights ``w`` (B, V)."""
    hz = horizon_frames(dt_s, sums.shape[1])
    ks = [hz[h] for h in HORIZONS_S if h in hz]
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.sqrt((w @ sums[:, ks]) / (w @ counts[:, ks]))  # (B, 6) m
    return np.concatenate([r, r.mean(axis=1, keepdims=True)], axis=1)


@dataclass
class PairedDifference:
    """RMSE of model a minus model b on the same test windows; negative: a is better."""

    mean: dict[str, float]
    """Row (``0s`` .. ``5s``, ``average``) -> mean over seeds of the paired difference, m."""
    low: dict[str, float]
    """Row -> lower end of the 95 % interval (vehicles and seeds, module docstring), m."""
    high: dict[str, float]
    """Row -> upper end of the 95 % interval, m."""
    seeds: int
    vehicles: int
    windows: int
    n_boot: int
    per_seed_average: list[float]
    """The paired difference of the Average at each seed, m."""
    cluster: str = "vehicle"
    """The bootstrap's scheme (:data:`CLUSTERS`)."""
    runs: int = 1
    """Independent runs (simulated) or recordings (real) in the test set."""
    units: int = 0
    """Resampled units: vehicles (``vehicle``, ``run``) or time blocks (``time``)."""

    def verdict(self, row: str = "average") -> str:
        """What the difference says on ``row``: a lower or higher error with 0 outside the 95 %
        interval; on the Average, a sign shared by every seed with 0 inside it (consistent, not
        established); or no difference the interval can tell."""
        lo, hi = self.low[row], self.high[row]
        if hi < 0 or lo > 0:
            return f"{'lower' if hi < 0 else 'higher'}: 0 lies outside the 95 % interval"
        seeds = self.per_seed_average if row == "average" else []
        if len(seeds) > 1 and (all(v > 0 for v in seeds) or all(v < 0 for v in seeds)):
            return (f"{'lower' if seeds[0] < 0 else 'higher'} at each of {len(seeds)} seeds, but 0 lies inside the "
                    "interval: consistent, not established")
        return "0 lies inside the interval: no difference it can tell"


def paired_difference(a: list[WindowErrors], b: list[WindowErrors], n_boot: int = 2000, seed: int = 0,
                      cluster: str | None = None) -> PairedDifference:
    """Paired difference ``a - b``; ``a[k]`` and ``b[k]`` are the two models at seed k on the same
    test windows. The interval (module docstring): the clustered bootstrap's 2.5-97.5th
    percentiles of the mean over seeds (``cluster``, default :func:`cluster_rule` of the test
    set; one draw shared by both models and all seeds), widened by the seeds' t interval."""
    if len(a) != len(b) or not a:
        raise ValueError("paired difference needs the same number (>= 1) of seeds for both models")
    for x, y in zip(a, b):
        if not (np.array_equal(x.vehicle, y.vehicle) and np.array_equal(x.frame, y.frame)):
            raise ValueError("paired difference needs both models scored on the same test windows")
    cluster = cluster or cluster_rule(a[0].vehicle)
    if cluster not in CLUSTERS:
        raise ValueError(f"unknown bootstrap scheme {cluster!r}; choose one of {', '.join(CLUSTERS)}")
    units = units_of(a[0], cluster)
    order = np.unique(units)
    rng = np.random.default_rng([seed, 2718])
    V, K = len(order), len(a)
    w_all = np.ones((1, V))
    w = unit_weights(order, cluster, n_boot, rng)
    point, boot = [], []
    for x, y in zip(a, b):
        sa, ca = x.per_vehicle(order, units)
        sb, cb = y.per_vehicle(order, units)
        point.append(_rmse_rows(sa, ca, w_all, x.dt_s)[0] - _rmse_rows(sb, cb, w_all, y.dt_s)[0])
        boot.append(_rmse_rows(sa, ca, w, x.dt_s) - _rmse_rows(sb, cb, w, y.dt_s))  # (B, 7)
    reps = np.stack(boot).mean(axis=0)  # (B, 7): vehicles resampled, every seed kept
    mean = np.mean(point, axis=0)
    lo_v, hi_v = np.nanpercentile(reps, 2.5, axis=0), np.nanpercentile(reps, 97.5, axis=0)
    seed_half = t975(K - 1) * np.std(point, axis=0, ddof=1) / np.sqrt(K) if K > 1 else np.zeros_like(mean)
    lo = mean - np.hypot(mean - lo_v, seed_half)
    hi = mean + np.hypot(hi_v - mean, seed_half)
    return PairedDifference({r: float(v) for r, v in zip(ROWS, mean)}, {r: float(v) for r, v in zip(ROWS, lo)},
                            {r: float(v) for r, v in zip(ROWS, hi)}, K, int(len(np.unique(a[0].vehicle))),
                            int(getattr(a[0], "n_windows", len(a[0].vehicle))), n_boot, [float(p[-1]) for p in point], cluster,
                            int(len(np.unique(_run_of(a[0].vehicle)))), V)


def paired_by_seed(a: dict, b: dict) -> PairedDifference | None:
    """:func:`paired_difference` of ``a - b`` over the seeds both hold (seed -> :class:`WindowErrors`);
    None where they share none."""
    seeds = sorted(set(a) & set(b))
    return paired_difference([a[k] for k in seeds], [b[k] for k in seeds]) if seeds else None
