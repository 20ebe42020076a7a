"""The studies end to end on tiny data, resuming, and the agreement of the rendered tables."""

import csv
import json
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from gen.ngsim.write import write_raw
from gen.table import conform
from study.cli import main
from tests.factories import make_table, need_shared

MODELS = "const_vel,gcn_transformer_da"


def _tables(out):
    return json.loads((out / "tables.json").read_text())["tables"]


ARGS = ["cross-period", "--quick", "--seeds", "0,1", "--models", MODELS, "--labelled-target", "0,1", "--no-progress"]


@pytest.fixture(scope="module")
def cross_period(tmp_path_factory):
    out = tmp_path_factory.mktemp("cp") / "study"
    assert main(ARGS + ["--out", str(out), "--workers", "2"]) == 0
    return out


@pytest.mark.slow
def test_cross_period_outputs(cross_period):
    out = cross_period
    t = _tables(out)
    want = {f"source+target_lab{f}_{p}" for f in (0, 1) for p in ("source_test", "target_test")}
    want |= {f"source-only_{p}" for p in ("source_test", "target_test")}
    want |= {f"target-only_lab1_{p}" for p in ("source_test", "target_test")}  # no target-only model without labels
    assert set(t) == want
    for name, models in t.items():
        if name.startswith(("source-only", "target-only")):
            assert set(models) == {"gcn_transformer"}
        else:  # the paired GCN-Transformer is added beside the adapted model
            assert set(models) == set(MODELS.split(",")) | {"gcn_transformer"}
        for m, rows in models.items():
            assert rows["average"]["seeds"] == 2
            assert rows["average"]["mean"] == pytest.approx(np.mean([rows[f"{h}s"]["mean"] for h in range(6)]))
        assert (out / f"{name}.png").stat().st_size > 1000
    js = json.loads((out / "tables.json").read_text())
    md = (out / "tables.md").read_text()
    assert "sumo (simulated)" in md and "independent SUMO runs" in md
    from sumo_scenarios.periods import read_presets
    shipped = read_presets()[("i80", "0400-0415")]  # the source's preset, as its parameters
    assert "of the period's preset (" in md
    assert all(f"{k} {shipped[k]:g}" in md for k in ("main_vph", "onramp_vph", "bottleneck_speed_mps", "tau_s"))
    assert js["summary"]["leaks"]["source_test"]["windows"] == 0.0
    assert js["summary"]["leaks"]["target_test"]["windows"] == 0.0
    assert "Leak share" in md and "0.0 % of" in md
    assert "not comparable with the paper" in md
    assert "## Domain signal in the latent" in md and "prior's entropy" in md
    for c in (out / "cells").glob("source+target/gcn_transformer_da/*/result.json"):
        r = json.loads(c.read_text())
        assert 0.0 <= r["domain_accuracy_test"] <= 1.0 and 0.0 <= r["domain_auc_test"] <= 1.0
        assert 0.0 <= r["domain_probe"]["auc"] <= 1.0  # the probe, beside the model's own classifier
        assert (c.parent / "curve.csv").is_file()
    assert set(js["domain"]) >= {"source+target/1/gcn_transformer_da", "source+target/1/gcn_transformer"}
    assert "picked on validation" in md and js["headline"] and js["comparisons"] == 2 * 7 + sum(map(len, js["effects"].values())) + 2  # + the two labelled-0 lines
    assert (out / "curves.png").stat().st_size > 1000
    # the paired adaptation rows, one column per labelled share, with intervals
    pa = js["paired_adaptation"]
    assert set(pa) == {"0", "1"}
    for f, p in pa.items():
        assert p["seeds"] == 2 and p["vehicles"] > 10
        assert p["cluster"] == "run" and p["runs"] == 3  # three independent simulated test runs
        for row in ("0s", "5s", "average"):
            assert p["low"][row] <= p["mean"][row] <= p["high"][row]
    assert "GCN-Transformer (DA) minus GCN-Transformer" in md and "labelled 0 | labelled 1" in md
    assert "gap_closed" not in js  # a ratio of point estimates without an interval: dropped
    ck = list((out / "cells").glob("source+target/gcn_transformer_da/lab1-seed0-*/model.pt"))
    assert len(ck) == 1
    from model.checkpoint import load_checkpoint

    model, norm, meta = load_checkpoint(ck[0])
    assert meta.data["study"] == "cross-period" and meta.data["labelled"] == 1.0
    # egos scored, each window once: the count per horizon is the number of test windows
    r = json.loads(ck[0].with_name("result.json").read_text())
    assert r["target_test"]["count"]["5s"] == r["target_test"]["windows"] == js["summary"]["splits"]["target"]["test"]["windows"]
    assert r["train_data"]["target_labelled_vehicles"] == r["train_data"]["target_vehicles"]
    r0 = json.loads(next((out / "cells").glob("source+target/gcn_transformer_da/lab0-seed0-*/result.json")).read_text())
    assert r0["train_data"]["target_labelled_windows"] == 0
    lam = [e["grl_lambda"] for e in r0["log"]]
    assert lam == sorted(lam) and lam[-1] > 0.99 and lam[0] < 0.95  # the ramp ends within the run (48 steps)
    assert all(e["steps"] == 12 for e in r0["log"])
    rt = json.loads(next((out / "cells").glob("target-only/gcn_transformer/lab1-seed0-*/result.json")).read_text())
    assert [e["steps"] for e in rt["log"]] == [e["steps"] for e in r0["log"]]  # every setting trains as long
    assert js["summary"]["leaks"]["target_test"]["duplicated_windows"] == 0.0


@pytest.mark.slow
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


@pytest.mark.slow
def test_labelled_0_is_compared_with_the_source_only_model(cross_period):
    """Each model at labelled 0 minus the source-only GCN-Transformer, per seed the difference of
    the cells' own target-test Averages, in the page and tables.json (counted as comparisons)."""
    js = json.loads((cross_period / "tables.json").read_text())
    md = (cross_period / "tables.md").read_text()
    assert "## The unlabelled target against no target: labelled 0 minus source-only, target test" in md
    cells = [json.loads(p.read_text()) for p in cross_period.glob("cells/**/result.json")]

    def avg(setting, model, lab):
        return {c["cell"]["seed"]: c["target_test"]["rmse_average"] for c in cells
                if c["cell"]["setting"] == setting and c["cell"]["model"] == model and c["cell"]["labelled"] == lab}

    ref = avg("source-only", "gcn_transformer", None)
    from study.paired import PairedDifference
    from study.tables import UNLABELLED, diff_text

    for m, what in UNLABELLED:
        mine = avg("source+target", m, 0.0)
        want = [mine[k] - ref[k] for k in sorted(ref)]
        got = js["unlabelled_target"][m]
        assert got["per_seed_average"] == pytest.approx(want, abs=1e-6)  # sums kept at float32
        line = next(ln for ln in md.splitlines() if ln.startswith(f"- {what[0].upper() + what[1:]}:"))
        assert f"Average {diff_text(PairedDifference(**got), 'average')}" in line  # its own model's numbers
    # line 1 minus line 2 is the adaptation table's labelled-0 column: both subtract the same reference
    da, no = js["unlabelled_target"]["gcn_transformer_da"], js["unlabelled_target"]["gcn_transformer"]
    assert [a - b for a, b in zip(da["per_seed_average"], no["per_seed_average"])] == pytest.approx(
        js["paired_adaptation"]["0"]["per_seed_average"], abs=1e-9)


@pytest.mark.slow
def test_results_page_is_written_from_the_runs(cross_period, tmp_path):
    """study results: the page holds the run's own numbers, its command and figures, and the
    measured goal lines (learned vs constant velocity; the adaptation effect with its interval)."""
    page = tmp_path / "docs" / "results.md"
    own = {f: f.read_bytes() for f in cross_period.iterdir() if f.is_file()}
    assert main(["results", str(cross_period), "--out", str(page)]) == 0
    md = page.read_text()
    # rendered afresh from the cells: the same tables as the run's own, whose files stay as they are
    assert {f: f.read_bytes() for f in cross_period.iterdir() if f.is_file()} == own
    body = (cross_period / "tables.md").read_text().split("\n", 1)[1].split("\nRun: ")[0]
    assert body.replace("\n## ", "\n### ") in md
    t = _tables(cross_period)["source+target_lab1_target_test"]
    assert f"{t['const_vel']['5s']['mean']:.3f} m" in md  # the goal line quotes the run's own figure
    assert "the learned model with the lowest validation error" in md and "adaptation (GCN-Transformer (DA) minus GCN-Transformer" in md
    assert f"study cross-period --preset quick --models {MODELS} --seeds 0,1 --labelled-target 0,1" in md
    assert "sumo (simulated)" in md
    figs = list((tmp_path / "docs" / "results" / cross_period.name).glob("*target_test.png"))
    assert figs and all(f"results/{cross_period.name}/{f.name}" in md for f in figs)
    assert main(["results", str(tmp_path), "--out", str(page)]) == 2  # not a study run: one line, exit 2
    assert not [p for p in page.parent.iterdir() if p.name.startswith(".results-")]  # its scratch is gone
    # --keep: another run's goal lines and section stay as the page has them; the run given is rewritten
    other = md.replace(f"**{cross_period.name}**", "**other-run**").replace(f"## {cross_period.name}", "## other-run")
    page.write_text(other)
    from gen.output import note

    note([page], "study results")  # as study results wrote it for the other run
    assert main(["results", str(cross_period), "--out", str(page), "--keep"]) == 0
    kept = page.read_text()
    assert "The sections of other-run are kept" in kept and kept.count("## other-run") == 1
    assert kept.count(f"## {cross_period.name}") == 1 and kept.count("- **other-run**") == md.count(f"- **{cross_period.name}**")
    assert kept.index("## other-run") < kept.index(f"## {cross_period.name}")


@pytest.mark.slow
def test_resume_after_interrupted_cell_gives_same_tables(cross_period, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(cross_period, copy)
    cell = next((copy / "cells" / "source+target" / "gcn_transformer_da").glob("lab1-seed1-*"))
    trained_s = json.loads((cell / "train_wall_s.json").read_text())["train_wall_s"]
    (cell / "result.json").unlink()  # the cell was interrupted: its result never written
    (copy / "tables.json").unlink()
    assert main(ARGS + ["--out", str(copy)]) == 0
    r = json.loads((cell / "result.json").read_text())
    assert r["train_wall_s"] == trained_s > 0 and r["eval_wall_s"] > 0  # the training time of the invocation that trained it
    a, b = _tables(cross_period), _tables(copy)
    for name in a:
        for m in a[name]:
            for row in a[name][m]:
                assert b[name][m][row]["mean"] == pytest.approx(a[name][m][row]["mean"], rel=1e-5), (name, m, row)


@pytest.mark.slow
def test_other_settings_are_never_reused(cross_period, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(cross_period, copy)
    before = {p: p.stat().st_mtime_ns for p in (copy / "cells").rglob("result.json")}
    # another labelled share: new cells, the old ones untouched; the tables show this run's cells only
    assert main(["cross-period", "--quick", "--seeds", "0", "--models", "const_vel,lstm", "--labelled-target", "0.5",
                 "--no-progress", "--out", str(copy)]) == 0
    t = _tables(copy)
    assert set(t) == {"source+target_lab0.5_source_test", "source+target_lab0.5_target_test"}
    assert set(t["source+target_lab0.5_target_test"]) == {"const_vel", "lstm"}
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert len(list((copy / "cells").glob("source+target/lstm/lab0.5-seed0-*/result.json"))) == 1
    # fewer models: the tables do not show the others
    done = {p: p.stat().st_mtime_ns for p in (copy / "cells").rglob("result.json")}
    assert main(["cross-period", "--quick", "--seeds", "0", "--models", "const_vel", "--labelled-target", "0.5",
                 "--out", str(copy)]) == 0  # with progress bars: display only, the cells are reused
    assert {p: p.stat().st_mtime_ns for p in done} == done  # found again, not re-evaluated
    assert set(_tables(copy)["source+target_lab0.5_target_test"]) == {"const_vel"}
    assert len(list((copy / "cells").glob("source+target/const_vel/lab0.5-seed0-*"))) == 1


@pytest.mark.slow
def test_cross_city_simulated(tmp_path):
    out = tmp_path / "cc"
    assert main(["cross-city", "--quick", "--seeds", "0", "--models", "const_vel,grip", "--augment-source", "sumo:0.3",
                 "--no-progress", "--out", str(out)]) == 0
    t = _tables(out)
    assert set(t) == {f"{s}_lab{lab}_{p}" for s in ("source+target", "source+sim+target") for lab in ("0", "0.1", "1")
                      for p in ("source_test", "target_test")}  # the paper's label regime by default
    js = json.loads((out / "tables.json").read_text())
    assert js["summary"]["splits"]["augment"]["windows"] > 0
    assert js["summary"]["leaks"]["target_test"]["windows"] == 0.0
    md = (out / "tables.md").read_text()
    assert "Augmentation" in md
    # the runs' paired effect, per trained model (constant velocity is the same in both settings)
    sim = md.split("## The simulated source-site runs: source+sim+target minus source+target, target test", 1)[1].split("\n## ")[0]
    assert "- GRIP, labelled 1: 5 s " in sim and "Constant velocity" not in sim


def test_cross_period_on_real_format_files(tmp_path):
    """--ngsim: the user's raw files, read by the NGSIM readers."""
    parts = []
    for k, per in enumerate(("0400-0415", "0500-0515")):  # the two periods' vehicles move differently
        tracks = {v: [(f, 1.83 + 3.66 * (v % 3), 5 + 7 * v + (0.3 + 0.02 * v - 0.05 * k) * f, 1 + v % 3) for f in range(1, 1201)]
                  for v in range(1, 10)}
        parts.append(make_table(tracks, "i80", per))
    path = tmp_path / "trajectories-0400-0415.txt"
    write_raw(conform(pd.concat(parts, ignore_index=True)), path)
    out = tmp_path / "real"
    assert main(["cross-period", "--quick", "--seeds", "0", "--models", "const_vel,lstm", "--ngsim", str(path),
                 "--no-progress", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    assert "ngsim (real)" in md
    assert "contiguous time blocks" in md
    # constant velocity is exact on these straight constant-speed tracks (up to the files' 0.001 ft)
    assert _tables(out)["source+target_lab1_target_test"]["const_vel"]["average"]["mean"] < 1e-2
    assert json.loads((out / "tables.json").read_text())["summary"]["leaks"]["target_test"]["windows"] == 0.0


def test_sim_to_real_on_shared_subset(tmp_path):
    path = need_shared("ngsim", "us101_subset_metric.csv.gz")
    out = tmp_path / "s2r"
    assert main(["sim-to-real", "--quick", "--seeds", "0", "--models", "const_vel", "--ngsim", str(path),
                 "--no-progress", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    js = json.loads((out / "tables.json").read_text())
    assert js["summary"]["splits"]["source"]["provenance"] == "sumo (simulated)"
    assert js["summary"]["splits"]["target"]["provenance"] == "ngsim (real)"
    assert js["summary"]["leaks"]["target_test"]["windows"] == 0.0
    assert "vehicles per test scene" in md


@pytest.mark.slow
def test_sim_to_real_selects_on_the_real_target_and_thins_the_source(tmp_path):
    """A real target: epochs are picked on its validation windows alone, the adapted model's domain
    loss is class-balanced, both in the key; --thin-source adds the GCN-Transformer on a source
    thinned to the target's vehicles per scene, with the paired effect of thinning."""
    path = need_shared("ngsim", "us101_subset_metric.csv.gz")
    out = tmp_path / "s2r"
    assert main(["sim-to-real", "--quick", "--seeds", "0", "--models", "gcn_transformer,gcn_transformer_da", "--ngsim", str(path),
                 "--thin-source", "--noisy-source", "--labelled-target", "1", "--no-progress", "--out", str(out)]) == 0
    js = json.loads((out / "tables.json").read_text())
    target_val = js["summary"]["splits"]["target"]["val"]["windows"]
    results = {(r["cell"]["setting"], r["cell"]["model"]): r for r in map(lambda p: json.loads(p.read_text()),
                                                                        (out / "cells").rglob("result.json"))}
    assert set(results) >= {("thinned-source+target", "gcn_transformer"), ("thinned-source+target", "gcn_transformer_da"),
                            ("source+target", "gcn_transformer")}
    for (setting, model), r in results.items():
        assert r["key"]["selection"] == "target validation where labelled, else source"
        assert r["key"]["train_config"]["domain_balance"] is True
        ck = torch.load(next((out / "cells" / setting / model).glob("*/model.pt")), weights_only=True)
        assert ck["data"]["val_scenes"] == (js["summary"]["splits"]["source"]["val"]["windows"] if setting == "source-only"
                                            else target_val)
    thin = results[("thinned-source+target", "gcn_transformer")]["train_data"]
    assert 0 < thin["thin_keep"] < 1
    assert thin["source_agents_per_scene"] == pytest.approx(thin["target_agents_per_scene"], rel=0.35)
    md = (out / "tables.md").read_text()
    assert "## The thinned source" in md and "thinned-source+target, labelled target share 1, target test" in md
    assert "target's labelled validation windows alone" in md and "class-balanced" in md
    # --noisy-source: the same source run observed with NGSIM's noise, its own digest in its cells' keys only
    assert set(results) >= {("noisy-source+target", "gcn_transformer"), ("noisy-source+target", "gcn_transformer_da")}
    noisy_key = results[("noisy-source+target", "gcn_transformer")]["key"]["data"]
    assert "noisy_source" in noisy_key and "noisy_source" not in results[("source+target", "gcn_transformer")]["key"]["data"]
    assert noisy_key["source"] == results[("source+target", "gcn_transformer")]["key"]["data"]["source"]
    assert "## The observed source" in md and "--observation-noise ngsim" in md
    assert js["summary"]["observation_noise"]["sd_y_m"] > 0


def _one_line_error(capsys, prog, mentions):
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error:") and "Traceback" not in err, err
    assert mentions in lines[0], lines[0]


@pytest.mark.parametrize("args,mentions", [
    (["cross-town"], "invalid choice"),
    (["cross-city", "--models", "cnn"], "unknown model"),
    (["cross-city", "--models", ","], "--models"),
    (["cross-city", "--ngsim", "MISSING"], "no such file"),
    (["cross-city", "--ngsim", "DIR"], "not a file"),
    (["cross-city", "--volume", "0,1", "--thin-source"], "--thin-source"),
    (["cross-city", "--volume", "0,1", "--noisy-source"], "--noisy-source"),
    (["cross-city", "--seeds", "-1"], "--seeds"),
    (["cross-city", "--seeds", "0,0"], "--seeds"),
    (["cross-city", "--augment-source", "sumo:1.5"], "--augment-source"),
    (["cross-city", "--out", "FILE"], "not a directory"),
    (["sim-to-real", "--quick"], "needs --ngsim"),
    (["cross-city", "--volume", "-1"], "--volume"),
    (["cross-city", "--volume", "1,x"], "--volume"),
] + [(["cross-city", "--labelled-target", bad], "--labelled-target") for bad in ("1.5", "-0.1", "nan", "0,x")])
def test_bad_arguments(tmp_path, capsys, args, mentions):
    (tmp_path / "DIR").mkdir()
    (tmp_path / "FILE").write_text("mine")
    args = [str(tmp_path / a) if a in ("MISSING", "DIR", "FILE") else a for a in args]
    out = [] if "--out" in args else ["--out", str(tmp_path / "x")]
    assert main(args + out) == 2
    _one_line_error(capsys, "study", mentions)
    assert not (tmp_path / "x").exists() and (tmp_path / "FILE").read_text() == "mine"


@pytest.mark.parametrize("args,mentions", [
    (["--checkpoint", "TEXT"], "TEXT"),
    (["--checkpoint", "DIR"], "directory"),
    (["--checkpoint", "MISSING"], "does not exist"),
    (["--checkpoint", "TEXT", "--minutes", "nan"], "--minutes"),
    (["--checkpoint", "TEXT", "--minutes", "0"], "--minutes"),
    (["--checkpoint", "TEXT", "--drive", "-1"], "--drive"),
    (["--checkpoint", "TEXT", "--overlay-s", "-5"], "--overlay-s"),
    (["--checkpoint", "TEXT", "--predict-every", "0.3"], "--predict-every"),
    (["--checkpoint", "TEXT", "--seed", "99999999999"], "--seed"),
    (["--checkpoint", "TEXT", "--out", "FILE"], "not a directory"),
    (["--checkpoint", "TEXT", "--location", "i405"], "i405"),
])
def test_live_bad_arguments(tmp_path, capsys, args, mentions):
    (tmp_path / "DIR").mkdir()
    (tmp_path / "FILE").write_text("mine")
    (tmp_path / "TEXT").write_text("not a checkpoint")
    names = {"TEXT": "x.pt", "DIR": "DIR", "MISSING": "missing.pt", "FILE": "FILE"}
    if (tmp_path / "TEXT").exists():
        (tmp_path / "TEXT").rename(tmp_path / "x.pt")
    args = [str(tmp_path / names[a]) if a in names else a for a in args]
    out = [] if "--out" in args else ["--out", str(tmp_path / "live")]
    assert main(["live"] + args + out) == 2
    _one_line_error(capsys, "study live", mentions if mentions not in names else names[mentions])
    assert not (tmp_path / "live").exists() and (tmp_path / "FILE").read_text() == "mine"


def test_live_without_a_checkpoint_uses_the_shipped_model_or_says_none_is(tmp_path, capsys, monkeypatch):
    import study.shipped

    monkeypatch.setattr(study.shipped, "MODELS_DIR", tmp_path / "models")  # nothing shipped here
    assert main(["live", "--location", "i80", "--out", str(tmp_path / "live")]) == 2
    _one_line_error(capsys, "study live", "no model is shipped for i80")
    assert not (tmp_path / "live").exists()


@pytest.mark.parametrize("args,prog,mentions", [
    (["sweep", "cross-period", "--trials", "lstm:huge:1e-3:cosine"], "study sweep", "no size 'huge'"),
    (["sweep", "cross-period", "--trials", "lstm:paper:2:cosine"], "study sweep", "rate in (0, 1)"),
    (["sweep", "cross-period", "--trials", "lstm:paper"], "study sweep", "model:size:lr:schedule"),
    (["sweep", "cross-period", "--trials", "lstm:paper:1e-3:cosine:grl=0.3"], "study sweep", "'lstm' has none"),
    (["sweep", "cross-period", "--trials", "gcn_transformer_da:d64:1e-3:cosine:gamma=3"], "study sweep", "grl=G"),
    (["sweep", "cross-period", "--trials", "gcn_transformer_da:d64:1e-3:cosine:dw=-1"], "study sweep", "[0, 10]"),
    (["sweep", "cross-period", "--workers", "0"], "study sweep", "--workers"),
    (["results", "DIR"], "study results", "no tables.json"),
    (["results", "DIR", "--out", "DIR"], "study results", "is a directory"),
    (["ship", "DIR", "--name", "x"], "study ship", "not a finished study cell"),
    (["ship", "DIR", "--name", "a/b"], "study ship", "--name"),
    (["ship", "DIR"], "study ship", "--name"),
])
def test_sweep_results_ship_bad_arguments(tmp_path, capsys, args, prog, mentions):
    (tmp_path / "DIR").mkdir()
    args = [str(tmp_path / a) if a == "DIR" else a for a in args]
    assert main(args) == 2
    _one_line_error(capsys, prog, mentions)
    assert [p.name for p in tmp_path.iterdir()] == ["DIR"] and not any((tmp_path / "DIR").iterdir())


def test_clis_are_built_from_the_config_dataclasses(capsys):
    """Every field of StudyConfig and LiveConfig is an option whose help is the field's docstring
    and whose default is the field's default: the CLI and the dataclasses cannot drift."""
    import dataclasses

    from gen.args import field_docs
    from study.live import LiveConfig
    from study.catalogue import StudyConfig

    for argv, cls in ((["--help"], StudyConfig), (["live", "--help"], LiveConfig)):
        with pytest.raises(SystemExit):
            main(argv)
        text = " ".join(capsys.readouterr().out.split())
        docs = field_docs(cls)
        assert set(docs) == {f.name for f in dataclasses.fields(cls)}  # every field documented
        for name, doc in docs.items():
            words = doc.rstrip(".").split()
            assert " ".join(words[:6]).lower() in text.lower(), (cls.__name__, name)
    from study.cli import LIVE_OPTIONS, Parser, add_config_args

    p = Parser(prog="x")
    add_config_args(p, LiveConfig, LIVE_OPTIONS)
    a = p.parse_args(["--checkpoint", "m.pt"])
    from gen.args import config_from_args
    from pathlib import Path

    assert config_from_args(LiveConfig, a) == LiveConfig(checkpoint=Path("m.pt"))


@pytest.mark.slow
def test_data_volume_curve_on_shared_subset(tmp_path):
    """--volume: the labelled real target windows plus K times as many simulated ones, per K."""
    path = need_shared("ngsim", "us101_subset_metric.csv.gz")
    out = tmp_path / "vol"
    assert main(["sim-to-real", "--quick", "--seeds", "0", "--models", "const_vel,lstm", "--ngsim", str(path),
                 "--volume", "0,1,3", "--no-progress", "--out", str(out)]) == 0
    js = json.loads((out / "tables.json").read_text())
    curve = js["volume"]["1/lstm"]
    assert [p["K"] for p in curve] == [0.0, 1.0, 3.0]
    results = [json.loads(p.read_text()) for p in sorted((out / "cells").rglob("result.json"))]
    assert {r["cell"]["setting"] for r in results} == {"target+0x-sim", "target+1x-sim", "target+3x-sim"}
    assert {r["cell"]["model"] for r in results} == {"lstm"}  # constant velocity is not on the curve
    for r in results:
        k, d = float(r["cell"]["setting"][7:-5]), r["train_data"]
        n = d["target_labelled_windows"]
        assert d["sim_windows"] == min(round(k * n), d["sim_pool"])  # K times the labelled real windows, or the pool
        # K > 0: each step a batch of real windows as at K = 0, plus as many simulated ones
        assert r["key"]["train_config"].get("source_batch", 0) == (r["key"]["train_config"]["batch_size"] if k > 0 else 0)
    assert (out / "volume.png").stat().st_size > 0
    assert "Data-volume curve" in (out / "tables.md").read_text()


@pytest.mark.slow
def test_a_shipped_cell_reloads_and_reproduces_its_card(cross_period, tmp_path):
    """study ship: a small weights-only file with its card; reloaded, it gives the card's figures on
    the real test block within 1e-4, and it is the site's default for study live."""
    from model.checkpoint import load_checkpoint
    from study.shipped import default_checkpoint, index, real_test_figures, ship

    ngsim = need_shared("ngsim", "us101_subset_metric.csv.gz")
    cell = next((cross_period / "cells" / "source+target" / "gcn_transformer_da").glob("lab1-seed0-*"))
    models = tmp_path / "models"
    path = ship(cell, "test-da", "us101", ngsim, models_dir=models)
    assert path.stat().st_size < 10 * 1024 * 1024
    card = index(models)["models"]["test-da"]
    assert card["command"].startswith("study cross-period --preset quick") and card["real_test_block"]["windows"] > 0
    again = real_test_figures(path, ngsim)
    for k in ("ade", "fde", "rmse_average"):
        assert again[k] == pytest.approx(card["real_test_block"][k], abs=1e-4)
    assert default_checkpoint("us101", models) == path
    with pytest.raises(ValueError, match="no model is shipped for i80"):
        default_checkpoint("i80", models)
    model, _, ck = load_checkpoint(path)  # weights-only load
    assert ck.optimizer is None and ck.last_state is None and ck.model == "gcn_transformer_da"
    assert (models / "test-da.md").read_text().startswith("# test-da")


def test_a_finished_cell_is_found_again_when_its_key_holds_tuples():
    """Keys are stored as JSON (tuples become lists): the per-model rates of a preset, a tuple of
    pairs, must not make a finished cell look missing after a restart."""
    from study.cells import same_key

    key = {"preset": {"model_lr": (("grip", 3e-3), ("cnn_lstm", 3e-3)), "none": ()}, "seed": 0}
    stored = json.loads(json.dumps(key))
    assert stored != key and same_key(stored, key)
    assert not same_key({**stored, "seed": 1}, key) and not same_key(None, key)


def test_the_standard_preset_trains_each_model_at_its_measured_rate():
    from model import registry
    from study.catalogue import PRESETS, preset_train_config

    p = PRESETS["standard"]
    lr = {m: preset_train_config(p, False, "fp32", m).lr for m in registry.REGISTRY}
    assert lr["gcn_transformer"] == lr["gcn_transformer_da"] == p.lr == 1e-3  # the paired models alike
    assert all(lr[m] == 1e-3 for m in ("lstm", "cnn_lstm", "grip", "transformer"))  # docs/models.md: each model's best
    assert registry.SIZES["standard"]["grip"] == {}  # GRIP at the paper's size
    tc = preset_train_config(p, False, "fp32", "grip")
    assert (tc.schedule, tc.warmup_steps, tc.clip_grad_norm, tc.val_metric) == ("cosine", 40, 1.0, "rmse_average")
    assert {m for m, _ in p.model_lr} <= set(registry.REGISTRY)


def test_another_models_rate_leaves_a_cells_key_alone(monkeypatch):
    """A cell's key holds its own rate (its training config), not the preset's table of rates:
    setting one model's rate retrains that model's cells only."""
    from dataclasses import replace

    from model import registry
    from study import catalogue, cells
    from study.data import StudyData

    cfg = catalogue.StudyConfig(study="cross-period", out=None, preset="standard")
    p = catalogue.PRESETS["standard"]

    def key(model):
        cell = cells.Cell("source+target", model, 0, 1.0)
        tc = catalogue.preset_train_config(catalogue.PRESETS["standard"], False, "fp32", model)
        return cells.cell_key(cfg, cell, {"source": ["a"], "target": ["b"]}, registry.make_config(model), tc)

    before = {m: key(m) for m in ("lstm", "grip")}
    monkeypatch.setitem(catalogue.PRESETS, "standard", replace(p, model_lr=(*p.model_lr, ("lstm", 3e-4))))
    assert key("grip") == before["grip"] and key("lstm") != before["lstm"]


@pytest.mark.parametrize("provenance", ["sumo (simulated)", "ngsim (real)"])
def test_one_protocol_whatever_the_targets_provenance(provenance):
    """The same selection rule and domain-loss weighting for a simulated or a real target: the
    target's labelled validation windows where the cell has any, else the source's; the domain
    loss class-balanced; the adapted model's recipe parameters from the preset."""
    from dataclasses import replace

    from study import catalogue, cells
    from study.data import StudyData
    from study.splits import DomainSplit
    from tests.test_models import scenes_fixture

    sc = scenes_fixture()
    third = len(sc) // 3
    parts = [sc.subset(slice(k * third, (k + 1) * third)) for k in range(3)]
    src = DomainSplit("source", "S", "sumo (simulated)", "r", *parts)
    tgt = DomainSplit("target", "T", provenance, "r", *parts)
    data = StudyData(src, tgt, None)
    for lab, want in ((1.0, "target validation"), (0.1, "target validation"), (0.0, "source validation")):
        cd = cells.cell_data(cells.Cell("source+target", "gcn_transformer_da", 0, lab), data)
        assert cd.info["selection"] == want
        if lab == 0.0:
            assert len(cd.val) == len(src.val)
        else:  # the labelled target validation windows alone
            assert len(cd.val) < len(src.val) + len(tgt.val) and np.all(cd.val.fut_mask[:, 0].any(1))
    p = replace(catalogue.PRESETS["quick"], grl_max=0.3, domain_weight=0.2)
    tc = catalogue.preset_train_config(p, False, "fp32", "gcn_transformer_da")
    assert (tc.grl_max, tc.domain_weight, tc.domain_balance) == (0.3, 0.2, True)
    cfg = catalogue.StudyConfig(study="cross-period", out=None, preset="quick")
    assert cfg.labelled == [0.0, 0.1, 1.0]  # the paper's regime by default
    key = cells.cell_key(cfg, cells.Cell("source+target", "lstm", 0, 1.0), {}, registry_config("lstm"), tc)
    assert key["selection"] == catalogue.SELECTION and key["protocol"] == catalogue.PROTOCOL_VERSION >= 3


def registry_config(model):
    from model import registry

    return registry.make_config(model, registry.TINY[model])


def test_the_converged_preset_trains_to_a_plateau_on_a_fixed_evaluation_schedule():
    from study.catalogue import PRESETS, preset_train_config

    p = PRESETS["converged"]
    tc = preset_train_config(p, False, "fp32", "gcn_transformer_da")
    assert (tc.stop, tc.plateau_share, tc.plateau_tol) == ("plateau", 0.5, 0.01)  # the last half against the first
    assert tc.steps_per_epoch == 100 and tc.epochs * tc.steps_per_epoch == 6000 and tc.min_epochs == 20
    assert tc.grl_ramp_steps == 2000 <= tc.min_epochs * tc.steps_per_epoch  # full reversal before any stop
    from study.catalogue import preset_key

    assert "plateau_share" in preset_key(p) and "plateau_share" not in preset_key(PRESETS["standard"])
    assert PRESETS["standard"].stop == "patience"  # the standard preset's cells keep their recipe


def test_curve_csv_round_trip_and_the_study_png(tmp_path):
    from study.curves import curve_csv, plot_curves, read_curve, write_curve

    log = [{"epoch": 1, "steps": 5, "step": 5, "train_mse_m2": 1.5, "val_rmse_average_m": 2.25, "val_ade_m": 1.0,
            "grl_lambda": 0.1},
           {"epoch": 2, "steps": 5, "step": 10, "train_mse_m2": 1.25, "val_rmse_average_m": 2.0, "val_ade_m": 0.9}]
    rows = read_curve(curve_csv(log))
    assert rows[0] == {"step": 5.0, "epoch": 1.0, "train_mse_m2": 1.5, "val_rmse_average_m": 2.25, "val_ade_m": 1.0,
                       "grl_lambda": 0.1}
    assert "grl_lambda" not in rows[1]
    write_curve(tmp_path, log)
    assert read_curve((tmp_path / "curve.csv").read_text()) == rows
    plot_curves(tmp_path / "c.png", {"a": rows}, "t")
    assert (tmp_path / "c.png").stat().st_size > 1000


@pytest.mark.slow
def test_a_run_in_the_results_store_renders_the_same_page_and_resumes_without_training(cross_period, tmp_path, monkeypatch):
    """The store holds a run's small files only; `study results` from it on a "fresh clone" writes
    the page the run gives, byte for byte, and a study given --store on a new machine trains nothing
    that the store holds."""
    from study.store import store_run

    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(cross_period, a / "results" / "cp")
    store_run(cross_period, b / "results" / "cp")
    assert not list((b / "results").rglob("model.pt")) and not list((b / "results").rglob("*_errors.npz"))
    pages = []
    for root in (a, b):
        monkeypatch.chdir(root)
        assert main(["results", "results/cp", "--out", "docs/results.md"]) == 0
        pages.append({p.relative_to(root / "docs"): p.read_bytes() for p in (root / "docs").rglob("*") if p.is_file()})
    assert pages[0] == pages[1]
    out = tmp_path / "new"
    assert main(ARGS + ["--out", str(out), "--cache", str(cross_period / "cache"), "--store", str(b / "results" / "cp")]) == 0
    assert not list(out.rglob("model.pt"))  # every cell came from the store
    # a run stopped before its end has stored each cell it finished, as it finished
    import study.runner
    from study.catalogue import StudyConfig

    real, calls = study.runner.run_cell, []

    def stop_at_the_third(job, data):
        calls.append(job)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(job, data)

    monkeypatch.setattr(study.runner, "run_cell", stop_at_the_third)
    part, partial = tmp_path / "part", tmp_path / "partial-store"
    with pytest.raises(KeyboardInterrupt):
        study.runner.run_study(StudyConfig(study="cross-period", out=part, preset="quick", seeds=[0, 1],
                                           models=MODELS.split(","), labelled=[0.0, 1.0], cache=cross_period / "cache",
                                           store=partial), progress=False)
    stored = sorted(p.parent.relative_to(partial) for p in partial.rglob("result.json"))
    assert len(stored) == 2 and not (partial / "tables.json").exists()
    assert stored == sorted(p.parent.relative_to(part) for p in part.rglob("result.json"))
    # a rerun with a store lacking them stores the cells it finds finished before it trains any
    calls.clear()
    calls.extend([None, None])  # the next training call is the third: it stops the run at once
    fresh = tmp_path / "fresh-store"
    with pytest.raises(KeyboardInterrupt):
        study.runner.run_study(StudyConfig(study="cross-period", out=part, preset="quick", seeds=[0, 1],
                                           models=MODELS.split(","), labelled=[0.0, 1.0], cache=cross_period / "cache",
                                           store=fresh), progress=False)
    assert sorted(p.parent.relative_to(fresh) for p in fresh.rglob("result.json")) == stored
    assert (out / "tables.md").read_text().split("\nRun: ")[0] == (cross_period / "tables.md").read_text().split("\nRun: ")[0]


@pytest.mark.slow
def test_the_committed_results_page_re_renders_from_the_committed_store_byte_for_byte(tmp_path, monkeypatch):
    """docs/results.md and its figures, as committed (HEAD), are what the command the page names
    writes from the committed results store, run in a copy of HEAD's docs/ and results/ as a fresh
    clone has them."""
    import re
    import shlex
    import subprocess
    import tarfile
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (repo / ".git").exists():
        pytest.skip("needs the git checkout: the committed docs/ and results/ are read from HEAD")
    archive = tmp_path / "head.tar"
    subprocess.run(["git", "-C", str(repo), "archive", "-o", str(archive), "HEAD", "docs", "results"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(tmp_path / "head", filter="data")
    page = (tmp_path / "head" / "docs" / "results.md").read_text()
    cmd = shlex.split(re.search(r"Written by `study (results [^`]+)`", page).group(1))
    assert cmd[0] == "results" and "--out" in cmd and cmd[cmd.index("--out") + 1] == "docs/results.md"
    shutil.copytree(tmp_path / "head", tmp_path / "clone")
    monkeypatch.chdir(tmp_path / "clone")
    assert main(cmd) == 0

    def files(root):
        return {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}

    got, want = files(tmp_path / "clone" / "docs"), files(tmp_path / "head" / "docs")
    differ = sorted(str(k) for k in set(got) | set(want) if got.get(k) != want.get(k))
    assert not differ, f"docs/ differs from a re-render ({differ}): run `study {' '.join(cmd)}` and commit docs/"
