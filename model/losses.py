"""Training losses: the egos' squared error in metres for the regression, BCE for the domain
classifier, and the gradient-reversal ramp."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from model.batch import Batch


def ego_mse_m(pred: torch.Tensor, batch: Batch) -> torch.Tensor:
    """Mean squared Euclidean error in m^2 of the egos' predicted positions, over their labelled,
    observed future frames.

    ``pred`` (B, F, 2) is in the batch's normalised units; both axes are turned back into metres
    before squaring, so a metre of lateral error costs what a metre of longitudinal error does
    (per-axis normalised units would weigh lateral errors by (scale_y / scale_x)^2). Accumulated in
    fp32 whatever the compute dtype."""
    m = batch.fut_mask[:, 0] & batch.labelled[:, None]  # (B, F)
    if not m.any():
        return pred.sum() * 0.0
    d = (pred.float() - batch.fut[:, 0]) * batch.scale_m  # (B, F, 2) m
    return (d * d).sum(-1)[m].mean()


def domain_bce(logit: torch.Tensor, batch: Batch, weights: tuple[float, float] = (1.0, 1.0)) -> torch.Tensor:
    """Binary cross-entropy of the per-trajectory domain logits (target = 1), each trajectory
    weighted by its domain's entry of ``weights`` (source, target); the batch mean."""
    w = torch.where(batch.domain > 0.5, weights[1], weights[0]).to(logit.device, torch.float32)
    return F.binary_cross_entropy_with_logits(logit.float(), batch.domain, weight=w)


def grl_schedule(progress: float, gamma: float = 10.0, max_lambda: float = 1.0) -> float:
    """Gradient-reversal weight 2 / (1 + exp(-gamma p)) - 1, rising from 0 to ``max_lambda`` as
    ``p`` goes 0 -> 1 (clipped there)."""
    p = min(max(progress, 0.0), 1.0)
    return max_lambda * (2.0 / (1.0 + math.exp(-gamma * p)) - 1.0)
