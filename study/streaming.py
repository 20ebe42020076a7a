"""Streaming scores of a live run: each prediction waits for its truth and is scored when the truth
arrives, ego agents only, into :class:`model.metrics.TrajectoryMetrics` - the ego-only,
partial-future version of the offline metrics. :func:`offline_metrics` is the offline evaluation
they equal (tested): the same scenes, cut from the recorded run, at the same current frames.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from gen.scenes import WindowConfig, extract_scenes
from model.evaluate import predict
from model.metrics import MetricsResult, TrajectoryMetrics


class StreamingScore:
    """Predictions waiting for their truth, scored when it arrives (ego agents only).

    Each prediction batch is kept as arrays (vehicle ids, (E, F, 2) positions) under its current
    frame; when a frame's truth arrives every batch still within its horizon (5 s) is matched in
    one vectorised lookup. Frames are the recording's 0.1 s frames; ``step`` of them make one
    scene frame (0.2 s)."""

    def __init__(self, future: int, dt_s: float, step: int):
        self.metrics = TrajectoryMetrics(future, dt_s)
        self.step = step
        self.pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # current frame -> (ids, preds)

    def add(self, vid: np.ndarray, frame: np.ndarray, pred_m: np.ndarray) -> None:
        """vid (E,), current frame (E,) (all the same in the live loop), pred_m (E, F, 2) metres."""
        for c in np.unique(frame):
            sel = frame == c
            order = np.argsort(vid[sel])
            self.pending[int(c)] = (vid[sel][order], pred_m[sel][order])

    def observe(self, vid: np.ndarray, frame: int, x: np.ndarray, y: np.ndarray) -> None:
        """The truth of ``frame``: vehicles ``vid`` (V,) at ``x``, ``y`` (V,) metres."""
        for c, (ids, pred) in self.pending.items():
            k = self._future_index(frame - c)
            if k is not None and len(ids):
                self._score(ids, pred[:, k], k, vid, x, y)

    def _future_index(self, frames_ahead: int) -> int | None:
        """0-based future frame that lies ``frames_ahead`` recording frames after a prediction,
        or None where none does."""
        k, r = divmod(frames_ahead, self.step)
        k -= 1
        return k if not r and 0 <= k < self.metrics.future else None

    def _score(self, ids: np.ndarray, pred_k: np.ndarray, k: int, vid: np.ndarray, x: np.ndarray,
               y: np.ndarray) -> None:
        """Add the errors of the predicted vehicles ``ids`` (sorted), ``pred_k`` (E, 2) metres at
        future frame ``k``, that are among the observed ``vid``."""
        pos = np.minimum(np.searchsorted(ids, vid), len(ids) - 1)
        hit = ids[pos] == vid
        if not hit.any():
            return
        p = pred_k[pos[hit]]  # (n, 2) m
        d2 = (p[:, 0] - x[hit]) ** 2 + (p[:, 1] - y[hit]) ** 2  # (n,) m^2
        self.metrics.sq[k] += d2.sum()
        self.metrics.err[k] += np.sqrt(d2).sum()
        self.metrics.n[k] += int(hit.sum())
        if k == 0:  # a window counts once it is scored at all: vehicles that leave do not come back
            self.metrics.windows += int(hit.sum())

    def expire(self, frame: int) -> None:
        """Forget prediction batches whose horizon has passed."""
        horizon = self.step * self.metrics.future
        for c in [c for c in self.pending if c + horizon < frame]:
            del self.pending[c]

    def result(self) -> MetricsResult:
        """The figures so far."""
        return self.metrics.result()


def offline_metrics(table: pd.DataFrame, frames: np.ndarray, model, norm, site, window: WindowConfig) -> MetricsResult:
    """The offline evaluation a live run's streaming figures equal: the same scenes (complete
    history, partial futures) at the same current frames, ego agents only."""
    sc = extract_scenes(table, window, site=site, require_future=False, current_frames=frames)
    m = TrajectoryMetrics(window.future, window.dt_s)
    if len(sc):
        pred = predict(model, sc, norm, egos_only=True)  # (S, F, 2) m
        m.update(pred, sc.fut_pos[:, 0], sc.fut_mask[:, 0])
    return m.result()
