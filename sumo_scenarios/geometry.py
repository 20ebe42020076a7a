"""Readers for the NGSIM CAD lane geometry (``centerlines*.txt``, ``boundaries*.txt``) and the
figures the site descriptions take from it. Used to derive and check :mod:`sumo_scenarios.sites`;
the product itself never needs these files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

FT = 0.3048


def read_polylines(path: str | Path) -> dict[str, np.ndarray]:
    """name -> (K, 2) points in state-plane feet. Format: a header word, a count, then per line a
    kind word, a name, a point count and the ``x y`` pairs."""
    toks = Path(path).read_text().split()
    out: dict[str, np.ndarray] = {}
    i = 2
    while i < len(toks):
        name, k = toks[i + 1], int(toks[i + 2])
        i += 3
        out[name] = np.asarray(toks[i : i + 2 * k], float).reshape(k, 2)
        i += 2 * k
    return out


def lateral_offsets_m(centres: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """Mean distance of each named centre line from the first, metres, over the stretch where all
    are present (distance from each point of the first line to the nearest point of the other)."""
    ref = centres[names[0]]
    offs = []
    for n in names:
        other = centres[n]
        d = np.sqrt(((ref[:, None, :] - other[None, :, :]) ** 2).sum(-1)).min(axis=1)
        offs.append(np.median(d) * FT)
    return np.asarray(offs)
