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


def domain_bce(logit: torch.Tensor, batch: Batch, weights: tuple[float, float] = (1.0, 1.0),
               mask: torch.Tensor | None = None) -> torch.Tensor:
    """Binary cross-entropy of the domain logits (target = 1), each trajectory weighted by its
    domain's entry of ``weights`` (source, target); the batch mean. ``logit`` is (B,) one per
    trajectory, or (B, H) one per history frame with ``mask`` (B, H) the observed frames: a
    trajectory's BCE is then the mean over its observed frames, so it weighs what a per-trajectory
    one does.

    Its floor is not ln 2: a classifier that only knows each domain's share q of the batch reaches
    the prior's entropy -q ln q - (1-q) ln(1-q) (:func:`prior_entropy`), ln 2 only at q = 1/2."""
    w = torch.where(batch.domain > 0.5, weights[1], weights[0]).to(logit.device, torch.float32)
    if logit.dim() == 1:
        return F.binary_cross_entropy_with_logits(logit.float(), batch.domain, weight=w)
    y = batch.domain[:, None].expand_as(logit)  # (B, H)
    per = F.binary_cross_entropy_with_logits(logit.float(), y, reduction="none")  # (B, H)
    m = torch.ones_like(per, dtype=torch.bool) if mask is None else mask
    mf = m.to(per.dtype)
    per_traj = (per * mf).sum(1) / mf.sum(1).clamp(min=1.0)  # (B,)
    return (per_traj * w).mean()


def prior_entropy(target_share: float, weights: tuple[float, float] = (1.0, 1.0)) -> float:
    """The (weighted) BCE of a classifier that outputs the best constant: the floor a domain
    classifier sits at when the latent tells it nothing beyond the domains' shares. With target
    share q and per-domain weights (w_s, w_t), the constant p* = w_t q / (w_t q + w_s (1 - q)) and
    the loss -(w_t q ln p* + w_s (1 - q) ln(1 - p*)): at equal weights the entropy of the prior
    (0.66 at q = 0.37), at the class-balanced weights ln 2."""
    q = min(max(float(target_share), 0.0), 1.0)
    ws, wt = weights
    if q in (0.0, 1.0):
        return 0.0
    p = wt * q / (wt * q + ws * (1 - q))
    return float(-(wt * q * math.log(p) + ws * (1 - q) * math.log(1 - p)))


def grl_schedule(progress: float, gamma: float = 10.0, max_lambda: float = 1.0) -> float:
    """Gradient-reversal weight 2 / (1 + exp(-gamma p)) - 1, rising from 0 to ``max_lambda`` as
    ``p`` goes 0 -> 1 (clipped there)."""
    p = min(max(progress, 0.0), 1.0)
    return max_lambda * (2.0 / (1.0 + math.exp(-gamma * p)) - 1.0)
