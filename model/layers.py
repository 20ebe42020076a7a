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
    """One graph convolution: H' = act(Â H W + b), node features (B, T, N, C).

    Â (H W + b) = (Â H) W + (Â 1) b, so the neighbours are summed on whichever side of the
    projection is narrower: a first layer reading 5 input features sums those (a batched matmul on 5
    channels, with no gradient to carry back to the inputs) rather than its 64-wide outputs."""

    def __init__(self, c_in: int, c_out: int, act: bool = True):
        super().__init__()
        self.lin = nn.Linear(c_in, c_out)
        self.act = act

    def forward(self, h: torch.Tensor, a_hat: torch.Tensor) -> torch.Tensor:
        if h.shape[-1] < self.lin.out_features:
            return self.rows(h, a_hat)
        h = torch.matmul(a_hat, self.lin(h))  # (B, T, N, C)
        return F.relu(h) if self.act else h

    def rows(self, h: torch.Tensor, a_rows: torch.Tensor) -> torch.Tensor:
        """The outputs of some nodes only: ``a_rows`` (B, T, R, N) rows of Â; neighbours are summed
        before the projection. One row (an ego's) is summed as a broadcast product: a batched matmul
        of B x T one-row products, and its backward of outer products, cost more on a CPU."""
        if a_rows.shape[-2] == 1:
            s = (a_rows.transpose(-1, -2) * h).sum(-2, keepdim=True)  # (B, T, 1, C)
        else:
            s = torch.matmul(a_rows, h)  # (B, T, R, C)
        deg = a_rows.sum(-1, keepdim=True)  # (B, T, R, 1): Â 1
        # [Â H, Â 1] [W, b]^T in one GEMM: no full-size product and sum for the bias term
        y = F.linear(torch.cat([s, deg], -1), torch.cat([self.lin.weight, self.lin.bias[:, None]], 1))
        return F.relu(y, inplace=True) if self.act else y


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

    Incremental decoding passes one token at a time with a ``cache`` dict (:meth:`_step`):
    self-attention keeps the keys and values of the tokens so far, cross-attention the projected
    memory, so each new token is computed once instead of re-running the prefix.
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
        if cache is not None and x.shape[1] == 1:
            return self._step(x, mem, cache)
        src = x if mem is None else mem
        q = self._split(self.q(x))
        k, v = self.kv(src).chunk(2, dim=-1)
        k, v = self._split(k), self._split(v)
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0,
                                           is_causal=causal and x.shape[1] > 1)  # (M, h, L, dk)
        M, _, L, _ = y.shape
        return self.o(y.transpose(1, 2).reshape(M, L, self.h * self.dk))

    def _step(self, x: torch.Tensor, mem: torch.Tensor | None, cache: dict) -> torch.Tensor:
        """One decoding token x (M, 1, d) against the cache: a query of one row is a broadcast
        product and a sum (on a CPU a batched matmul of M x h one-row products, and its backward,
        cost several times more), with keys and values kept (M, t, h, dk) so nothing is transposed.
        Cross-attention (``mem`` given) projects the memory once; self-attention appends the token."""
        M, d = x.shape[0], self.h * self.dk
        if "w_q" not in cache:  # once per decoding: the query weights scaled by 1/sqrt(dk), so the
            # scores need no scaling step; for self-attention joined with the key and value weights
            s = self.dk ** -0.5
            w, b = self.q.weight * s, self.q.bias * s
            if mem is None:
                w, b = torch.cat([w, self.kv.weight]), torch.cat([b, self.kv.bias])
            cache["w_q"], cache["b_q"] = w, b
        if mem is None:  # self-attention: query, key and value of the token in one GEMM
            q, k, v = F.linear(x, cache["w_q"], cache["b_q"]).split(d, -1)  # (M, 1, d) each
            k, v = k.view(M, 1, self.h, self.dk), v.view(M, 1, self.h, self.dk)
            if "k" in cache:
                k, v = torch.cat([cache["k"], k], 1), torch.cat([cache["v"], v], 1)  # (M, t, h, dk)
            cache["k"], cache["v"] = k, v
        else:
            q = F.linear(x, cache["w_q"], cache["b_q"])
            if "k" not in cache:  # cross-attention: the memory projected once
                k, v = self.kv(mem).split(d, -1)
                cache["k"] = k.reshape(M, mem.shape[1], self.h, self.dk).contiguous()  # (M, L, h, dk)
                cache["v"] = v.reshape(M, mem.shape[1], self.h, self.dk).contiguous()
            k, v = cache["k"], cache["v"]
        q = q.view(M, 1, self.h, self.dk)  # (M, 1, h, dk)
        w = torch.softmax((q * k).sum(-1), dim=1)  # (M, t, h)
        if "drop" in cache:  # the decoding's dropout mask of this step (:class:`DecodeDropout`)
            w = w * cache.pop("drop")
        elif self.training and self.dropout > 0:
            w = F.dropout(w, self.dropout)
        y = (w[..., None] * v).sum(1)  # (M, h, dk)
        return self.o(y.reshape(M, 1, self.h * self.dk))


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
        masks = None if cache is None else cache.get("dropout")
        if masks is None:
            x = self.n1(x + self.drop(self.self_att(x, causal=True, cache=sc)))
            x = self.n2(x + self.drop(self.cross(x, mem=mem, cache=cc)))
            return self.n3(x + self.drop(self.ff(x)))
        t = cache["t"] = cache.get("t", -1) + 1  # the decoding step
        sc["drop"], cc["drop"] = masks.self_w[t, :, : t + 1], masks.cross_w[t]
        r = masks.resid[t]  # (3, M, 1, d); x + branch * mask in one kernel
        x = self.n1(torch.addcmul(x, self.self_att(x, causal=True, cache=sc), r[0]))
        x = self.n2(torch.addcmul(x, self.cross(x, mem=mem, cache=cc), r[1]))
        return self.n3(torch.addcmul(x, self.ff(x), r[2]))


class DecodeDropout:
    """A decoding's dropout masks for one decoder layer, drawn at once for all its steps: three
    draws per layer instead of five per layer and step (the residual branches' and both attentions'
    weights), each mask already scaled by 1 / (1 - p) as ``F.dropout`` scales. Same distribution as
    per-step ``F.dropout``; another random stream."""

    def __init__(self, p: float, steps: int, M: int, d: int, mem_len: int, heads: int, device):
        def draw(*shape):
            return torch.empty(shape, device=device).bernoulli_(1 - p).div_(1 - p)

        self.resid = draw(steps, 3, M, 1, d)  # (steps, 3, M, 1, d)
        self.self_w = draw(steps, M, steps, heads)  # step t uses [t, :, : t + 1]: (M, t + 1, h)
        self.cross_w = draw(steps, M, mem_len, heads)  # (steps, M, L, h)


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
        for layer, c in zip(self.dec, caches):
            if layer.training and layer.drop.p > 0:
                c["dropout"] = DecodeDropout(layer.drop.p, steps, mem.shape[0], self.d, mem.shape[1],
                                             layer.self_att.h, mem.device)
        prev, before, outs = last, last - vel, []
        for t in range(steps):
            tok = torch.cat([prev, ((prev - before) / ratio).clamp(-2, 2)], -1)[:, None]  # (M, 1, 4)
            x = self.in_dec(tok) + self.pe[t : t + 1]  # (M, 1, d)
            before = prev
            for layer, c in zip(self.dec, caches):
                x = layer(x, mem, cache=c)
            prev = torch.addcmul(prev + vel, self.out(x[:, 0]), ratio)  # (M, 2): velocity + correction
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
