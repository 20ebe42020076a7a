"""GRIP: graph-based interaction-aware trajectory prediction (Li et al., 2019).

The scene's vehicles are the nodes of a graph linked within ``radius_m`` at each history frame.
Graph-operation blocks (a one- and two-hop graph convolution followed by a temporal convolution,
with layer normalisation and residuals) turn the 5 input features (x, y, dx, dy, observed:
:func:`model.base.agent_inputs`) into interaction-aware features; a GRU encoder-decoder per
vehicle then predicts the future displacements of all agents at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.base import N_FEATURES, Prediction, Predictor, agent_inputs, last_observed, last_velocity, metres, zero_init
from model.batch import Batch
from model.layers import adjacency, pack_agents, unpack_agents


@dataclass
class GRIPConfig:
    """Sizes after GRIP."""

    channels: int = 64
    """Channels of the graph-operation blocks."""
    blocks: int = 3
    """Graph-operation blocks."""
    hidden: int = 128
    """GRU hidden size."""
    gru_layers: int = 2
    """GRU layers in encoder and decoder."""
    radius_m: float = 30.0
    """Link distance of the interaction graph, m."""
    dropout: float = 0.1
    """Dropout in the blocks."""


class GraphBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, dropout: float):
        super().__init__()
        self.g = nn.Linear(2 * c_in, c_out)
        self.t = nn.Conv1d(c_out, c_out, 3, padding=1)
        self.bn = nn.LayerNorm(c_out)  # a layer norm; named bn in stored checkpoints
        self.res = nn.Linear(c_in, c_out) if c_in != c_out else nn.Identity()
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, a1: torch.Tensor, a2: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        # x (B, T, N, C); a1, a2 (B, T, N, N); m (B, T, N, 1)
        g = torch.relu(self.g(torch.cat([a1 @ x, a2 @ x], -1)))  # (B, T, N, C')
        B, T, N, C = g.shape
        t = self.t(g.permute(0, 2, 3, 1).reshape(B * N, C, T)).reshape(B, N, C, T).permute(0, 3, 1, 2)
        return self.drop(torch.relu(self.bn(t + self.res(x)))) * m


class GRIP(Predictor):
    def __init__(self, cfg: GRIPConfig = GRIPConfig(), future: int = 25):
        super().__init__()
        self.cfg, self.future = cfg, future
        chans = [N_FEATURES] + [cfg.channels] * cfg.blocks
        self.blocks = nn.ModuleList(GraphBlock(a, b, cfg.dropout) for a, b in zip(chans, chans[1:]))
        self.enc = nn.GRU(cfg.channels, cfg.hidden, cfg.gru_layers, batch_first=True)
        self.dec = nn.GRU(2, cfg.hidden, cfg.gru_layers, batch_first=True)
        self.out = nn.Linear(cfg.hidden, 2)
        zero_init(self.out)

    def interactions(self, batch: Batch) -> torch.Tensor:
        """The graph-operation blocks over every agent: (B, N, H, C) interaction-aware features."""
        x = agent_inputs(batch).permute(0, 2, 1, 3)  # (B, H, N, C), C = 5 input features
        m = batch.hist_mask.permute(0, 2, 1).float()[..., None]  # (B, H, N, 1)
        a1 = adjacency(metres(batch.hist, batch), batch.hist_mask, self.cfg.radius_m)  # (B, H, N, N)
        a2 = a1 @ a1
        for blk in self.blocks:
            x = blk(x, a1, a2, m)
        return x.permute(0, 2, 1, 3)

    def ego_latent(self, batch: Batch) -> torch.Tensor:
        """(B, hidden) the egos' GRU encoder state after the history (the decoder's start), last
        layer, for the domain probe."""
        return self.enc(self.interactions(batch)[:, 0])[1][-1]

    def decode(self, feats: torch.Tensor, prev: torch.Tensor, vel: torch.Tensor, fut: torch.Tensor | None,
               ratio: torch.Tensor) -> torch.Tensor:
        """The per-vehicle GRU encoder-decoder: feats (M, H, C) -> (M, F, 2); ``fut`` = teacher forcing."""
        _, h = self.enc(feats)
        outs = []
        for t in range(self.future):
            y, h = self.dec(prev[:, None], h)
            p = prev + vel + self.out(y[:, 0]) * ratio
            outs.append(p)
            prev = fut[:, t] if fut is not None else p
        return torch.stack(outs, 1)

    def forward(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        am = batch.agent_mask
        feats = pack_agents(self.interactions(batch), am)  # (M, H, C)
        fut = pack_agents(batch.fut, am) if teacher_forcing else None  # see TrainConfig.teacher_forcing
        out = self.decode(feats, pack_agents(last_observed(batch), am), pack_agents(last_velocity(batch), am), fut,
                          batch.step_m / batch.scale_m)
        return Prediction(unpack_agents(out, am))

    def egos(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        """Exact ego path: the graph blocks see every agent, the GRUs (independent per vehicle) run
        for the ego alone."""
        feats = self.interactions(batch)[:, 0]  # (B, H, C)
        fut = batch.fut[:, 0] if teacher_forcing else None
        return Prediction(self.decode(feats, last_observed(batch)[:, 0], last_velocity(batch)[:, 0], fut,
                                      batch.step_m / batch.scale_m))
