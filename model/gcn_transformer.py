"""Graph Embedded Transformer (the paper's model), with and without domain-adversarial training.

A graph convolution network builds each time step's input embeddings from the scene graph (the
scene's vehicles as nodes, linked within ``radius_m``), then the Transformer of
:mod:`model.transformer` (:class:`~model.transformer.TransformerCore`) models time. With
``adversarial=True`` the encoder's latent of a trajectory (its mean over the observed history
frames) passes a gradient-reversal layer into an MLP domain classifier trained with binary
cross-entropy beside the MSE regression (Ganin et al.), one classification per trajectory as in the
paper, so the encoder learns features the classifier cannot tell apart between domains. The
trajectory classified is each scene's ego, the vehicle whose window the scene is.

Tokens are one per vehicle and time step, attention along time within a vehicle, rather than one
per scene and time step (a frame's embeddings of all vehicles concatenated): the GCN has already
mixed the vehicles spatially at every frame, per-vehicle tokens keep the model equivariant to the
order of the vehicles and independent of how many a scene holds, masks stay per vehicle, and the
decoder predicts every vehicle with the same weights. A scene token would need a fixed vehicle
count and slot order and could not skip padding.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.base import N_FEATURES, Prediction, agent_inputs, metres
from model.batch import Batch
from model.layers import DomainClassifier, GraphConv, adjacency, grad_reverse, pack_agents, unpack_agents
from model.transformer import TransformerCore, trajectory_latent


@dataclass
class GCNTransformerConfig:
    """Graph Embedded Transformer settings (paper: 4 heads, FF 2048, 2 + 2 layers)."""

    d_model: int = 512
    """Token width (not given in the paper: torch.nn.Transformer's default, whose default
    feed-forward of 2048 the paper quotes)."""
    heads: int = 4
    """Attention heads."""
    d_ff: int = 2048
    """Feed-forward size."""
    enc_layers: int = 2
    """Encoder layers."""
    dec_layers: int = 2
    """Decoder layers."""
    dropout: float = 0.1
    """Dropout."""
    gcn_hidden: int = 64
    """Width of the first graph convolution."""
    radius_m: float = 30.0
    """Link distance of the scene graph, m."""
    self_skip: bool = True
    """Add a linear embedding of the vehicle's own features to the graph convolutions' output
    (as GRIP's blocks add theirs). Without it a vehicle's token is the symmetric-normalised
    average over its neighbourhood, its own motion weighted ~1/(neighbours + 1): docs/models.md
    gives the validation error with and without it."""
    adversarial: bool = False
    """Add the gradient-reversal domain classifier on the encoder latent."""
    disc_hidden: int = 128
    """Hidden size of the domain classifier MLP."""
    domain_align: str = "mean"
    """What the domain classifier reads: ``mean`` (the encoder latent's mean over the observed
    history frames, one classification per trajectory, as in the paper) or ``frames`` (every
    observed frame's latent classified on its own, the BCE averaged over a trajectory's frames:
    the decoder attends to all of them, so all are aligned)."""


class GCNTransformer(TransformerCore):
    """The Transformer of :mod:`model.transformer` with GCN input embeddings (and the DA head)."""

    interacts = True  # through the GCN; time is modelled per vehicle

    def __init__(self, cfg: GCNTransformerConfig = GCNTransformerConfig(), future: int = 25):
        if cfg.domain_align not in DOMAIN_ALIGN:
            raise ValueError(f"unknown domain_align {cfg.domain_align!r}; choose one of {', '.join(DOMAIN_ALIGN)}")
        super().__init__(cfg, future)  # gc1, gc2, skip, core, then disc from its own generator
        self.adversarial = cfg.adversarial

    def add_embedding(self, cfg: GCNTransformerConfig) -> None:
        self.gc1 = GraphConv(N_FEATURES, cfg.gcn_hidden)
        self.gc2 = GraphConv(cfg.gcn_hidden, cfg.d_model, act=False)
        self.skip = nn.Linear(N_FEATURES, cfg.d_model) if cfg.self_skip else None

    def add_heads(self, cfg: GCNTransformerConfig) -> None:
        self.disc = DomainClassifier(cfg.d_model, cfg.disc_hidden) if cfg.adversarial else None

    def tokens(self, batch: Batch) -> torch.Tensor:
        """GCN embeddings per vehicle and history frame, packed to real agents: (M, H, d)."""
        a = adjacency(metres(batch.hist, batch), batch.hist_mask, self.cfg.radius_m)  # (B, H, N, N)
        x = agent_inputs(batch).permute(0, 2, 1, 3)  # (B, H, N, C), C = 5 input features
        h = self.gc2(self.gc1(x, a), a)  # (B, H, N, d)
        if self.skip is not None:
            h = h + self.skip(x)
        return pack_agents(h.permute(0, 2, 1, 3), batch.agent_mask)

    def egos(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        """Egos only, exactly: the first graph convolution runs on every agent of the scene (its
        embeddings feed the ego's), the second only on the ego's row of the graph, and the
        Transformer, which attends along time within a vehicle, on the ego's tokens alone - a
        scene of N agents costs one vehicle's Transformer pass instead of N."""
        ego = batch.first_agent()
        y, mem = self.encode_decode(ego, teacher_forcing, tokens=self.ego_tokens(batch))  # (E, F, 2), (E, H, d)
        pred = unpack_agents(y, ego.agent_mask)[:, 0]  # (B, F, 2)
        if self.disc is None:
            return Prediction(pred)
        mem = unpack_agents(mem, ego.agent_mask)[:, 0]  # (B, H, d)
        return Prediction(pred, *self._classify(mem, ego.hist_mask[:, 0], grl_lambda))

    def forward(self, batch: Batch, teacher_forcing: bool = False, grl_lambda: float = 0.0) -> Prediction:
        am = batch.agent_mask
        y, mem = self.encode_decode(batch, teacher_forcing)  # mem (M, H, d): the encoder latent
        if self.disc is None:
            return Prediction(unpack_agents(y, am))
        ego_mem = unpack_agents(mem, am)[:, 0]  # (B, H, d): the ego's trajectory, as in :meth:`egos`
        return Prediction(unpack_agents(y, am), *self._classify(ego_mem, batch.hist_mask[:, 0], grl_lambda))

    def _classify(self, mem: torch.Tensor, hist_mask: torch.Tensor, grl_lambda: float):
        """(logits, frame mask or None) of the egos' encoder latents ``mem`` (B, H, d) with their
        observed frames ``hist_mask`` (B, H), through the gradient reversal (``cfg.domain_align``)."""
        if self.cfg.domain_align == "frames":
            return self.disc(grad_reverse(mem, grl_lambda)), hist_mask  # (B, H), (B, H)
        return self.disc(grad_reverse(trajectory_latent(mem, hist_mask), grl_lambda)), None  # (B,)

    def domain_parameters(self) -> list[nn.Parameter]:
        return [] if self.disc is None else list(self.disc.parameters())

    def ego_tokens(self, batch: Batch) -> torch.Tensor:
        """(E, H, d) the egos' GCN tokens, exactly: the first graph convolution runs on every agent
        (its embeddings feed the ego's), the second on the ego's row of the graph only."""
        a = adjacency(metres(batch.hist, batch), batch.hist_mask, self.cfg.radius_m)  # (B, H, N, N)
        x = agent_inputs(batch).permute(0, 2, 1, 3)  # (B, H, N, C), C = 5 input features
        h = self.gc2.rows(self.gc1(x, a), a[:, :, :1])  # (B, H, 1, d)
        if self.skip is not None:
            h = h + self.skip(x[:, :, :1])
        return pack_agents(h.permute(0, 2, 1, 3), batch.agent_mask[:, :1])  # (E, H, d)


DOMAIN_ALIGN = ("mean", "frames")
"""The values of :attr:`GCNTransformerConfig.domain_align`."""
