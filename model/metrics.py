"""Metrics on predictions in metres, as small update/compute objects; the tables never re-implement
them.

Which positions count: each scene's ego (every vehicle with a complete window is the ego of its
own scene, so each (vehicle, window) counts once), at every future frame where it is observed.
Errors are Euclidean distances in metres between the predicted and true (local_x, local_y).

- ``rmse_at(k)``: sqrt(mean over counted agents of the squared error at future frame k) -- the
  CS-LSTM definition (per horizon over all predicted vehicle positions). Horizons h = 1..5 s are
  future frame h/dt (frame 5h at 5 Hz); the paper's horizon "0" is taken as the first predicted
  frame (0.2 s).
- ``average``: the mean of the six horizon RMSEs (0..5 s), which is how the paper's "Average" row
  follows from its six rows.
- ADE: mean error over all counted (agent, frame); FDE: mean error at the last future frame.

:meth:`TrajectoryMetrics.result` gives them as a :class:`MetricsResult`; its ``to_dict`` is the form
written into result files.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

HORIZONS_S = (0, 1, 2, 3, 4, 5)


def horizon_frames(dt_s: float, future: int) -> dict[int, int]:
    """Horizon in seconds -> 0-based future frame index (0 s = first predicted frame)."""
    out = {}
    for h in HORIZONS_S:
        k = 0 if h == 0 else int(round(h / dt_s)) - 1
        if k < future:
            out[h] = k
    return out


@dataclass
class TrajectoryMetrics:
    """Accumulates squared and plain errors per future frame over batches."""

    future: int
    dt_s: float = 0.2
    sq: np.ndarray = field(init=False)
    err: np.ndarray = field(init=False)
    n: np.ndarray = field(init=False)
    windows: int = field(init=False, default=0)

    def __post_init__(self):
        self.sq = np.zeros(self.future)
        self.err = np.zeros(self.future)
        self.n = np.zeros(self.future, np.int64)

    def update(self, pred_m: np.ndarray, true_m: np.ndarray, mask: np.ndarray) -> None:
        """pred_m, true_m (B, F, 2) metres; mask (B, F) positions that count."""
        self.update_sq(((pred_m.astype(np.float64) - true_m) ** 2).sum(-1), mask)  # (B, F) m^2

    def update_sq(self, d2: np.ndarray, mask: np.ndarray) -> None:
        """d2 (B, F) squared errors in m^2; mask (B, F) positions that count."""
        d2 = np.where(mask, d2, 0.0)
        self.sq += d2.sum(axis=0)
        self.err += np.sqrt(d2).sum(axis=0)
        self.n += mask.sum(axis=0)
        self.windows += int(mask.any(axis=1).sum())

    def rmse_per_frame(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(self.sq / self.n)

    def result(self) -> "MetricsResult":
        """The figures over everything added so far."""
        r = self.rmse_per_frame()
        hz = horizon_frames(self.dt_s, self.future)
        rmse = {f"{h}s": float(r[k]) for h, k in hz.items()}
        vals = [v for v in rmse.values() if np.isfinite(v)]
        n_tot = self.n.sum()
        return MetricsResult(
            rmse=rmse,
            rmse_average=float(np.mean(vals)) if vals else float("nan"),
            ade=float(self.err.sum() / n_tot) if n_tot else float("nan"),
            fde=float(self.err[-1] / self.n[-1]) if self.n[-1] else float("nan"),
            count={f"{h}s": int(self.n[k]) for h, k in hz.items()},
            windows=int(self.windows),
        )

    def compute(self) -> dict:
        """:meth:`result` as the plain dict written into result files (:meth:`MetricsResult.to_dict`)."""
        return self.result().to_dict()


@dataclass
class MetricsResult:
    """Trajectory figures of :class:`TrajectoryMetrics` (metres; nan where nothing was scored)."""

    rmse: dict[str, float]
    """RMSE per horizon, m, keyed ``"0s"`` .. ``"5s"`` (those within the future)."""
    rmse_average: float
    """Mean of the finite horizon RMSEs, m (the paper's "Average")."""
    ade: float
    """Mean error over every counted (agent, future frame), m."""
    fde: float
    """Mean error at the last future frame, m."""
    count: dict[str, int]
    """Counted positions per horizon, keyed as ``rmse``."""
    windows: int
    """Windows with at least one counted position."""

    def to_dict(self) -> dict:
        """The plain dict of result files and tables (key order as written)."""
        return {"rmse": dict(self.rmse), "rmse_average": self.rmse_average, "ade": self.ade, "fde": self.fde,
                "count": dict(self.count), "windows": self.windows}

    @staticmethod
    def from_dict(d: dict) -> "MetricsResult":
        """Back from :meth:`to_dict`'s form; other keys beside it (a study's ``vehicles``) are
        ignored."""
        return MetricsResult(rmse={k: float(v) for k, v in d["rmse"].items()}, rmse_average=float(d["rmse_average"]),
                             ade=float(d["ade"]), fde=float(d["fde"]), count={k: int(v) for k, v in d["count"].items()},
                             windows=int(d["windows"]))


@dataclass
class DomainAccuracy:
    """Balanced accuracy of the domain classifier (logit > 0 means target): the mean of the two
    domains' recalls, so 0.5 means it cannot tell them apart whatever the domains' sizes."""

    correct: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    total: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))

    def update(self, logit: np.ndarray, domain: np.ndarray) -> None:
        d = (np.asarray(domain) > 0.5).astype(np.int64)
        hit = (np.asarray(logit) > 0) == (d == 1)
        np.add.at(self.correct, d, hit.astype(np.int64))
        np.add.at(self.total, d, 1)

    def compute(self) -> float:
        seen = self.total > 0
        if not seen.any():
            return float("nan")
        return float(np.mean(self.correct[seen] / self.total[seen]))


def roc_auc(score: np.ndarray, y: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for the positives ``y == 1`` (the Mann-Whitney
    statistic, ties counted half); nan without both classes."""
    y = np.asarray(y) > 0.5
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return float("nan")
    order = np.argsort(score, kind="mergesort")
    s = np.asarray(score)[order]
    ranks = np.empty(len(s))
    i = 0
    while i < len(s):  # average ranks over ties
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[i : j + 1] = 0.5 * (i + j) + 1.0
        i = j + 1
    r = np.empty(len(s))
    r[order] = ranks
    return float((r[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def balanced_accuracy(logit: np.ndarray, y: np.ndarray) -> float:
    """Mean of the two classes' recalls at logit 0 (nan without both classes)."""
    y = np.asarray(y) > 0.5
    if y.all() or not y.any():
        return float("nan")
    hit = (np.asarray(logit) > 0) == y
    return float(0.5 * (hit[y].mean() + hit[~y].mean()))
