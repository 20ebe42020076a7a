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
    """(B, N, F, 2) predicted positions from ``forward``, (B, F, 2) the egos' from
    :meth:`Predictor.egos`; normalised ego-relative units (as ``batch.fut``)."""
    domain_logit: torch.Tensor | None = None
    """(B,) domain classifier logits (target = 1) of each scene's ego trajectory, for
    domain-adversarial models; (B, H) one per history frame where the classifier reads every
    frame's latent (then ``domain_mask`` says which frames were observed)."""
    domain_mask: torch.Tensor | None = None
    """(B, H) bool: the observed frames of per-frame ``domain_logit``; None for per-trajectory logits."""

    def trajectory_logit(self) -> torch.Tensor | None:
        """(B,) one domain logit per ego trajectory: ``domain_logit`` itself, or the mean of its
        per-frame logits over the observed frames."""
        if self.domain_logit is None or self.domain_mask is None:
            return self.domain_logit
        w = self.domain_mask.to(self.domain_logit.dtype)  # (B, H)
        return (self.domain_logit * w).sum(1) / w.sum(1).clamp(min=1.0)


class Predictor(nn.Module):
    """Base of every model. Subclasses set ``trainable`` and ``adversarial`` and define
    ``forward(batch, teacher_forcing=False, grl_lambda=0.0) -> Prediction``."""

    trainable: bool = True
    adversarial: bool = False
    interacts: bool = True
    """Whether an agent's prediction depends on the other agents of its scene. Models that do not
    (False) predict an ego from a batch holding the ego alone."""

    def egos(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        """Each scene's ego only: ``pred`` (B, F, 2) (normalised, as ``forward(batch).pred[:, 0]``).

        Training, evaluation and the live loop all predict egos (every vehicle with a complete
        window is the ego of its own scene; neighbours are context), so a model computes them here
        without predicting every neighbour of every scene too. The default runs the whole scene;
        non-interacting models run the ego alone; the Graph Embedded Transformer overrides it
        (exact: the same numbers as ``forward``)."""
        if not self.interacts:
            batch = batch.first_agent()
        out = self(batch, teacher_forcing=teacher_forcing, grl_lambda=grl_lambda)
        return Prediction(out.pred[:, 0], out.domain_logit, out.domain_mask)

    def domain_parameters(self) -> list[nn.Parameter]:
        """The domain classifier's parameters (none for a model without one): the trainer clips
        their gradient apart from the predictor's."""
        return []

    def ego_latent(self, batch: Batch) -> torch.Tensor | None:
        """(B, d) the vector summarising each ego's observed history that the model predicts from,
        for the domain probe (:mod:`study.probe`); None for a model without one."""
        return None

    def predict_egos(self, batch: Batch) -> torch.Tensor:
        """(B, F, 2) the egos' predictions at inference (:meth:`egos`)."""
        return self.egos(batch).pred


def metres(x: torch.Tensor, batch: Batch) -> torch.Tensor:
    """Normalised ego-relative positions (..., 2) -> ego-relative metres, for geometric rules."""
    return x * batch.scale_m


N_FEATURES = 5  # x, y, dx, dy, observed


def agent_inputs(batch: Batch) -> torch.Tensor:
    """(B, N, H, 5): (x, y, dx, dy, observed) per agent and history frame, zero where not observed,
    so the values behind a mask can never reach the output. x, y are the paper's normalised
    positions; dx, dy the per-frame displacement normalised by the training set's largest step
    (also in [-1, 1]), which at the positions' scale would be ~1e-3 and hard to learn from."""
    m = batch.hist_mask.float()[..., None]
    h = batch.hist * m
    both = (batch.hist_mask[:, :, 1:] & batch.hist_mask[:, :, :-1]).float()[..., None]
    d = torch.zeros_like(h)
    d[:, :, 1:] = (h[:, :, 1:] - h[:, :, :-1]) * both * (batch.scale_m / batch.step_m)
    return torch.cat([h, d.clamp(-1.0, 1.0), m], dim=-1)


def last_velocity(batch: Batch) -> torch.Tensor:
    """(B, N, 2) displacement per frame between the last two history frames (zero where either is
    unobserved). Every learned model predicts its per-frame step as this plus a learned
    correction, with the correction layer zero-initialised: training starts from constant
    velocity and learns what differs from it."""
    m = (batch.hist_mask[:, :, -1] & batch.hist_mask[:, :, -2]).float()[..., None]
    return (batch.hist[:, :, -1] - batch.hist[:, :, -2]) * m


def zero_init(layer) -> None:
    torch.nn.init.zeros_(layer.weight)
    torch.nn.init.zeros_(layer.bias)


def last_observed(batch: Batch) -> torch.Tensor:
    """(B, N, 2) current position of each agent (zero for agents absent now)."""
    return batch.hist[:, :, -1] * batch.agent_mask[..., None].float()
