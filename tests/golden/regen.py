"""Golden figures: a tiny SUMO run's trajectory table, every model's loss and gradient on a fixed
batch, and a rendered study table. ``tests/test_golden.py`` recomputes them and fails on any
change; after a deliberate change, regenerate them and read what changed:

    python -m tests.golden.regen          # rewrite tests/golden/golden.json, print old -> new
    python -m tests.golden.regen --check  # print the differences only (exit 1 if any)

The SUMO and table figures are exact (hashes); the model figures are floats compared to 1e-5.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).with_name("golden.json")


def table_hash(table) -> str:
    """sha256 over the canonical table's columns (name, dtype, values), independent of file formats."""
    from gen.table import COLUMNS

    h = hashlib.sha256()
    for c in COLUMNS:
        v = table[c].to_numpy()
        v = v.astype(str) if v.dtype.kind == "O" or str(table[c].dtype) == "category" else v
        h.update(c.encode())
        h.update(str(v.dtype).encode())
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()


def sumo_figures(directory: Path) -> dict:
    """A 1-minute run of the tiny two-lane freeway with an on-ramp (seed 3), and its scenes."""
    from gen.scenes import WindowConfig, extract_scenes
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from sumo_scenarios.periods import PeriodSettings
    from tests.factories import tiny_site

    settings = PeriodSettings("tiny", "tiny", "tiny test", 0.5, 3000.0, (0.5, 0.5), 300.0,
                              bottleneck_lanes=1, bottleneck_speed_mps=8.0, warmup_s=20.0)
    site = tiny_site(section_m=300.0, with_ramp=True)
    sc = build_scenario(site, settings, seed=3, minutes=1.0, directory=directory)
    table, _ = record(sc, progress=False)
    scenes = extract_scenes(table, dataclasses.replace(WindowConfig(), stride_s=1.0), site=site)
    return {"sumo_table_sha256": table_hash(table), "sumo_rows": int(len(table)),
            "scenes_pos_sha256": hashlib.sha256(np.ascontiguousarray(scenes.pos).tobytes()).hexdigest(),
            "scenes": int(len(scenes))}


def fixed_scenes():
    """Hand-made curved tracks (no SUMO): accelerating, braking, one lane change."""
    from gen.scenes import WindowConfig, extract_scenes
    from gen.table import conform
    import pandas as pd

    rows = []
    for vid in range(1, 9):
        lane = 1 + vid % 3
        for f in range(0, 400):
            t = f / 10
            y = 10.0 + 9 * vid + (8 + 0.2 * vid) * t + 0.5 * 0.4 * (-1) ** vid * t * t * (0.5 + 0.5 * np.sin(f / 60))
            x = 1.83 + 3.66 * (lane - 1) + (3.66 * min(1, max(0, (f - 150) / 40)) if vid == 2 else 0.0)
            rows.append({"location": "i80", "period": "0400-0415", "vehicle_id": vid, "frame": f, "time_s": t,
                         "local_x_m": x, "local_y_m": y, "speed_mps": 10.0, "accel_mps2": 0.0, "lane_id": lane,
                         "length_m": 4.5, "width_m": 1.8, "v_class": 2, "preceding_id": 0, "following_id": 0,
                         "space_headway_m": np.nan, "time_headway_s": np.nan, "flagged": False})
    return extract_scenes(conform(pd.DataFrame(rows)), dataclasses.replace(WindowConfig(), stride_s=0.4, max_agents=6))


def model_figures() -> dict:
    """Each registered model (tiny sizes, seed 0): the egos' loss (m^2) and its gradient norm on
    one fixed batch, free-running, and the domain BCE of the adapted model."""
    import torch

    from model import registry
    from model.batch import Normalizer, make_batch
    from model.losses import domain_bce, ego_mse_m

    sc = fixed_scenes()
    norm = Normalizer.fit(sc)
    b = make_batch(sc.subset(slice(0, 16)), norm, domain=np.r_[np.zeros(8), np.ones(8)])
    out = {}
    for name in registry.REGISTRY:
        torch.manual_seed(0)
        m = registry.build(name, registry.make_config(name, registry.TINY[name]))
        with torch.no_grad():  # non-zero heads, so the gradient reaches every layer
            for p in m.parameters():
                p.add_(0.05 * torch.randn_like(p))
        m.eval()
        pred = m.egos(b, grl_lambda=0.5)
        loss = ego_mse_m(pred.pred, b)
        rec = {"loss_m2": float(loss.detach())}
        if pred.domain_logit is not None:
            bce = domain_bce(pred.domain_logit, b)
            rec["bce"] = float(bce.detach())
            loss = loss + bce
        if m.trainable:
            loss.backward()
            rec["grad_norm"] = float(torch.sqrt(sum((p.grad.double() ** 2).sum() for p in m.parameters() if p.grad is not None)))
        out[name] = rec
    return out


def table_figures(directory: Path) -> dict:
    """tables.md rendered from hand-made cells (no training), minus its timing line."""
    from model.train import TrainConfig
    from study.paired import WindowErrors
    from study.cells import Cell, CellResult
    from study.tables import render

    rng = np.random.default_rng(0)
    veh = np.array([f"sumo/i80/0500-0515/12/{i // 3}" for i in range(30)])
    results = []
    for model in ("const_vel", "gcn_transformer", "gcn_transformer_da"):
        for seed in (0, 1):
            d = directory / model / str(seed)
            d.mkdir(parents=True)
            r = {"train_wall_s": 0.0}
            for part in ("source_test", "target_test"):
                sq = rng.gamma(2.0, 1.0 + 0.1 * seed, size=(30, 25)) * np.linspace(0.01, 4.0, 25)
                err = WindowErrors(sq, np.ones_like(sq, bool), veh, np.arange(30))
                err.save(d / f"{part}_errors.npz")
                r[part] = {"rmse": {f"{h}s": float(np.sqrt(sq[:, [0, 4, 9, 14, 19, 24][h]].mean())) for h in range(6)},
                           "ade": float(np.sqrt(sq).mean()), "fde": float(np.sqrt(sq[:, -1]).mean()),
                           "count": {f"{h}s": 30 for h in range(6)}, "windows": 30, "vehicles": 10}
                r[part]["rmse_average"] = float(np.mean(list(r[part]["rmse"].values())))
            if model == "gcn_transformer_da":
                r["domain_accuracy_test"] = 0.5 + 0.01 * seed
            cell = Cell("source+target", model, seed, 1.0)
            results.append(CellResult.from_dict({**r, "cell": dataclasses.asdict(cell)}, d))
    part = {"windows": 30, "vehicles": 10, "agents_per_scene": 3.5}
    split = {"label": "L", "provenance": "sumo (simulated)", "rule": "R", "train": part, "val": part, "test": part}
    summary = {"study": "cross-period", "preset": "quick", "labelled": [1.0], "seeds": [0, 1], "models": ["const_vel"],
               "teacher_forcing": False, "precision": "fp32",
               "train_config": dataclasses.asdict(TrainConfig(epochs=4, lr=1e-3, steps_per_epoch=12)),
               "preset_settings": {"stride_s": 2.0, "lr": 1e-3, "epochs": 4, "steps_per_epoch": 12, "sizes": "tiny"},
               "splits": {"source": split, "target": split, "augment": {"label": "", "windows": 0}},
               "leaks": {"source_test": {"windows": 0.0, "test_windows": 30, "duplicated_windows": 0.0},
                         "target_test": {"windows": 0.0, "test_windows": 30, "duplicated_windows": 0.0}}, "wall_s": 0.0}
    render(directory, summary, results)
    md = (directory / "tables.md").read_text().splitlines()
    md = "\n".join(line for line in md if not line.startswith("Run: "))
    return {"tables_md_sha256": hashlib.sha256(md.encode()).hexdigest()}


def compute() -> dict:
    with tempfile.TemporaryDirectory() as t:
        t = Path(t)
        return {"sumo": sumo_figures(t / "sumo"), "models": model_figures(), "tables": table_figures(t / "tables")}


def diff(old: dict, new: dict, path: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += diff(a, b, f"{path}{k}.")
        elif isinstance(a, float) and isinstance(b, float):
            if abs(a - b) > 1e-5 * max(1.0, abs(a)):
                out.append(f"{path}{k}: {a!r} -> {b!r}")
        elif a != b:
            out.append(f"{path}{k}: {a!r} -> {b!r}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.golden.regen", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="print the differences only; exit 1 if any")
    a = p.parse_args(argv)
    new = compute()
    old = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
    changes = diff(old, new)
    for line in changes:
        print(line)
    if a.check:
        return 1 if changes else 0
    from gen.output import write_text_atomic

    write_text_atomic(GOLDEN, json.dumps(new, indent=2, sort_keys=True) + "\n")
    print(f"{GOLDEN}: {len(changes)} change(s) written" if changes else f"{GOLDEN}: unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
