"""Leak-free splits, per-vehicle labels and the leak check of the studies.

The rule, per domain:

- **Simulated** domains: training, validation and test scenes come from different simulation seeds
  (independent runs of the same period), so no simulated vehicle is in two of them.
- **Real** domains: contiguous time blocks of each recorded period, by the scenes' current frame:
  the last ``test_fraction`` of the period's time is the test block, the last ``val_fraction`` of
  what precedes it the validation block, the rest training; consecutive blocks are separated by a
  guard of one whole window (history + future, 8 s), so no frame of a test window is a frame of any
  training or validation window.

:func:`leak_share` checks the result on the scenes themselves: the share of test windows one of
whose predicted (vehicle, frame) positions appears anywhere in a training or validation scene
(as ego or neighbour, history or future). The studies print it; it must be 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gen.scenes import Scenes
from gen.table import FRAME_DT_S


@dataclass
class DomainSplit:
    """One domain's scenes, split three ways."""

    role: str
    """``source`` or ``target`` (the study's domains; ``augment`` for simulated extra source)."""
    label: str
    """Human-readable name of the domain, e.g. ``I-80 4:00-4:15 pm``."""
    provenance: str
    """``sumo (simulated)`` or ``ngsim (real)``: what the scenes are."""
    rule: str
    """How the split was made, in words (for the tables)."""
    train: Scenes
    val: Scenes
    test: Scenes


def guard_frames(scenes: Scenes) -> int:
    """10 Hz frames between the last current frame of one block and the first of the next: one
    whole window, so the two blocks' windows share no frame."""
    step = int(round(scenes.dt_s / FRAME_DT_S))
    return scenes.pos.shape[2] * step  # (H + F) scene steps, in 10 Hz frames


def time_blocks(scenes: Scenes, test_fraction: float, val_fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (train, val, test) of contiguous time blocks per recorded period (see module doc).

    Within each (source, location, period, seed) the span of current frames [f0, f1] is cut at
    ``t = f1 - test_fraction (f1 - f0)``: test is ``frame >= t``; validation is the last
    ``val_fraction`` of ``[f0, t - guard)``; training the rest, ``guard`` before validation."""
    if not (0 < test_fraction < 1 and 0 <= val_fraction < 1):
        raise ValueError("test_fraction must be in (0, 1) and val_fraction in [0, 1)")
    g = guard_frames(scenes)
    groups = _domain_ids(scenes, {})
    role = np.full(len(scenes), -1, np.int8)  # 0 train, 1 val, 2 test, -1 in a guard
    for d in np.unique(groups):
        sel = groups == d
        f = scenes.frame[sel].astype(np.int64)
        f0, f1 = int(f.min()), int(f.max())
        t_test = f1 - test_fraction * (f1 - f0)
        end_tv = t_test - g  # train + val: frame < end_tv
        t_val = end_tv - val_fraction * (end_tv - f0)
        r = np.full(len(f), -1, np.int8)
        r[f >= t_test] = 2
        if val_fraction > 0:
            r[(f >= t_val) & (f < end_tv)] = 1
            r[f < t_val - g] = 0
        else:
            r[f < end_tv] = 0
        role[sel] = r
    return np.flatnonzero(role == 0), np.flatnonzero(role == 1), np.flatnonzero(role == 2)


def _domain_ids(scenes: Scenes, table: dict) -> np.ndarray:
    """(S,) int id of each scene's (source, location, period, seed), shared through ``table``."""
    keys = [f"{s}/{l}/{p}/{k}" for s, l, p, k in zip(scenes.source, scenes.location, scenes.period, scenes.seed)]
    return np.array([table.setdefault(k, len(table)) for k in keys], np.int64)


def _keys(dom: np.ndarray, vid: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """One int64 per (domain, vehicle, 10 Hz frame)."""
    if (vid >= 2**24).any() or (frame >= 2**24).any() or (frame < 0).any():
        raise ValueError("vehicle id or frame out of the leak check's key range")
    return (dom.astype(np.int64) << 48) | (vid.astype(np.int64) << 24) | frame.astype(np.int64)


def _frames(scenes: Scenes) -> np.ndarray:
    """(S, T) 10 Hz frame of every window step."""
    step = int(round(scenes.dt_s / FRAME_DT_S))
    t = np.arange(scenes.pos.shape[2]) - (scenes.history - 1)
    return scenes.frame[:, None].astype(np.int64) + t[None, :] * step


@dataclass(frozen=True)
class SeenVehicles:
    """Sorted unique (domain, vehicle, frame) keys of every observed position of some scenes, and
    the domain ids they were keyed with: what :func:`leak_share` compares with."""

    keys: np.ndarray
    domains: dict


def seen_vehicle_frames(seen: list[Scenes]) -> SeenVehicles:
    """The keys :func:`leak_share` checks test windows against (compute once for several test sets)."""
    table: dict = {}
    seen_keys = []
    for s in seen:
        if s is None or len(s) == 0:
            continue
        dom = _domain_ids(s, table)
        fr = _frames(s)  # (S, T)
        m = s.mask  # (S, N, T)
        ii, nn, tt = np.nonzero(m)
        seen_keys.append(np.unique(_keys(dom[ii], s.agent_id[ii, nn], fr[ii, tt])))
    return SeenVehicles(np.unique(np.concatenate(seen_keys)) if seen_keys else np.zeros(0, np.int64), table)


def leak_share(test: Scenes, seen: list[Scenes] | None = None, seen_vehicles: SeenVehicles | None = None) -> dict:
    """How much of ``test`` was seen in ``seen`` (training and validation scenes, every role;
    or their :func:`seen_vehicle_frames`).

    ``windows``: share of test windows (egos) with at least one predicted (vehicle, frame) that
    is an observed position of any agent of any scene in ``seen``; ``positions``: the same share
    over the predicted positions. Both must be 0 for a leak-free split."""
    if seen is not None and seen_vehicles is not None:
        raise ValueError("leak_share: give the seen scenes or their seen_vehicle_frames, not both")
    sv = seen_vehicle_frames(seen or []) if seen_vehicles is None else seen_vehicles
    table = dict(sv.domains)  # the test's own domains are added to a copy
    n = len(test)
    if n == 0:
        return {"windows": 0.0, "positions": 0.0, "test_windows": 0}
    dom = _domain_ids(test, table)
    fm = test.fut_mask[:, 0]  # (S, F) the ego's predicted frames
    fr = _frames(test)[:, test.history:]
    ii, tt = np.nonzero(fm)
    if len(sv.keys) == 0 or len(ii) == 0:
        return {"windows": 0.0, "positions": 0.0, "test_windows": n}
    hit = np.isin(_keys(dom[ii], test.agent_id[ii, 0], fr[ii, tt]), sv.keys, assume_unique=False)
    per_window = np.zeros(n, bool)
    per_window[ii[hit]] = True
    return {"windows": float(per_window.mean()), "positions": float(hit.mean()), "test_windows": n}


def vehicle_keys(scenes: Scenes) -> np.ndarray:
    """(S,) str key of each scene's ego vehicle: source/location/period/seed/id."""
    return np.array([f"{s}/{l}/{p}/{k}/{v}" for s, l, p, k, v in
                     zip(scenes.source, scenes.location, scenes.period, scenes.seed, scenes.agent_id[:, 0])])


def labelled_vehicles(parts: list[Scenes], fraction: float, seed: int) -> set[str]:
    """A share ``fraction`` of the distinct ego vehicles of ``parts`` (chosen with ``seed``):
    the target vehicles whose futures may be used."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"labelled fraction {fraction} is outside [0, 1]")
    keys = np.unique(np.concatenate([vehicle_keys(p) for p in parts if p is not None and len(p)] or [np.zeros(0, str)]))
    rng = np.random.default_rng([seed, 7919])
    k = int(round(fraction * len(keys)))
    return set(keys[rng.permutation(len(keys))[:k]].tolist())


def mask_unlabelled(scenes: Scenes, labelled: set[str]) -> tuple[Scenes, np.ndarray]:
    """(scenes, ego_labelled (S,) bool): every unlabelled vehicle's future is masked (and zeroed)
    in every scene that holds it, as ego or neighbour; the histories stay (they are inputs)."""
    if len(scenes) == 0:
        return scenes, np.zeros(0, bool)
    table: dict = {}
    dom = _domain_ids(scenes, table)  # (S,) run of each scene
    want = []  # the labelled vehicles as (run, id) keys of this table; other runs' keys do not occur
    for key in labelled:
        run, _, vid = key.rpartition("/")
        if run in table:
            want.append((table[run] << 32) | int(vid))
    agent = (dom[:, None] << 32) | scenes.agent_id.astype(np.int64)  # (S, N)
    lab = np.isin(agent, np.array(want, np.int64)) & (scenes.agent_id > 0)  # (S, N)
    out = scenes.subset(np.arange(len(scenes)))  # fancy indexing: its own copies
    H = scenes.history
    out.mask[:, :, H:] &= lab[:, :, None]
    out.pos[:, :, H:] *= out.mask[:, :, H:, None]
    return out, lab[:, 0].copy()


def _position_keys(frames: np.ndarray, xy: np.ndarray, tol_m: float) -> np.ndarray:
    off = 1 << 19  # lateral offsets may be slightly negative
    q = np.round(xy / tol_m).astype(np.int64) + off  # (..., 2) in units of tol_m
    q = np.clip(q, 0, (1 << 20) - 1)
    return (frames.astype(np.int64) << 40) | (q[..., 0] << 20) | q[..., 1]


def seen_positions(seen: list[Scenes], tol_m: float = 0.01) -> np.ndarray:
    """Sorted unique (frame, position rounded to ``tol_m``) keys of every observed position of
    ``seen``: what :func:`duplicate_share` compares with (compute once for several test sets)."""
    parts = []
    for s in seen:
        if s is None or len(s) == 0:
            continue
        ii, nn, tt = np.nonzero(s.mask)
        parts.append(np.unique(_position_keys(_frames(s)[ii, tt], s.pos[ii, nn, tt].astype(np.float64), tol_m)))
    return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)


def duplicate_share(test: Scenes, seen: list[Scenes] | None = None, tol_m: float = 0.01, min_travel_m: float = 0.5,
                    seen_keys: np.ndarray | None = None) -> float:
    """Share of test windows whose whole predicted future (every future frame of the ego) repeats
    observed positions of ``seen`` at the same frames, within ``tol_m`` (positions rounded to it),
    whatever the vehicles' ids or runs. :func:`leak_share` keys vehicles by run, so two runs that
    were not independent (the same seed under two names, a copied table) would pass it; they
    fail here. Independent runs of moving traffic give 0: 25 chance coincidences in a row do not
    happen. A vehicle standing still for the whole future (travelling less than ``min_travel_m``)
    is not tested: independent runs do stop vehicles at the same physical point (the end of an
    acceleration lane) at the same time, and a copy cannot be told from that."""
    if len(test) == 0:
        return 0.0
    allseen = seen_positions(seen or [], tol_m) if seen_keys is None else seen_keys
    if len(allseen) == 0:
        return 0.0
    fm = test.fut_mask[:, 0]
    ii, tt = np.nonzero(fm)
    hit = np.isin(_position_keys(_frames(test)[:, test.history:][ii, tt], test.fut_pos[ii, 0, tt].astype(np.float64), tol_m),
                  allseen)
    miss = np.zeros(len(test), bool)
    miss[ii[~hit]] = True
    has = fm.any(axis=1)
    first = np.argmax(fm, axis=1)
    last = fm.shape[1] - 1 - np.argmax(fm[:, ::-1], axis=1)
    rows = np.arange(len(test))
    travel = np.linalg.norm(test.fut_pos[rows, 0, last] - test.fut_pos[rows, 0, first], axis=-1)
    return float((has & ~miss & (travel >= min_travel_m)).mean())
