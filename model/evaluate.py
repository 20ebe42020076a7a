"""Inference and evaluation of a trained model on scenes: predicted positions in metres, each
ego's squared errors, the metrics of :mod:`model.metrics`, the domain classifier's accuracy.

Every scene is one vehicle's window (its ego); errors and metrics are on egos, so each
(vehicle, window) is scored exactly once, with its neighbours as context. Inference runs in fp32,
in eval mode, without gradients.
"""

from __future__ import annotations

import numpy as np
import torch

from gen.scenes import Scenes
from model.batch import Normalizer, make_batch, to_metres
from model.metrics import DomainAccuracy, MetricsResult, TrajectoryMetrics


def index_batches(n: int, size: int):
    """Index arrays of ``size`` (the last shorter) covering ``range(n)`` in order."""
    for s in range(0, n, size):
        yield np.arange(s, min(s + size, n))


@torch.no_grad()
def predict(model, scenes: Scenes, norm: Normalizer, device=None, batch_size: int = 256,
            egos_only: bool = False) -> np.ndarray:
    """(S, N, F, 2) predicted positions in metres (section coordinates) for every agent, or with
    ``egos_only`` (S, F, 2) for each scene's ego (:meth:`Predictor.predict_egos`)."""
    device = device or next((p.device for p in model.parameters()), torch.device("cpu"))
    model.eval()
    if egos_only and not getattr(model, "interacts", True):
        scenes = scenes.first_agents(1)  # the ego's path needs no neighbour: batch the egos alone
    shape = scenes.fut_pos.shape
    out = np.zeros((shape[0],) + shape[2:] if egos_only else shape, np.float32)
    for idx in index_batches(len(scenes), batch_size):
        b = make_batch(scenes.subset(idx), norm).to(device)
        if egos_only:
            out[idx] = to_metres(model.predict_egos(b)[:, None], b, norm)[:, 0].cpu().numpy()
        else:
            out[idx] = to_metres(model(b).pred, b, norm).cpu().numpy()
    return out


@torch.no_grad()
def domain_accuracy(model, scenes: Scenes, domain: np.ndarray, norm: Normalizer, batch_size: int = 256) -> float:
    """Balanced accuracy of an adversarial model's domain classifier on the egos' trajectories of
    ``scenes`` (``domain`` (S,) 0 source / 1 target)."""
    device = next(model.parameters()).device
    model.eval()
    acc = DomainAccuracy()
    for idx in index_batches(len(scenes), batch_size):
        b = make_batch(scenes.subset(idx), norm, domain[idx]).to(device)
        out = model.egos(b)
        acc.update(out.trajectory_logit().float().cpu().numpy(), b.domain.cpu().numpy())
    return acc.compute()


@torch.no_grad()
def domain_logits(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> np.ndarray:
    """(S,) an adversarial model's per-trajectory domain logits of the egos of ``scenes``."""
    device = next(model.parameters()).device
    model.eval()
    out = [model.egos(make_batch(scenes.subset(idx), norm).to(device)).trajectory_logit().float().cpu().numpy()
           for idx in index_batches(len(scenes), batch_size)]
    return np.concatenate(out) if out else np.zeros(0, np.float32)


def domain_auc(model, scenes: Scenes, domain: np.ndarray, norm: Normalizer, batch_size: int = 256) -> float:
    """Area under the ROC curve of an adversarial model's own domain classifier on the egos of
    ``scenes`` (``domain`` (S,) 0 source / 1 target): threshold-free, unlike the balanced accuracy."""
    from model.metrics import roc_auc

    return roc_auc(domain_logits(model, scenes, norm, batch_size), domain)


def ego_errors(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """(squared error (S, F) m^2, scored (S, F) bool) of each scene's ego at every future frame:
    the per-window errors the metrics and the bootstrap intervals are made of."""
    if len(scenes) == 0:
        return np.zeros((0, scenes.future), np.float64), np.zeros((0, scenes.future), bool)
    pred = predict(model, scenes, norm, batch_size=batch_size, egos_only=True)  # (S, F, 2) m
    d2 = ((pred.astype(np.float64) - scenes.fut_pos[:, 0]) ** 2).sum(-1)  # (S, F) m^2
    mask = scenes.fut_mask[:, 0] & scenes.hist_mask[:, 0, -1:]
    return np.where(mask, d2, 0.0), mask


def evaluate(model, scenes: Scenes, norm: Normalizer, batch_size: int = 256) -> MetricsResult:
    """Metrics of :mod:`model.metrics` on the egos of ``scenes``: each window scored once."""
    m = TrajectoryMetrics(scenes.future, scenes.dt_s)
    d2, mask = ego_errors(model, scenes, norm, batch_size)
    m.update_sq(d2, mask)
    return m.result()
