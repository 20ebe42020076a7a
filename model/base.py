"""The model contract: ``forward(batch) -> Prediction``, every agent of every scene at once."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.batch import Batch


@dataclass
class Prediction:
    """Output of a model on a :class:`~model.batch.Batch`."""

    pred: torch.Tensor
    """(B, N, F, 2) predicted positions, normalised ego-relative units (as ``batch.fut``)."""
    domain_logit: torch.Tensor | None = None
    """(B,) domain classifier logits (target = 1), for domain-adversarial models."""


class Predictor(nn.Module):
    """Base of every model. Subclasses set ``trainable`` and ``adversarial`` and define
    ``forward(batch, teacher_forcing=False, grl_lambda=0.0) -> Prediction``."""

    trainable: bool = True
    adversarial: bool = False


def metres(x: torch.Tensor, batch: Batch) -> torch.Tensor:
    """Normalised ego-relative positions (..., 2) -> ego-relative metres, for geometric rules."""
    return x * batch.scale_m


def agent_inputs(batch: Batch) -> torch.Tensor:
    """(B, N, H, 3): (x, y, observed) per agent and history frame, zero where not observed, so the
    values behind a mask can never reach the output."""
    m = batch.hist_mask.float()[..., None]
    return torch.cat([batch.hist * m, m], dim=-1)


def last_observed(batch: Batch) -> torch.Tensor:
    """(B, N, 2) current position of each agent (zero for agents absent now)."""
    return batch.hist[:, :, -1] * batch.agent_mask[..., None].float()
