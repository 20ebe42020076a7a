"""Models by name. Every model of the paper plus the constant-velocity floor; the studies and
checkpoints name models by these keys."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from model.base import Predictor
from model.cnn_lstm import CNNLSTM, CNNLSTMConfig
from model.const_vel import ConstantVelocity, ConstVelConfig
from model.gcn_transformer import GCNTransformer, GCNTransformerConfig
from model.grip import GRIP, GRIPConfig
from model.lstm import LSTMConfig, LSTMEncDec
from model.transformer import Transformer, TransformerConfig


@dataclass(frozen=True)
class Entry:
    title: str
    """Column name in the tables."""
    config: type
    build: Callable[[Any, int], Predictor]
    defaults: dict = dataclasses.field(default_factory=dict)


REGISTRY: dict[str, Entry] = {
    "const_vel": Entry("Constant velocity", ConstVelConfig, lambda c, f: ConstantVelocity(c, f)),
    "lstm": Entry("LSTM", LSTMConfig, lambda c, f: LSTMEncDec(c, f)),
    "grip": Entry("GRIP", GRIPConfig, lambda c, f: GRIP(c, f)),
    "cnn_lstm": Entry("CNN-LSTM", CNNLSTMConfig, lambda c, f: CNNLSTM(c, f)),
    "transformer": Entry("Transformer", TransformerConfig, lambda c, f: Transformer(c, f)),
    "gcn_transformer": Entry("GCN-Transformer", GCNTransformerConfig, lambda c, f: GCNTransformer(c, f)),
    "gcn_transformer_da": Entry("GCN-Transformer (DA)", GCNTransformerConfig, lambda c, f: GCNTransformer(c, f),
                                {"adversarial": True}),
}

# shrunken sizes for tests and --quick runs
TINY: dict[str, dict] = {
    "const_vel": {},
    "lstm": {"hidden": 32, "embed": 16},
    "grip": {"channels": 8, "blocks": 2, "hidden": 16, "gru_layers": 1},
    "cnn_lstm": {"enc_hidden": 16, "dec_hidden": 32, "embed": 16, "conv1": 8, "conv2": 4},
    "transformer": {"d_model": 32, "heads": 2, "d_ff": 32, "enc_layers": 1, "dec_layers": 1, "dropout": 0.0},
    "gcn_transformer": {"d_model": 32, "heads": 2, "d_ff": 32, "enc_layers": 1, "dec_layers": 1, "dropout": 0.0, "gcn_hidden": 8},
    "gcn_transformer_da": {"d_model": 32, "heads": 2, "d_ff": 32, "enc_layers": 1, "dec_layers": 1, "dropout": 0.0, "gcn_hidden": 8, "disc_hidden": 16},
}


STANDARD: dict[str, dict] = {name: {} for name in REGISTRY}
"""Sizes of the standard preset (``study sweep``, docs/models.md): the paper's where a cell's
training fits the preset's budget, else the widest measured size that does."""

def _widths(d: int, **extra) -> dict:
    return {"d_model": d, "d_ff": 4 * d, **extra}


LADDER: dict[str, dict[str, dict]] = {
    "const_vel": {"paper": {}},
    "lstm": {"paper": {}, "h64": {"hidden": 64, "embed": 32}},
    "grip": {"paper": {}, "c32": {"channels": 32, "hidden": 64}},
    "cnn_lstm": {"paper": {}},
    "transformer": {"paper": {}, "d128": _widths(128), "d64": _widths(64)},
    "gcn_transformer": {"paper": {}, "d256": _widths(256), "d128": _widths(128), "d64": _widths(64),
                        "d64-noskip": _widths(64, self_skip=False)},
    "gcn_transformer_da": {"paper": {}, "d256": _widths(256), "d128": _widths(128), "d64": _widths(64)},
}
"""Named sizes per model that ``study sweep`` measures (overrides of the paper config; the
Transformers keep the paper's 4 heads, layers and d_ff = 4 d_model)."""

STANDARD.update(transformer=LADDER["transformer"]["d64"],
                gcn_transformer=LADDER["gcn_transformer"]["d64"], gcn_transformer_da=LADDER["gcn_transformer_da"]["d64"])

SIZES: dict[str, dict[str, dict]] = {"paper": {name: {} for name in REGISTRY}, "standard": STANDARD, "tiny": TINY}
"""Named size sets: per model, the overrides of its paper config."""


ABSENT_MEANS: dict[str, dict] = {
    "gcn_transformer": {"self_skip": False},
    "gcn_transformer_da": {"self_skip": False},
}
"""Settings added to a model after files of it were stored, as a stored config that lacks them
was trained: a Graph Embedded Transformer checkpoint without ``self_skip`` has no self term."""


def stored_config(name: str, stored: dict):
    """The config of a model file's stored settings (:data:`ABSENT_MEANS` fills what it lacks)."""
    return make_config(name, {**ABSENT_MEANS.get(name, {}), **stored})


def make_config(name: str, overrides: dict | None = None):
    entry = _entry(name)
    fields = {f.name for f in dataclasses.fields(entry.config)}
    kw = {**entry.defaults, **(overrides or {})}
    bad = sorted(set(kw) - fields)
    if bad:
        raise ValueError(f"model {name!r} has no setting(s) {bad}; it has {sorted(fields)}")
    return entry.config(**kw)


def build(name: str, config=None, future: int = 25) -> Predictor:
    """A model by registry name, with its default (paper) config unless one is given."""
    entry = _entry(name)
    cfg = make_config(name) if config is None else config
    return entry.build(cfg, future)


def _entry(name: str) -> Entry:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; choose one of {sorted(REGISTRY)}") from None
