"""Models shipped inside the package (``study/models/``): trained study cells turned into small
weights-only files with a model card, and the default model of each site for ``study live``.

``study ship CELL_DIR --name NAME [--default-for SITE] [--ngsim FILE]`` takes a finished cell of
a study run, keeps its best weights (stored in bf16: half the bytes; the model runs in fp32 from
them), its normaliser, configs and data description, and writes

- ``study/models/NAME.pt``: a :class:`model.checkpoint.Checkpoint` without optimiser or trainer
  state (loads with ``weights_only=True``: no code runs);
- ``study/models/NAME.md``: the model card (training command, data, the cell's test figures,
  the shipped weights' figures on the real test block of the user-given NGSIM file, date);
- ``study/models/index.json``: name -> card values, and site -> default model.

The figures on the real test block are computed from the shipped file itself, so a test can
reload it and reproduce them.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from pathlib import Path

from gen.inputs import InputError, read_json
from gen.output import OutputError, claim, written_in_order

MODELS_DIR = Path(__file__).parent / "models"
MAX_BYTES = 10 * 1024 * 1024


TOOL = "study ship"


def index(models_dir: Path | None = None) -> dict:
    f = (models_dir or MODELS_DIR) / "index.json"
    if not f.is_file():
        return {"models": {}, "defaults": {}}
    idx = read_json(f, "the shipped models' index", ("models", "defaults"))
    if not isinstance(idx["models"], dict) or not isinstance(idx["defaults"], dict):
        raise InputError(f"{f}: not the shipped models' index (models and defaults are not objects)")
    return idx


def default_checkpoint(location: str, models_dir: Path | None = None) -> Path:
    """The shipped model ``study live`` uses for ``location`` without ``--checkpoint``."""
    models_dir = models_dir or MODELS_DIR
    name = index(models_dir)["defaults"].get(location)
    if name is None:
        raise ValueError(f"no model is shipped for {location}: pass --checkpoint CKPT (a trained study cell's model.pt)")
    return models_dir / f"{name}.pt"


def real_test_figures(ckpt: Path, ngsim: Path) -> dict:
    """Metrics of the checkpoint on the real test block of ``ngsim`` (the sim-to-real target split:
    US-101 7:50-8:05, the last half of its time) with the standard preset's windows."""
    from model.checkpoint import load_checkpoint
    from model.evaluate import evaluate
    from study.catalogue import PRESETS, STUDIES
    from study.data import real_scenes, real_split

    model, norm, _ = load_checkpoint(ckpt)
    preset = PRESETS["standard"]
    dom = STUDIES["sim-to-real"][1]
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        split = real_split("target", dom, real_scenes(dom, [ngsim], preset, Path(tmp)), preset)
    return evaluate(model, split.test, norm).to_dict()


def ship(cell: Path, name: str, default_for: str | None, ngsim: Path | None, models_dir: Path | None = None,
         overwrite: bool = False) -> Path:
    """Write the shipped model ``name`` from the finished cell directory ``cell``: its weights,
    card and index entry under temporary names first, then renamed together
    (:func:`gen.output.written_in_order`), so a failure leaves no weights without card or entry. A
    name already shipped is refused without ``overwrite``; with it, only files ``study ship``
    recorded writing are replaced (:func:`gen.output.claim`)."""
    models_dir = models_dir or MODELS_DIR
    import torch

    from model.checkpoint import Checkpoint

    if not name.replace("-", "").replace("_", "").isalnum() or not name.isascii():
        raise ValueError(f"--name {name!r}: letters, digits, '-' and '_' only")
    res_f = cell / "result.json"
    if not res_f.is_file() or not (cell / "model.pt").is_file():
        raise ValueError(f"{cell}: not a finished study cell (no result.json and model.pt)")
    out, card_f, index_f = models_dir / f"{name}.pt", models_dir / f"{name}.md", models_dir / "index.json"
    idx = index(models_dir)
    if not overwrite and (name in idx["models"] or out.exists() or card_f.exists()):
        raise ValueError(f"--name {name}: a model of this name is shipped already ({out}); pass --overwrite to replace it")
    if overwrite:
        claim([out, card_f], "--name", TOOL)
    try:
        claim([index_f], "--name", TOOL)
    except OutputError:
        raise OutputError(f"{index_f}: was not written by {TOOL} (or has changed since); it is never replaced: "
                          f"restore it (git checkout) or move it away") from None
    result = read_json(res_f, "a study cell's result.json", ("cell", "source_test", "target_test"))
    cell_rec = result["cell"]
    if not isinstance(cell_rec, dict) or not {"setting", "labelled", "seed"} <= set(cell_rec):
        raise InputError(f"{res_f}: not a study cell's result (its cell lacks setting, labelled or seed)")
    up = cell.absolute().parents
    # <run>/cells/<setting>/<model>/<cell>: the run's command goes on the card; a cell elsewhere has none
    run = (cell.parents[3] if len(cell.parents) > 3 else up[3]) if len(up) > 3 and up[2].name == "cells" else None
    ck = Checkpoint.load(cell / "model.pt")
    weights = {k: (v.to(torch.bfloat16) if v.is_floating_point() else v) for k, v in ck.state_dict.items()}
    small = dataclasses.replace(ck, state_dict=weights, last_state=None, optimizer=None,
                                train_state={"epoch": ck.train_state.get("epoch"), "best_val": ck.train_state.get("best_val")},
                                done=True)
    models_dir.mkdir(parents=True, exist_ok=True)
    tables = (read_json(run / "tables.json", "a study run's tables.json", ("summary",))
              if run is not None and (run / "tables.json").is_file() else {})
    from study.results import command

    with written_in_order([out, card_f, index_f], TOOL) as tmp:
        small.save(tmp[out])
        size = tmp[out].stat().st_size
        if size > MAX_BYTES:
            raise ValueError(f"{cell}: the shipped file would be {size / 2**20:.1f} MB, over 10 MB")
        card = {"name": name, "model": ck.model, "config": ck.config, "params": int(sum(v.numel() for v in weights.values())),
                "bytes": size, "cell": cell_rec, "data": ck.data,
                "command": command(tables["summary"], run) if tables else None,
                "test": {"source_test": result["source_test"], "target_test": result["target_test"]},
                "date": _dt.date.today().isoformat()}
        if ngsim is not None:
            card["real_test_block"] = {"file": ngsim.name, **real_test_figures(tmp[out], ngsim)}
        idx["models"][name] = card
        if default_for:
            idx["defaults"][default_for] = name
        try:
            text = model_card(card)
        except (KeyError, TypeError) as e:
            raise InputError(f"{res_f}: not a study cell's result (its test figures lack {e})") from None
        tmp[card_f].write_text(text)
        tmp[index_f].write_text(json.dumps(idx, indent=2, sort_keys=True) + "\n")
    return out


def model_card(c: dict) -> str:
    t = c["test"]["target_test"]
    lines = [f"# {c['name']}", "", f"- Model: `{c['model']}`, {c['params']:,} parameters, bf16 weights ({c['bytes'] / 1024:.0f} KiB); "
             f"config {json.dumps(c['config'], sort_keys=True)}.",
             f"- Trained as the study cell {c['cell']['setting']}, labelled {c['cell']['labelled']}, seed {c['cell']['seed']}; "
             f"data: {json.dumps(c['data'], sort_keys=True)}.",
             f"- Command of the run: `{c['command']}`." if c["command"] else "- Command of the run: not recorded.",
             f"- The cell's target test: {t['windows']} windows, RMSE 5 s {t['rmse']['5s']:.4f} m, Average "
             f"{t['rmse_average']:.4f} m, ADE {t['ade']:.4f} m, FDE {t['fde']:.4f} m (fp32 weights).",
             f"- Shipped: {c['date']}."]
    if "real_test_block" in c:
        r = c["real_test_block"]
        lines.append(f"- The shipped weights on the real US-101 7:50-8:05 test block of `{r['file']}` ({r['windows']} windows, "
                     f"ngsim (real)): RMSE 5 s {r['rmse'].get('5s', float('nan')):.4f} m, ADE {r['ade']:.4f} m, FDE {r['fde']:.4f} m.")
    return "\n".join(lines) + "\n"
