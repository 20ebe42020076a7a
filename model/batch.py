"""From :class:`gen.Scenes` to model tensors: ego-relative, normalised to [-1, 1], typed batches.

Positions are made relative to the ego's current position (agent 0, last history frame) and
divided per axis by a scale fitted on the training scenes, so inputs lie in [-1, 1] (clipped) as
in the paper. Predictions are turned back into metres with the same :class:`Normalizer`, which
every checkpoint carries.
"""

from __future__ import annotations

import dataclasses

from dataclasses import asdict, dataclass

import numpy as np
import torch

from gen.scenes import Scenes


FIT_CHUNK = 4096
"""Scenes per chunk of :meth:`Normalizer.fit` (its maxima do not depend on it)."""


@dataclass(frozen=True)
class Normalizer:
    """Per-axis scale of ego-relative positions, metres per unit."""

    scale_x_m: float = 15.0
    """Lateral scale, m."""
    scale_y_m: float = 200.0
    """Longitudinal scale, m."""
    step_x_m: float = 0.5
    """Largest lateral displacement per scene frame, m (scale of the velocity features)."""
    step_y_m: float = 8.0
    """Largest longitudinal displacement per scene frame, m."""

    @staticmethod
    def fit(scenes: Scenes) -> "Normalizer":
        """Largest ego-relative offset per axis over the observed positions of ``scenes``."""
        if len(scenes) == 0:
            return Normalizer()
        parts = []  # per chunk of scenes, the four maxima (float32, as over all at once): bounded memory
        for a in range(0, len(scenes), FIT_CHUNK):
            pos, m = scenes.pos[a : a + FIT_CHUNK], scenes.mask[a : a + FIT_CHUNK]
            rel = pos - pos[:, :1, scenes.history - 1 : scenes.history, :]  # (S, N, T, 2)
            both = m[:, :, 1:] & m[:, :, :-1]
            step = np.abs(np.diff(pos, axis=2))  # (S, N, T-1, 2) m per frame
            parts.append((np.abs(rel[..., 0][m]).max(initial=1.0), np.abs(rel[..., 1][m]).max(initial=1.0),
                          step[..., 0][both].max(initial=0.1), step[..., 1][both].max(initial=0.5)))
        ax, ay, sx, sy = (max(col) for col in zip(*parts))
        return Normalizer(float(np.ceil(ax)), float(np.ceil(ay)), float(np.ceil(sx * 10) / 10), float(np.ceil(sy * 10) / 10))

    def scale(self, device=None) -> torch.Tensor:
        return torch.tensor([self.scale_x_m, self.scale_y_m], dtype=torch.float32, device=device)

    def step(self, device=None) -> torch.Tensor:
        return torch.tensor([self.step_x_m, self.step_y_m], dtype=torch.float32, device=device)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Batch:
    """A batch of scenes as tensors. Units: normalised ego-relative positions unless noted."""

    hist: torch.Tensor
    """(B, N, H, 2) history positions, zero where masked."""
    hist_mask: torch.Tensor
    """(B, N, H) bool."""
    fut: torch.Tensor
    """(B, N, F, 2) future positions (targets), zero where masked."""
    fut_mask: torch.Tensor
    """(B, N, F) bool."""
    origin_m: torch.Tensor
    """(B, 2) ego's current position in section coordinates, metres."""
    domain: torch.Tensor
    """(B,) float: 0 source, 1 target."""
    labelled: torch.Tensor
    """(B,) bool: the scene's future may be used for the regression loss."""
    scale_m: torch.Tensor
    """(2,) metres per normalised position unit (x, y), from the :class:`Normalizer`."""
    step_m: torch.Tensor
    """(2,) metres per normalised step unit (the velocity features and the correction heads)."""

    @property
    def agent_mask(self) -> torch.Tensor:
        """(B, N) bool: agents observed at the current frame; these are predicted and scored."""
        return self.hist_mask[:, :, -1]

    @property
    def target_mask(self) -> torch.Tensor:
        """(B, N, F) bool: future frames that are scored (agent present now and then)."""
        return self.fut_mask & self.agent_mask[:, :, None]

    def first_agent(self) -> "Batch":
        """The same scenes holding their ego (agent 0) only."""
        return dataclasses.replace(self, hist=self.hist[:, :1], hist_mask=self.hist_mask[:, :1],
                                   fut=self.fut[:, :1], fut_mask=self.fut_mask[:, :1])

    def to(self, device) -> "Batch":
        return Batch(**{k: v.to(device, non_blocking=True) for k, v in self.__dict__.items()})

    def __len__(self) -> int:
        return int(self.hist.shape[0])


def make_batch(scenes: Scenes, norm: Normalizer, domain: np.ndarray | None = None,
               labelled: np.ndarray | None = None) -> Batch:
    """All of ``scenes`` as one :class:`Batch` (index a :class:`Scenes` first to batch a part)."""
    H = scenes.history
    origin = scenes.pos[:, 0, H - 1, :]  # (B, 2) m
    rel = scenes.pos - origin[:, None, None, :]  # one new float32 array, then in place
    rel /= np.array([norm.scale_x_m, norm.scale_y_m], np.float32)
    rel *= scenes.mask[..., None]
    hist = np.clip(rel[:, :, :H], -1.0, 1.0)  # inputs in [-1, 1]; targets are left unclipped
    B = len(scenes)
    dom = np.zeros(B, np.float32) if domain is None else np.asarray(domain, np.float32)
    lab = np.ones(B, bool) if labelled is None else np.asarray(labelled, bool)
    return Batch(
        hist=torch.from_numpy(np.ascontiguousarray(hist)),
        hist_mask=torch.from_numpy(np.ascontiguousarray(scenes.mask[:, :, :H])),
        fut=torch.from_numpy(np.ascontiguousarray(rel[:, :, H:])),
        fut_mask=torch.from_numpy(np.ascontiguousarray(scenes.mask[:, :, H:])),
        origin_m=torch.from_numpy(origin.astype(np.float32)),
        domain=torch.from_numpy(dom),
        labelled=torch.from_numpy(lab),
        scale_m=norm.scale(),
        step_m=norm.step(),
    )


def to_metres(pred: torch.Tensor, batch: Batch, norm: Normalizer) -> torch.Tensor:
    """(B, N, F, 2) normalised ego-relative predictions -> section coordinates, metres."""
    return pred * norm.scale(pred.device) + batch.origin_m[:, None, None, :]
