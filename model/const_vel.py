"""Constant velocity: each agent keeps the velocity of its last two observed frames. No training;
the floor every learned model must beat."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from model.base import Prediction, Predictor
from model.batch import Batch


@dataclass
class ConstVelConfig:
    """No parameters; kept so every model has a config."""

    lookback: int = 1
    """History frames between the two positions whose difference gives the velocity."""


class ConstantVelocity(Predictor):
    interacts = False  # agents are encoded and decoded independently
    trainable = False

    def __init__(self, cfg: ConstVelConfig = ConstVelConfig(), future: int = 25):
        super().__init__()
        self.cfg, self.future = cfg, future
        self.register_buffer("_dummy", torch.zeros(1), persistent=False)

    def forward(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        k = self.cfg.lookback
        h, m = batch.hist, batch.hist_mask  # (B, N, H, 2), (B, N, H)
        last = h[:, :, -1]
        prev = h[:, :, -1 - k]
        ok = (m[:, :, -1] & m[:, :, -1 - k]).float()[..., None]
        vel = (last - prev) / k * ok  # (B, N, 2) per frame; agents seen once stand still
        steps = torch.arange(1, batch.fut.shape[2] + 1, device=h.device, dtype=h.dtype)
        pred = last[:, :, None, :] + steps[None, None, :, None] * vel[:, :, None, :]  # (B, N, F, 2)
        return Prediction(pred * m[:, :, -1, None, None].float())
