"""Training losses: masked MSE for the regression, BCE for the domain classifier."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from model.batch import Batch


def masked_mse(pred: torch.Tensor, batch: Batch) -> torch.Tensor:
    """MSE over the scored, labelled positions (normalised units): agents observed now, future
    frames where observed, scenes whose future may be used."""
    m = batch.target_mask & batch.labelled[:, None, None]
    if not m.any():
        return pred.sum() * 0.0
    return ((pred - batch.fut) ** 2).sum(-1)[m].mean()


def domain_bce(logit: torch.Tensor, batch: Batch) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(logit, batch.domain)


def grl_schedule(progress: float, gamma: float = 10.0, max_lambda: float = 1.0) -> float:
    """Gradient-reversal weight 2 / (1 + exp(-gamma p)) - 1, rising from 0 to ``max_lambda``."""
    import math

    return max_lambda * (2.0 / (1.0 + math.exp(-gamma * progress)) - 1.0)
