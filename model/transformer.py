"""Transformer: sequence-to-sequence with multi-head self-attention in encoder and decoder
(Vaswani et al., 2017), one token per vehicle and history frame.

Tokens: each agent's 5 input features at a frame (x, y, dx, dy, observed:
:func:`model.base.agent_inputs`) are linearly embedded; attention runs along time within each
agent. Training feeds the decoder the last observed position followed by the right-shifted
future; inference decodes the 25 frames iteratively from its own predictions, with cached keys
and values so each step costs one token.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.base import N_FEATURES, Prediction, Predictor, agent_inputs, last_observed, last_velocity
from model.batch import Batch
from model.layers import Seq2SeqTransformer, init_weights, pack_agents, unpack_agents


@dataclass
class TransformerConfig:
    """The paper's Transformer settings (d_model is not given there; 512 as in torch.nn.Transformer)."""

    d_model: int = 512
    """Token width. The paper gives 4 heads and a 2048 feed-forward, which are torch.nn.Transformer's
    ``nhead=4`` with its default ``dim_feedforward=2048``; we take its default ``d_model=512`` too."""
    heads: int = 4
    """Attention heads (paper: 4)."""
    d_ff: int = 2048
    """Feed-forward size (paper: 2048)."""
    enc_layers: int = 2
    """Encoder layers (paper: 2)."""
    dec_layers: int = 2
    """Decoder layers (paper: 2)."""
    dropout: float = 0.1
    """Dropout."""


HEAD_SEED_OFFSET = 7919
"""The heads' generator is seeded with the global seed plus this (:class:`TransformerCore`)."""


class TransformerCore(Predictor):
    """What both Transformers share: the encoder-decoder over per-vehicle token sequences and the
    rollout from the last observed position. A subclass embeds the tokens (:meth:`tokens`).

    Construction registers the subclass's embedding (:meth:`add_embedding`) and the encoder-decoder
    ``core`` and re-initialises their linear layers; then the subclass's heads (:meth:`add_heads`)
    are built and initialised from their own generator (:data:`HEAD_SEED_OFFSET`), with the global
    random stream restored afterwards. So a model with a head (the adapted GCN-Transformer's domain
    classifier) and one without start from the same shared weights at a seed, and every random
    draw after construction (dropout, the noise of the golden figures) is the same for both."""

    def __init__(self, cfg, future: int = 25):
        super().__init__()
        self.cfg, self.future = cfg, future
        self.add_embedding(cfg)
        self.core = Seq2SeqTransformer(cfg.d_model, cfg.heads, cfg.d_ff, cfg.enc_layers, cfg.dec_layers, cfg.dropout)
        init_weights(self)
        self.core.zero_output()
        shared = set(self._modules)
        with torch.random.fork_rng(devices=[]):  # the heads draw from their own stream
            torch.manual_seed((torch.initial_seed() + HEAD_SEED_OFFSET) % 2**63)
            self.add_heads(cfg)
            for name, module in self._modules.items():
                if name not in shared and module is not None:
                    init_weights(module)

    def add_embedding(self, cfg) -> None:
        """Register the modules turning inputs into ``cfg.d_model``-wide tokens."""
        raise NotImplementedError

    def add_heads(self, cfg) -> None:
        """Register modules reading the encoder latent (none by default)."""

    def tokens(self, batch: Batch) -> torch.Tensor:
        """(M, H, d) one token per real agent and history frame."""
        raise NotImplementedError

    def encode_decode(self, batch: Batch, teacher_forcing: bool,
                      tokens: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(predictions (M, F, 2), encoder latent (M, H, d)) for the real agents (``tokens``, if
        given, replaces :meth:`tokens`)."""
        am = batch.agent_mask
        mem = self.core.encode(self.tokens(batch) if tokens is None else tokens)
        last = pack_agents(last_observed(batch), am)
        vel = pack_agents(last_velocity(batch), am)
        ratio = batch.step_m / batch.scale_m
        if teacher_forcing:
            y = self.core.decode_teacher(mem, last, vel, pack_agents(batch.fut, am), ratio)
        else:
            y = self.core.decode_iterative(mem, last, vel, self.future, ratio)
        return y, mem

    def ego_tokens(self, batch: Batch) -> torch.Tensor:
        """(E, H, d) the egos' tokens (agents are independent here: the ego alone)."""
        return self.tokens(batch.first_agent())

    def ego_latent(self, batch: Batch) -> torch.Tensor:
        """(B, d) the egos' encoder latent averaged over their observed history frames (what the
        adapted model's domain classifier reads), for the domain probe."""
        ego = batch.first_agent()
        am = ego.agent_mask  # (B, 1)
        mem = self.core.encode(self.ego_tokens(batch))  # (E, H, d)
        return unpack_agents(trajectory_latent(mem, ego.hist_mask[am]), am)[:, 0]  # (B, d)

    def forward(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        y, _ = self.encode_decode(batch, teacher_forcing)
        return Prediction(unpack_agents(y, batch.agent_mask))


class Transformer(TransformerCore):
    """The Transformer with linear token embeddings."""

    interacts = False  # agents are encoded and decoded independently

    def __init__(self, cfg: TransformerConfig = TransformerConfig(), future: int = 25):
        super().__init__(cfg, future)

    def add_embedding(self, cfg: TransformerConfig) -> None:
        self.embed = nn.Linear(N_FEATURES, cfg.d_model)

    def tokens(self, batch: Batch) -> torch.Tensor:
        return pack_agents(self.embed(agent_inputs(batch)), batch.agent_mask)  # (M, H, d)


def trajectory_latent(mem: torch.Tensor, hist_mask: torch.Tensor) -> torch.Tensor:
    """(M, H, d) encoder latent, (M, H) observed frames -> (M, d) mean over the observed frames:
    the one vector per trajectory the domain classifier reads."""
    w = hist_mask.to(mem.dtype)[..., None]  # (M, H, 1)
    return (mem * w).sum(1) / w.sum(1).clamp(min=1.0)
