"""Blocks shared by the models: masked graph convolution, attention with a decoding cache,
Transformer encoder/decoder layers, gradient reversal, agent packing."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


# ---------------------------------------------------------------- agents


def pack_agents(x: torch.Tensor, agent_mask: torch.Tensor) -> torch.Tensor:
    """(B, N, ...) -> (M, ...): only the real agents, so padding costs no arithmetic."""
    return x[agent_mask]


def unpack_agents(y: torch.Tensor, agent_mask: torch.Tensor) -> torch.Tensor:
    """(M, ...) -> (B, N, ...) with zeros for padding agents."""
    out = y.new_zeros(agent_mask.shape + y.shape[1:])
    out[agent_mask] = y
    return out


def adjacency(pos: torch.Tensor, mask: torch.Tensor, radius: float) -> torch.Tensor:
    """Symmetric-normalised adjacency D^-1/2 (A + I) D^-1/2 per scene and frame.

    pos (B, N, T, 2) in the units of ``radius``; mask (B, N, T). Agents are linked when both are
    observed and within ``radius``; masked agents have no links at all (not even a self loop), so
    their values cannot reach real agents. Returns (B, T, N, N).
    """
    p = pos.permute(0, 2, 1, 3)  # (B, T, N, 2)
    m = mask.permute(0, 2, 1).float()  # (B, T, N)
    d = torch.cdist(p, p)  # (B, T, N, N)
    a = (d <= radius).float() * m[..., :, None] * m[..., None, :]
    deg = a.sum(-1).clamp(min=1.0)
    inv = deg.rsqrt()
    return a * inv[..., :, None] * inv[..., None, :]


class GraphConv(nn.Module):
    """One graph convolution: H' = act(Â H W + b), node features (B, T, N, C)."""

    def __init__(self, c_in: int, c_out: int, act: bool = True):
        super().__init__()
        self.lin = nn.Linear(c_in, c_out)
        self.act = act

    def forward(self, h: torch.Tensor, a_hat: torch.Tensor) -> torch.Tensor:
        h = torch.matmul(a_hat, self.lin(h))  # (B, T, N, C)
        return F.relu(h) if self.act else h

    def rows(self, h: torch.Tensor, a_rows: torch.Tensor) -> torch.Tensor:
        """The outputs of some nodes only: ``a_rows`` (B, T, R, N) rows of Â. Â (H W + b) =
        (Â H) W + (Â 1) b, so the neighbours are summed before the (wide) projection."""
        y = F.linear(torch.matmul(a_rows, h), self.lin.weight) + a_rows.sum(-1, keepdim=True) * self.lin.bias
        return F.relu(y) if self.act else y


# ---------------------------------------------------------------- attention


def sinusoid(length: int, d: int, device=None) -> torch.Tensor:
    """(length, d) sinusoidal positional encoding."""
    pos = torch.arange(length, device=device, dtype=torch.float32)[:, None]
    i = torch.arange(0, d, 2, device=device, dtype=torch.float32)
    ang = pos / torch.pow(10000.0, i / d)
    pe = torch.zeros(length, d, device=device)
    pe[:, 0::2] = torch.sin(ang)
    pe[:, 1::2] = torch.cos(ang)
    return pe


class Attention(nn.Module):
    """Multi-head attention on (M, L, d) via ``scaled_dot_product_attention``.

    Self-attention may keep a key/value cache (``cache`` dict) so incremental decoding computes
    each new token once instead of re-running the prefix.
    """

    def __init__(self, d: int, heads: int, dropout: float = 0.0):
        super().__init__()
        assert d % heads == 0, "d_model must divide by the number of heads"
        self.h, self.dk = heads, d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.o = nn.Linear(d, d)
        self.dropout = dropout

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        M, L, _ = x.shape
        return x.view(M, L, self.h, self.dk).transpose(1, 2)  # (M, h, L, dk)

    def forward(self, x: torch.Tensor, mem: torch.Tensor | None = None, causal: bool = False,
                cache: dict | None = None) -> torch.Tensor:
        src = x if mem is None else mem
        q = self._split(self.q(x))
        if cache is not None and mem is not None and "k" in cache:
            k, v = cache["k"], cache["v"]  # cross-attention: memory projected once
        else:
            k, v = self.kv(src).chunk(2, dim=-1)
            k, v = self._split(k), self._split(v)
            if cache is not None:
                if mem is None and "k" in cache:
                    k = torch.cat([cache["k"], k], dim=2)
                    v = torch.cat([cache["v"], v], dim=2)
                cache["k"], cache["v"] = k, v
        is_causal = causal and cache is None and x.shape[1] > 1
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0,
                                           is_causal=is_causal)  # (M, h, L, dk)
        M, _, L, _ = y.shape
        return self.o(y.transpose(1, 2).reshape(M, L, self.h * self.dk))


class FeedForward(nn.Module):
    """Linear -> ReLU -> Linear. Dropout is applied by the caller on the d-wide output (as in
    nanoGPT), not on the 2048-wide hidden layer: there it cost more CPU time than the matmuls."""

    def __init__(self, d: int, d_ff: int, dropout: float):
        super().__init__()
        self.l1, self.l2 = nn.Linear(d, d_ff), nn.Linear(d_ff, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        x2 = x.reshape(-1, shape[-1])  # (M*L, d): plain 2-D GEMMs, no reshape copies in backward
        h = F.relu(F.linear(x2, self.l1.weight, self.l1.bias), inplace=True)  # (M*L, d_ff)
        return F.linear(h, self.l2.weight, self.l2.bias).view(shape)


class EncoderLayer(nn.Module):
    """Post-norm Transformer encoder layer (Vaswani et al.)."""

    def __init__(self, d: int, heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.att = Attention(d, heads, dropout)
        self.ff = FeedForward(d, d_ff, dropout)
        self.n1, self.n2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (M, L, d)
        x = self.n1(x + self.drop(self.att(x)))
        return self.n2(x + self.drop(self.ff(x)))


class DecoderLayer(nn.Module):
    """Post-norm decoder layer: causal self-attention, cross-attention to the encoder memory, FF."""

    def __init__(self, d: int, heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.self_att = Attention(d, heads, dropout)
        self.cross = Attention(d, heads, dropout)
        self.ff = FeedForward(d, d_ff, dropout)
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mem: torch.Tensor, cache: dict | None = None) -> torch.Tensor:
        sc = None if cache is None else cache.setdefault("self", {})
        cc = None if cache is None else cache.setdefault("cross", {})
        x = self.n1(x + self.drop(self.self_att(x, causal=True, cache=sc)))
        x = self.n2(x + self.drop(self.cross(x, mem=mem, cache=cc)))
        return self.n3(x + self.drop(self.ff(x)))


class Seq2SeqTransformer(nn.Module):
    """Encoder-decoder over per-agent token sequences (M, L, d).

    Training: the decoder reads the last observed position followed by the right-shifted future
    (teacher forcing) in one causal pass. Inference: the 25 frames are decoded one at a time, each
    step feeding back its own prediction, with cached keys and values.
    """

    def __init__(self, d: int, heads: int, d_ff: int, n_enc: int, n_dec: int, dropout: float, max_len: int = 64):
        super().__init__()
        self.enc = nn.ModuleList(EncoderLayer(d, heads, d_ff, dropout) for _ in range(n_enc))
        self.dec = nn.ModuleList(DecoderLayer(d, heads, d_ff, dropout) for _ in range(n_dec))
        self.in_dec = nn.Linear(4, d)  # previous position and its step (in step units)
        self.out = nn.Linear(d, 2)
        self.register_buffer("pe", sinusoid(max_len, d), persistent=False)
        self.d = d

    def zero_output(self) -> None:
        """Zero the correction head (call after any re-initialisation)."""
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def encode(self, tokens: torch.Tensor) -> torch.Tensor:
        x = tokens + self.pe[: tokens.shape[1]]
        for layer in self.enc:
            x = layer(x)
        return x  # (M, H, d) latent

    def decode_teacher(self, mem: torch.Tensor, last: torch.Tensor, vel: torch.Tensor, fut: torch.Tensor,
                       ratio: torch.Tensor) -> torch.Tensor:
        """last, vel (M, 2), fut (M, F, 2) -> predictions (M, F, 2); ``ratio`` (2,) turns the
        correction head's step units into position units."""
        inp = torch.cat([last[:, None], fut[:, :-1]], dim=1)  # (M, F, 2) right-shifted targets
        before = torch.cat([(last - vel)[:, None], inp[:, :-1]], dim=1)
        x = self.in_dec(torch.cat([inp, ((inp - before) / ratio).clamp(-2, 2)], -1)) + self.pe[: inp.shape[1]]
        for layer in self.dec:
            x = layer(x, mem)
        return inp + vel[:, None] + self.out(x) * ratio  # step from its own position: velocity + correction

    def decode_iterative(self, mem: torch.Tensor, last: torch.Tensor, vel: torch.Tensor, steps: int,
                         ratio: torch.Tensor) -> torch.Tensor:
        caches = [dict() for _ in self.dec]
        prev, before, outs = last, last - vel, []
        for t in range(steps):
            tok = torch.cat([prev, ((prev - before) / ratio).clamp(-2, 2)], -1)[:, None]  # (M, 1, 4)
            x = self.in_dec(tok) + self.pe[t : t + 1]  # (M, 1, d)
            before = prev
            for layer, c in zip(self.dec, caches):
                x = layer(x, mem, cache=c)
            prev = prev + vel + self.out(x[:, 0]) * ratio  # (M, 2)
            outs.append(prev)
        return torch.stack(outs, dim=1)  # (M, F, 2)


# ---------------------------------------------------------------- domain adaptation


class _GradReverse(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, lam):
        ctx.lam = lam
        return x.view_as(x)

    @staticmethod
    def backward(ctx, g):
        return -ctx.lam * g, None


def grad_reverse(x: torch.Tensor, lam: float) -> torch.Tensor:
    """Identity forward; gradient multiplied by ``-lam`` backward (Ganin and Lempitsky, 2015)."""
    return _GradReverse.apply(x, float(lam))


class DomainClassifier(nn.Module):
    """MLP on a latent vector -> one domain logit (target = 1)."""

    def __init__(self, d: int, hidden: int = 128):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z).squeeze(-1)


def init_weights(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight, gain=1.0 / math.sqrt(2.0))
            if m.bias is not None:
                nn.init.zeros_(m.bias)
