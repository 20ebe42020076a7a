"""The results store: a run's small files render the same tables as the run, the error sums give
the intervals the per-window errors give, and a stored cell is found again only under its key."""

import json

import numpy as np
import pytest

from study.paired import ErrorSums, WindowErrors, paired_difference
from study.cells import Cell, CellResult
from study.store import STORED, restore_cell, store_run


def _run(d, rng):
    """A finished run of hand-made cells (no training), as study runs leave them."""
    from model.train import TrainConfig, config_dict
    from study.tables import render

    veh = np.array([f"sumo/i80/0500-0515/{12 + i % 3}/{i // 3}" for i in range(60)])
    results = []
    for model in ("const_vel", "gcn_transformer", "gcn_transformer_da"):
        for seed in (0, 1):
            c = Cell("source+target", model, seed, 1.0)
            cd = d / "cells" / "source+target" / model / f"lab1-seed{seed}-k"
            cd.mkdir(parents=True)
            r = {"key": {"model": model, "seed": seed}, "cell": {"setting": c.setting, "model": model, "seed": seed,
                                                                 "labelled": 1.0}, "train_wall_s": 1.0,
                 "log": [{"epoch": 1, "steps": 5, "step": 5, "val_rmse_average_m": 2.0 + seed, "train_mse_m2": 1.0}]}
            for part in ("source_test", "target_test"):
                sq = rng.gamma(2.0, 1.0, size=(60, 25)) * np.linspace(0.01, 4.0, 25)
                err = WindowErrors(sq, np.ones_like(sq, bool), veh, np.arange(60) * 37)
                err.save(cd / f"{part}_errors.npz")
                ErrorSums.of(err).save(cd / f"{part}_sums.npz")
                r[part] = {"rmse": {f"{h}s": float(np.sqrt(sq[:, [0, 4, 9, 14, 19, 24][h]].mean())) for h in range(6)},
                           "ade": 1.0, "fde": 2.0, "count": {f"{h}s": 60 for h in range(6)}, "windows": 60, "vehicles": 20}
                r[part]["rmse_average"] = float(np.mean(list(r[part]["rmse"].values())))
            if model == "gcn_transformer_da":
                r["domain_accuracy_test"] = 0.5
            (cd / "result.json").write_text(json.dumps(r))
            (cd / "model.pt").write_bytes(b"a checkpoint")
            (cd / "curve.csv").write_text("step\n5\n")
            results.append(CellResult.from_dict(r, cd))
    part = {"windows": 60, "vehicles": 20, "agents_per_scene": 3.5}
    split = {"label": "L", "provenance": "sumo (simulated)", "rule": "R", "train": part, "val": part, "test": part}
    summary = {"study": "cross-period", "preset": "quick", "labelled": [1.0], "seeds": [0, 1], "models": ["const_vel"],
               "teacher_forcing": False, "precision": "fp32", "train_config": config_dict(TrainConfig(epochs=4)),
               "preset_settings": {"stride_s": 2.0, "sizes": "tiny"}, "selection": "target",
               "splits": {"source": split, "target": split, "augment": {"label": "", "windows": 0}},
               "leaks": {}, "wall_s": 3.0, "hardware": {"machine": "x", "cpus": 2, "cuda": None}}
    render(d, summary, results)


def test_a_stored_run_renders_the_runs_tables_byte_for_byte(tmp_path):
    from study.results import rendered

    run, store = tmp_path / "runs" / "cp", tmp_path / "results" / "cp"
    _run(run, np.random.default_rng(0))
    store_run(run, store)
    stored = {p.relative_to(store).as_posix() for p in store.rglob("*") if p.is_file()}
    assert "tables.json" in stored and not any(s.endswith(("model.pt", "_errors.npz")) for s in stored)
    assert {s.rsplit("/", 1)[1] for s in stored if s != "tables.json"} == set(STORED)
    rendered(run, tmp_path / "a")
    rendered(store, tmp_path / "b")
    assert (tmp_path / "a" / "tables.md").read_bytes() == (tmp_path / "b" / "tables.md").read_bytes()
    ja, jb = (json.loads((tmp_path / x / "tables.json").read_text()) for x in ("a", "b"))
    assert ja.pop("cells") != jb.pop("cells") and ja == jb  # the same tables; only where the cells lie differs
    assert "The adaptation effect" in (tmp_path / "b" / "tables.md").read_text()


def test_error_sums_give_the_per_window_intervals():
    rng = np.random.default_rng(3)
    veh = np.array([f"sumo/i80/p/{s}/{i % 7}" for s in (12, 13, 14) for i in range(40)])
    frame = np.tile(np.arange(40) * 45, 3)  # windows over three minutes of each run
    mk = lambda: WindowErrors(rng.gamma(2.0, 1.0, size=(120, 25)), rng.random((120, 25)) > 0.1, veh, frame)  # noqa: E731
    a, b = [mk(), mk()], [mk(), mk()]
    for cluster in ("run", "vehicle", "time"):
        full = paired_difference(a, b, n_boot=300, cluster=cluster)
        sums = paired_difference([ErrorSums.of(x) for x in a], [ErrorSums.of(x) for x in b], n_boot=300, cluster=cluster)
        for row in full.mean:
            assert sums.mean[row] == pytest.approx(full.mean[row], rel=1e-5)
            assert sums.low[row] == pytest.approx(full.low[row], rel=1e-4, abs=1e-6)
            assert sums.high[row] == pytest.approx(full.high[row], rel=1e-4, abs=1e-6)
        assert (sums.windows, sums.vehicles, sums.runs) == (full.windows, full.vehicles, full.runs) == (120, 21, 3)
    s = ErrorSums.of(a[0])
    assert len(s.vehicle) < 120 and s.sums_m2.dtype == np.float32 and int(s.counts[:, 24].sum()) == int(a[0].scored[:, 24].sum())


def test_a_stored_cell_is_found_again_only_under_its_key(tmp_path):
    store, out = tmp_path / "store", tmp_path / "out"
    rel = "cells/source+target/lstm/lab1-seed0-abc"
    (store / rel).mkdir(parents=True)
    (store / rel / "result.json").write_text(json.dumps({"key": {"protocol": 3, "lr": [1, 2]}}))
    (store / rel / "target_test_sums.npz").write_bytes(b"sums")
    d = out / rel
    assert not restore_cell(store, out, d, {"protocol": 2, "lr": [1, 2]})  # the old recipe: never reused
    assert not d.exists()
    assert restore_cell(store, out, d, {"protocol": 3, "lr": (1, 2)})
    assert (d / "target_test_sums.npz").read_bytes() == b"sums" and not (d / "model.pt").exists()
    assert not restore_cell(store, out, d, {"protocol": 3, "lr": (1, 2)})  # already there: left alone


def test_a_cell_result_reads_and_writes_back_the_same_bytes(tmp_path):
    """:class:`study.cells.CellResult` is the result file: read and written back, the same bytes;
    fields absent from the file stay absent."""
    from study.cells import CellResult

    part = {"rmse": {"0s": 0.1}, "rmse_average": 0.1, "ade": 0.2, "fde": 0.3, "count": {"0s": 5}, "windows": 5, "vehicles": 2}
    full = {"key": {"model": "gcn_transformer_da", "preset": {"model_lr": [["grip", 0.003]]}}, "train_data": {"target_windows": 5},
            "cell": {"setting": "source+target", "model": "gcn_transformer_da", "seed": 0, "labelled": 1.0}, "epochs": 2,
            "log": [{"epoch": 1, "val_rmse_average_m": 0.5}], "train_wall_s": 1.5, "source_test": part, "target_test": part,
            "domain_accuracy_test": 0.5, "domain_auc_test": 0.6, "domain_probe": {"auc": 0.7}, "eval_wall_s": 0.25}
    short = {k: full[k] for k in ("cell", "source_test", "target_test", "train_wall_s")}
    for i, rec in enumerate((full, short)):
        d = tmp_path / str(i)
        d.mkdir()
        text = json.dumps(rec, indent=2, sort_keys=True)
        (d / "result.json").write_text(text)
        r = CellResult.read(d)
        assert r.cell == Cell(**rec["cell"]) and r.dir == d
        r.write()
        assert (d / "result.json").read_text() == text


def test_the_protocol_says_when_the_simulated_source_was_fitted_to_the_real_trajectories():
    """A sim-to-real page says the source's drivers were fitted to behaviour figures of the real
    period's trajectories, test block included, where the source preset has behaviour settings;
    otherwise only the macroscopic fields."""
    from pathlib import Path

    from study.tables import protocol_lines

    store = Path(__file__).resolve().parents[1] / "results" / "sim-to-real-standard-behaviour" / "tables.json"  # committed
    summary = json.loads(store.read_text())["summary"]
    text = "\n".join(protocol_lines(summary))
    assert "took part in fitting the source" in text and "aggregate statistics" in text
    src = summary["splits"]["source"]
    held = dict(src, rule=src["rule"] + "; fitted with the terms macro, aux, behaviour, lateral against the real "
                "behaviour rows of the first 50% of each period's time less 8 s")
    text = "\n".join(protocol_lines(dict(summary, splits=dict(summary["splits"], source=held))))
    assert "no test-block row took part" in text and "test vehicles' statistics" not in text
    assert "real rows of the first 50% of each period's time less 8 s, which end before" in text
    src["rule"] = src["rule"].replace("awareness", "x")
    plain = "\n".join(protocol_lines(summary))
    assert "took part in fitting" not in plain and "aggregate statistics, no trajectory." in plain
