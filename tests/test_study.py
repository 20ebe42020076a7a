"""The studies end to end on tiny data, resuming, and the agreement of the rendered tables."""

import csv
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from gen.ngsim import write_raw
from gen.table import conform
from study.cli import main
from tests.conftest import make_table, need_shared

MODELS = "const_vel,lstm,gcn_transformer_da"


def _tables(out):
    return json.loads((out / "tables.json").read_text())["tables"]


@pytest.fixture(scope="module")
def cross_period(tmp_path_factory):
    out = tmp_path_factory.mktemp("cp") / "study"
    assert main(["cross-period", "--quick", "--seeds", "2", "--models", MODELS, "--augment-source", "sumo:0.3",
                 "--no-progress", "--out", str(out)]) == 0
    return out


def test_cross_period_outputs(cross_period):
    out = cross_period
    t = _tables(out)
    settings = ("real-source", "real+sim-source", "source-only", "target-only")
    assert set(t) == {f"{s}_{p}" for s in settings for p in ("source_test", "target_test")}
    for name, models in t.items():
        want = {"gcn_transformer"} if name.startswith(("source-only", "target-only")) else set(MODELS.split(","))
        assert set(models) == want
        for m, rows in models.items():
            assert rows["average"]["seeds"] == 2
            assert rows["average"]["mean"] == pytest.approx(np.mean([rows[f"{h}s"]["mean"] for h in range(6)]))
        assert (out / f"{name}.png").stat().st_size > 1000
    md = (out / "tables.md").read_text()
    assert "sumo (simulated: no --ngsim files given)" in md
    assert "Domain classifier accuracy" in md
    gap = json.loads((out / "tables.json").read_text())["gap_closed"]
    assert gap["share"] == pytest.approx((gap["source_only_m"] - gap["adapted_m"]) / (gap["source_only_m"] - gap["target_only_m"]))
    assert "Share of the target gap closed" in md
    ck = list((out / "cells").glob("*/gcn_transformer_da/seed0/model.pt"))
    assert len(ck) == 2
    from model.train import load_checkpoint

    model, norm, meta = load_checkpoint(ck[0])
    assert meta["data"]["study"] == "cross-period"


def test_tables_markdown_csv_json_agree(cross_period):
    out = cross_period
    t = _tables(out)
    md = (out / "tables.md").read_text()
    from model import registry

    for name, models in t.items():
        with open(out / f"{name}.csv") as fh:
            rows = list(csv.reader(fh))
        header = rows[0][1:]
        for row in rows[1:]:
            key = {"Average": "average", "ADE": "ade", "FDE": "fde"}.get(row[0], f"{row[0]}s")
            for title, val in zip(header, row[1:]):
                m = next(k for k, e in registry.REGISTRY.items() if e.title == title)
                assert float(val) == pytest.approx(models[m][key]["mean"], abs=1e-6)
                assert f"{models[m][key]['mean']:.4f}" in md


def test_resume_after_interrupted_cell_gives_same_tables(cross_period, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(cross_period, copy)
    cell = copy / "cells" / "real-source" / "lstm" / "seed1"
    (cell / "result.json").unlink()  # the cell was interrupted: its result never written
    (copy / "tables.json").unlink()
    assert main(["cross-period", "--quick", "--seeds", "2", "--models", MODELS, "--augment-source", "sumo:0.3",
                 "--no-progress", "--out", str(copy)]) == 0
    a, b = _tables(cross_period), _tables(copy)
    for name in a:
        for m in a[name]:
            for row in a[name][m]:
                assert b[name][m][row]["mean"] == pytest.approx(a[name][m][row]["mean"], rel=1e-5), (name, m, row)


def test_cross_city_simulated(tmp_path):
    out = tmp_path / "cc"
    assert main(["cross-city", "--quick", "--seeds", "1", "--models", "const_vel,grip", "--no-progress", "--out", str(out)]) == 0
    t = _tables(out)
    assert set(t) == {"real-source_source_test", "real-source_target_test"}


def test_cross_period_on_real_format_files(tmp_path):
    """--ngsim: the user's raw files, read by the NGSIM readers."""
    parts = []
    for per in ("0400-0415", "0500-0515"):
        tracks = {v: [(f, 1.83 + 3.66 * (v % 3), 5 + 7 * v + (0.8 + 0.05 * v) * f, 1 + v % 3) for f in range(1, 401)] for v in range(1, 10)}
        parts.append(make_table(tracks, "i80", per))
    path = tmp_path / "trajectories-0400-0415.txt"
    write_raw(conform(pd.concat(parts, ignore_index=True)), path)
    out = tmp_path / "real"
    assert main(["cross-period", "--quick", "--seeds", "1", "--models", "const_vel,lstm", "--ngsim", str(path),
                 "--no-progress", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    assert "ngsim (real)" in md
    # constant velocity is exact on these straight constant-speed tracks (up to the files' 0.001 ft)
    assert _tables(out)["real-source_target_test"]["const_vel"]["average"]["mean"] < 1e-2


def test_sim_to_real_on_shared_subset(tmp_path):
    path = need_shared("ngsim", "us101_subset_metric.csv.gz")
    out = tmp_path / "s2r"
    assert main(["sim-to-real", "--quick", "--seeds", "1", "--models", "const_vel", "--ngsim", str(path),
                 "--no-progress", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    assert "Source: sumo (simulated); target: ngsim (real)" in md


def test_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["cross-town"])
    with pytest.raises(SystemExit):
        main(["cross-city", "--models", "cnn"])
    assert "unknown model" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["cross-city", "--ngsim", str(tmp_path / "missing.txt")])
    assert "no such file" in capsys.readouterr().err
    assert main(["sim-to-real", "--quick", "--out", str(tmp_path / "x")]) == 2
    assert "needs --ngsim" in capsys.readouterr().err
