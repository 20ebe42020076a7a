"""LSTM encoder-decoder: the encoder reads each agent's history; the decoder is fed its hidden
state and the previous position and rolls out the future frame by frame. No interaction.

Every model family trains with the same protocol (:attr:`model.train.TrainConfig.teacher_forcing`):
free-running by default, feeding back its own predictions as at inference, so no family is
favoured by exposure bias; ``teacher_forcing=True`` feeds the true previous positions instead."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.base import N_FEATURES, Prediction, Predictor, agent_inputs, last_observed, last_velocity, zero_init
from model.batch import Batch
from model.layers import pack_agents, unpack_agents


@dataclass
class LSTMConfig:
    """Sizes of the LSTM encoder-decoder."""

    hidden: int = 128
    """LSTM hidden size."""
    embed: int = 64
    """Input embedding size."""
    layers: int = 1
    """Stacked LSTM layers in encoder and decoder."""


class LSTMEncDec(Predictor):
    interacts = False  # agents are encoded and decoded independently
    def __init__(self, cfg: LSTMConfig = LSTMConfig(), future: int = 25):
        super().__init__()
        self.cfg, self.future = cfg, future
        self.embed = nn.Linear(N_FEATURES, cfg.embed)
        self.enc = nn.LSTM(cfg.embed, cfg.hidden, cfg.layers, batch_first=True)
        self.dec_in = nn.Linear(2 + cfg.hidden, cfg.embed)
        self.dec = nn.LSTM(cfg.embed, cfg.hidden, cfg.layers, batch_first=True)
        self.out = nn.Linear(cfg.hidden, 2)
        zero_init(self.out)

    def encode(self, x: torch.Tensor):
        """x (M, H, 5) -> context (M, hidden) and the encoder state."""
        _, (h, c) = self.enc(torch.relu(self.embed(x)))
        return h[-1], (h, c)

    def ego_latent(self, batch: Batch) -> torch.Tensor:
        """(B, hidden) the egos' encoder context (the decoder's input), for the domain probe."""
        return self.encode(agent_inputs(batch)[:, 0])[0]

    def rollout(self, ctx: torch.Tensor, state, last: torch.Tensor, vel: torch.Tensor, fut: torch.Tensor | None,
                ratio: torch.Tensor) -> torch.Tensor:
        """Decode F frames; with ``fut`` given, feed true previous positions (teacher forcing)."""
        prev, outs = last, []
        for t in range(self.future):
            inp = torch.relu(self.dec_in(torch.cat([prev, ctx], -1)))[:, None]  # (M, 1, E)
            y, state = self.dec(inp, state)
            p = prev + vel + self.out(y[:, 0]) * ratio  # step = last velocity + correction (step units)
            outs.append(p)
            prev = fut[:, t] if fut is not None else p
        return torch.stack(outs, 1)  # (M, F, 2)

    def forward(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        am = batch.agent_mask
        x = pack_agents(agent_inputs(batch), am)  # (M, H, C), C = 5 input features
        last = pack_agents(last_observed(batch), am)  # (M, 2)
        ctx, state = self.encode(x)
        fut = pack_agents(batch.fut, am) if teacher_forcing else None  # see TrainConfig.teacher_forcing
        vel = pack_agents(last_velocity(batch), am)
        return Prediction(unpack_agents(self.rollout(ctx, state, last, vel, fut, batch.step_m / batch.scale_m), am))
