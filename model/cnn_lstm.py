"""CNN-LSTM: LSTM encoder-decoder with convolutional social pooling (Deo and Trivedi, 2018).

Each agent's history is encoded by an LSTM; the encodings of the agents around it at the current
frame are placed on a 13 x 3 grid (longitudinal cells of 60/13 m over +-30 m, the lane to the left,
its own lane and the lane to the right), convolved and max-pooled into a social context that joins
its own encoding before the decoder LSTM rolls out the future. Every agent of the scene is
predicted, each with its own grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.base import N_FEATURES, Prediction, Predictor, agent_inputs, last_observed, last_velocity, metres, zero_init
from model.batch import Batch
from model.layers import pack_agents, unpack_agents


@dataclass
class CNNLSTMConfig:
    """Sizes after CS-LSTM."""

    enc_hidden: int = 64
    """Encoder LSTM hidden size."""
    dec_hidden: int = 128
    """Decoder LSTM hidden size."""
    embed: int = 32
    """Input embedding size."""
    conv1: int = 64
    """Channels of the 3x3 social convolution."""
    conv2: int = 16
    """Channels of the 3x1 social convolution."""
    grid_long: int = 13
    """Longitudinal grid cells."""
    reach_m: float = 30.0
    """Grid half-length, m."""
    lane_width_m: float = 3.66
    """Lateral cell width, m."""


class CNNLSTM(Predictor):
    def __init__(self, cfg: CNNLSTMConfig = CNNLSTMConfig(), future: int = 25):
        super().__init__()
        self.cfg, self.future = cfg, future
        self.embed = nn.Linear(N_FEATURES, cfg.embed)
        self.enc = nn.LSTM(cfg.embed, cfg.enc_hidden, batch_first=True)
        self.conv1 = nn.Conv2d(cfg.enc_hidden, cfg.conv1, 3)
        self.conv2 = nn.Conv2d(cfg.conv1, cfg.conv2, (3, 1))
        self.pool = nn.MaxPool2d((2, 1), padding=(1, 0))
        g = cfg.grid_long - 4  # after the two convolutions
        soc = cfg.conv2 * ((g + 2 - 2) // 2 + 1)
        self.dyn = nn.Linear(cfg.enc_hidden, 32)
        self.dec_in = nn.Linear(2 + soc + 32, cfg.dec_hidden)
        self.dec = nn.LSTMCell(cfg.dec_hidden, cfg.dec_hidden)
        self.out = nn.Linear(cfg.dec_hidden, 2)
        zero_init(self.out)

    def social_grid(self, enc: torch.Tensor, batch: Batch) -> torch.Tensor:
        """enc (B, N, C) -> (B, N, C, 13, 3) grid of neighbour encodings around each agent."""
        cfg = self.cfg
        B, N, C = enc.shape
        cur = metres(batch.hist[:, :, -1], batch)  # (B, N, 2) m
        am = batch.agent_mask
        d = cur[:, None, :, :] - cur[:, :, None, :]  # (B, i, j, 2): j relative to i
        cell = 2 * cfg.reach_m / cfg.grid_long
        gy = torch.floor((d[..., 1] + cfg.reach_m) / cell).long()
        gx = torch.round(d[..., 0] / cfg.lane_width_m).long() + 1
        ok = am[:, :, None] & am[:, None, :] & ~torch.eye(N, dtype=torch.bool, device=enc.device)[None]
        ok &= (gy >= 0) & (gy < cfg.grid_long) & (gx >= 0) & (gx < 3)
        b, i, j = ok.nonzero(as_tuple=True)
        grid = enc.new_zeros(B, N, cfg.grid_long, 3, C)
        grid.index_put_((b, i, gy[b, i, j], gx[b, i, j]), enc[b, j], accumulate=True)
        return grid.permute(0, 1, 4, 2, 3)

    def encode(self, batch: Batch) -> torch.Tensor:
        """Every agent's history encoding, (B, N, C) (zeros where no agent)."""
        am = batch.agent_mask
        x = pack_agents(agent_inputs(batch), am)  # (M, H, C), C = 5 input features
        _, (h, _) = self.enc(torch.relu(self.embed(x)))
        return unpack_agents(h[-1], am)

    def ego_latent(self, batch: Batch) -> torch.Tensor:
        """(B, soc + 32) the egos' decoder context (social convolution and own encoding), for the
        domain probe."""
        enc = self.encode(batch)  # (B, N, C)
        s = self.pool(torch.relu(self.conv2(torch.relu(self.conv1(self.social_grid(enc, batch)[:, 0]))))).flatten(1)
        return torch.cat([s, torch.relu(self.dyn(enc[:, 0]))], -1)

    def decode(self, grid: torch.Tensor, enc: torch.Tensor, prev: torch.Tensor, vel: torch.Tensor,
               fut: torch.Tensor | None, ratio: torch.Tensor) -> torch.Tensor:
        """Social convolution of each predicted vehicle's grid (M, C, 13, 3) and its own encoding
        (M, C), then the decoder: (M, F, 2); ``fut`` = teacher forcing."""
        s = torch.relu(self.conv2(torch.relu(self.conv1(grid))))
        s = self.pool(s).flatten(1)  # (M, soc)
        ctx = torch.cat([s, torch.relu(self.dyn(enc))], -1)
        hc = None
        outs = []
        for t in range(self.future):
            inp = torch.relu(self.dec_in(torch.cat([prev, ctx], -1)))
            hc = self.dec(inp, hc)
            p = prev + vel + self.out(hc[0]) * ratio
            outs.append(p)
            prev = fut[:, t] if fut is not None else p
        return torch.stack(outs, 1)

    def forward(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        am = batch.agent_mask
        enc = self.encode(batch)  # (B, N, C)
        grid = pack_agents(self.social_grid(enc, batch), am)  # (M, C, 13, 3)
        fut = pack_agents(batch.fut, am) if teacher_forcing else None  # see TrainConfig.teacher_forcing
        out = self.decode(grid, pack_agents(enc, am), pack_agents(last_observed(batch), am),
                          pack_agents(last_velocity(batch), am), fut, batch.step_m / batch.scale_m)
        return Prediction(unpack_agents(out, am))

    def egos(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        """Exact ego path: every agent is encoded (the neighbours fill the ego's grid), the social
        convolution and the decoder run for the ego alone."""
        enc = self.encode(batch)
        grid = self.social_grid(enc, batch)[:, 0]  # (B, C, 13, 3)
        fut = batch.fut[:, 0] if teacher_forcing else None
        return Prediction(self.decode(grid, enc[:, 0], last_observed(batch)[:, 0], last_velocity(batch)[:, 0], fut,
                                      batch.step_m / batch.scale_m))
