"""The results store: each finished cell's small files in a directory committed in the repository,
so results outlive the machine that trained them.

A stored run mirrors a study run's directory without its checkpoints, per-window errors and data
cache: ``tables.json`` and, per cell, ``cells/<setting>/<model>/<lab>seed<k>-<key hash>/`` with
``result.json`` (its key inside), ``curve.csv`` and ``<part>_sums.npz`` (the squared errors summed
per vehicle and minute at the horizon frames, :class:`study.paired.ErrorSums`: what the tables and
intervals read). From it ``study results <store run> --out docs/results.md`` renders the page on a
fresh clone, the same bytes as from the run (the tables always read the sums), and a study given
``--store`` on a new machine copies its finished cells in instead of rerunning them. A cell is
found again only under the same key (:func:`study.cells.same_key`): a cell trained under another
recipe, protocol version or data has another key, so it is never reused.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from gen.output import write_text_atomic
from study.cells import same_key

STORED = ("result.json", "curve.csv", "source_test_sums.npz", "target_test_sums.npz")
"""The files of a stored cell (never its checkpoint or per-window errors)."""


def store_cell(d: Path, into: Path) -> None:
    """Copy the small files of the finished cell ``d`` into ``into`` (missing ones skipped: a
    cell without a curve, constant velocity's)."""
    into.mkdir(parents=True, exist_ok=True)
    for name in STORED:
        if (d / name).is_file():
            shutil.copyfile(d / name, into / name)


def stored_dir(store: Path, out: Path, d: Path) -> Path:
    """Where the cell directory ``d`` of the run ``out`` lies in the store ``store``: its path under
    ``out``, under ``store``."""
    return Path(store) / Path(d).resolve().relative_to(Path(out).resolve())


def keep_cell(store: Path, out: Path, d: Path, replace: bool = True) -> None:
    """Store the finished cell ``d`` of the run ``out`` in ``store`` (:func:`stored_dir`); with
    ``replace`` False only where the store lacks it."""
    into = stored_dir(store, out, d)
    if replace or not (into / "result.json").is_file():
        store_cell(d, into)


def store_run(run: Path, store: Path) -> Path:
    """Write the finished study run ``run`` (its ``tables.json`` and every cell it lists) into the
    store directory ``store``; returns it."""
    js = json.loads((run / "tables.json").read_text())
    for rel in js["cells"]:
        if Path(rel).is_absolute():
            raise ValueError(f"{run}: cell {rel} lies outside the run; only a run's own cells can be stored")
        store_cell(run / rel, store / rel)
    write_text_atomic(store / "tables.json", (run / "tables.json").read_text())
    return store


def restore_cell(store: Path, out: Path, d: Path, key: dict) -> bool:
    """Copy the stored cell of ``d`` (the same path under ``store`` as under ``out``) into ``d``
    where ``d`` has no result and the stored one holds ``key``; returns whether it did."""
    if (d / "result.json").is_file():
        return False
    src = stored_dir(store, out, d)
    f = src / "result.json"
    if not f.is_file() or not same_key(json.loads(f.read_text()).get("key"), key):
        return False
    store_cell(src, d)
    return True
