"""No user file lost or silently corrupted (issue 35): the ownership rule (a command replaces only
files its record proves it wrote), completeness from content, strict NGSIM values, every read file
checked where it is opened, writes in order, checks before work and the same bytes. Each table
case checks the exit code, one error line naming the argument or file, no traceback, and that no
file the command did not write was lost or changed."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gen.calibration.cli import main as calibrate_main
from gen.calibration.report_cli import main as report_main
from gen.cli import main as scenes_main
from gen.inputs import InputError, load_npz, load_text_table, read_json, read_parquet
from gen.ngsim.cli import main as ngsim_main
from gen.ngsim.read import NgsimFormatError, read_ngsim
from gen.ngsim.write import write_raw
from gen.output import LEDGER, OutputError, claim, file_record, is_complete, owned_outputs
from gen.traffic.macro import REAL_FILES, macro_files, read_pairs
from study.cli import main as study_main
from tests.factories import make_table, tiny_field
from tests.test_ngsim import three_period_table

SHORT = ["--minutes", "0.3", "--warmup-s", "30", "--no-progress"]
"""A real gen-scenes run of about a second."""


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its bytes (directories: None)."""
    return {str(p.relative_to(root)): (None if p.is_dir() else p.read_bytes()) for p in sorted(root.rglob("*"))}


def refused(main, argv, capsys, *needles: str) -> str:
    """``main(argv)`` exits 2 with one error line holding every needle, and no traceback."""
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def kept(root: Path, before: dict, written: set[str] = frozenset()) -> None:
    """Every file of ``before`` is still there with its bytes, but those the command wrote."""
    now = snapshot(root)
    lost = [k for k, v in before.items() if k not in written and now.get(k, "gone") != v]
    assert lost == [], lost


@pytest.fixture
def work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


# ---------------------------------------------------------------- 1. --overwrite and run directories


def test_overwrite_never_removes_a_users_file_whatever_its_name(work, capsys):
    """Reproduction 1: a user's scenario/mine.xml and meta.json of {} survive --overwrite."""
    out = work / "u"
    (out / "scenario").mkdir(parents=True)
    (out / "scenario" / "mine.xml").write_text("x\n")
    (out / "meta.json").write_text("{}\n")
    before = snapshot(work)
    refused(scenes_main, ["--minutes", "1", "--overwrite", "--out", str(out)], capsys, "--out", "meta.json",
            "scenario/mine.xml")
    kept(work, before)


def test_a_run_is_replaced_only_where_every_file_is_recorded_unchanged(work, capsys):
    """A finished run: changing one of its files (or adding one under any name) makes it a
    user's directory, refused even with --overwrite; its own files are replaced."""
    out = work / "run"
    assert scenes_main(SHORT + ["--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert sorted(meta["written"]) == sorted(file_record(out))  # every file but meta.json, scenario/ too
    assert "scenario/site.net.xml" in meta["written"]
    for name, damage in (("scenario/site.rou.xml", b"<!-- edited -->"), ("trajectories.parquet", b"!")):
        original = (out / name).read_bytes()
        (out / name).write_bytes(original + damage)
        before = snapshot(work)
        refused(scenes_main, SHORT + ["--seed", "1", "--overwrite", "--out", str(out)], capsys, name)
        kept(work, before)
        (out / name).write_bytes(original)
    assert scenes_main(SHORT + ["--seed", "1", "--overwrite", "--out", str(out)]) == 0
    assert json.loads((out / "meta.json").read_text())["seed"] == 1


def test_completeness_is_from_content_not_meta_json(work, capsys):
    """Reproduction 8: a run missing (or with a changed) recorded file is not complete: the
    rerun makes it again instead of skipping it."""
    out = work / "run"
    assert scenes_main(SHORT + ["--out", str(out)]) == 0
    good = (out / "scenes.npz").read_bytes()
    assert is_complete(out)
    (out / "scenes.npz").unlink()
    assert not is_complete(out)
    capsys.readouterr()
    assert scenes_main(SHORT + ["--out", str(out)]) == 0
    assert "already complete" not in capsys.readouterr().err
    assert (out / "scenes.npz").read_bytes() == good
    assert scenes_main(SHORT + ["--out", str(out)]) == 0
    assert "already complete, skipped" in capsys.readouterr().err


def test_gen_scenes_twice_with_one_seed_gives_the_same_bytes_everywhere(work):
    """Reproduction 10: every file, scenario/site.net.xml included (no timestamp, no temporary
    directory's path or PID), is the same bytes in two runs to two places."""
    assert scenes_main(SHORT + ["--ngsim-txt", "--out", str(work / "a")]) == 0
    assert scenes_main(SHORT + ["--ngsim-txt", "--out", str(work / "deeper" / "b")]) == 0
    a, b = snapshot(work / "a"), snapshot(work / "deeper" / "b")
    assert a == b
    net = (work / "a" / "scenario" / "site.net.xml").read_text()
    assert "generated on" not in net and ".tmp-" not in net and str(work) not in net


# ---------------------------------------------------------------- 2. loose outputs: the ledger


def test_ledger_claim_note_and_stale_outputs(tmp_path):
    """The one rule for loose files: a user's file (any name) is refused; a recorded file is
    replaced; a recorded file edited since is a user's; outputs of earlier settings go."""
    d = tmp_path / "out"
    d.mkdir()
    (d / "tables.md").write_text("the user's\n")
    with pytest.raises(OutputError, match="tables.md exists and was not written by study"):
        with owned_outputs(d, ("tables.md", "*.csv"), "study"):
            pytest.fail("the body ran before the check")
    (d / "tables.md").unlink()
    with owned_outputs(d, ("tables.md", "*.csv"), "study"):
        (d / "tables.md").write_text("one\n")
        (d / "old-setting.csv").write_text("1\n")
    assert set(json.loads((d / LEDGER).read_text())) == {"tables.md", "old-setting.csv"}
    (d / "notes.csv").write_text("the user's\n")
    with pytest.raises(OutputError, match="notes.csv"):
        with owned_outputs(d, ("tables.md", "*.csv"), "study"):
            pass
    (d / "notes.csv").unlink()
    with owned_outputs(d, ("tables.md", "*.csv"), "study"):
        (d / "tables.md").write_text("two\n")
    assert not (d / "old-setting.csv").exists()  # an earlier setting's, provably ours: removed
    (d / "tables.md").write_text("edited by hand\n")
    with pytest.raises(OutputError, match="or has changed since"):
        claim([d / "tables.md"], "--out", "study")


def _finished_cell(root: Path, result: dict | str | None = None) -> Path:
    """A study run with one finished cell: a real (shipped) checkpoint and a result.json."""
    cell = root / "run" / "cells" / "source+target" / "lstm" / "lab1-seed0-abc"
    cell.mkdir(parents=True)
    shutil.copyfile(Path(__file__).parents[1] / "study" / "models" / "i80-lstm.pt", cell / "model.pt")
    figs = {"windows": 10, "rmse": {"5s": 1.0}, "rmse_average": 0.5, "ade": 0.4, "fde": 0.9}
    if result is None:
        result = {"cell": {"setting": "source+target", "model": "lstm", "labelled": 1.0, "seed": 0},
                  "source_test": figs, "target_test": figs}
    (cell / "result.json").write_text(result if isinstance(result, str) else json.dumps(result))
    return cell


def test_study_ship_in_order_and_never_over_a_shipped_name(work, capsys, monkeypatch):
    """Reproductions 4 (ship of a short cell, of a result.json of {}) and 5 (weights written
    first; --name of a shipped model replaced silently)."""
    import study.shipped

    models = work / "models"
    monkeypatch.setattr(study.shipped, "MODELS_DIR", models)
    cell = _finished_cell(work)
    assert study_main(["ship", str(cell), "--name", "m1"]) == 0
    assert sorted(p.name for p in models.iterdir()) == [LEDGER, "index.json", "m1.md", "m1.pt"]
    before = snapshot(work)
    refused(study_main, ["ship", str(cell), "--name", "m1"], capsys, "--name m1", "--overwrite")
    kept(work, before)
    assert study_main(["ship", str(cell), "--name", "m1", "--overwrite"]) == 0
    (models / "m1.md").write_text("my own notes on m1\n")
    before = snapshot(work)
    refused(study_main, ["ship", str(cell), "--name", "m1", "--overwrite"], capsys, "m1.md", "not written by study ship")
    kept(work, before)
    cases = [(_finished_cell(work / "empty", "{}"), "result.json"),
             (_finished_cell(work / "half", {"cell": {"setting": "s", "labelled": 1, "seed": 0}, "source_test": {},
                                             "target_test": {}}), "result.json"),
             (_finished_cell(work / "bad", "{not json"), "result.json")]
    short = work / "short"
    short.mkdir()
    (short / "model.pt").write_bytes((cell / "model.pt").read_bytes())
    (short / "result.json").write_text((cell / "result.json").read_text())
    for c, needle in cases:
        before = snapshot(work)
        refused(study_main, ["ship", str(c), "--name", "m2"], capsys, needle)
        kept(work, before)
    assert study_main(["ship", "short", "--name", "m3"]) == 0  # no run above it: shipped, no command on its card
    assert "Command of the run: not recorded" in (models / "m3.md").read_text()
    assert not (models / "m2.pt").exists() and "m2" not in json.loads((models / "index.json").read_text())["models"]


def test_study_results_keys_runs_by_path_and_refuses_a_users_page(work, capsys):
    """Reproductions 2 (study results --out replaces any file) and 7 (A/run, B/run)."""
    from study.results import labels

    (work / "notes.md").write_text("my notes\n")
    before = snapshot(work)
    refused(study_main, ["results", "nowhere", "--out", "notes.md"], capsys, "notes.md", "not written by study results")
    kept(work, before)
    assert labels([Path("A/run"), Path("B/run")]) == ["A-run", "B-run"]
    assert labels([Path("A/run"), Path("B/other")]) == ["run", "other"]
    with pytest.raises(ValueError, match="given twice"):
        labels([Path("A/run"), Path("A/run")])
    (work / "run").mkdir()
    (work / "run" / "tables.json").write_text('{"summary": {}, "cells": ["cells/x"]}')
    refused(study_main, ["results", "run", "--out", "page.md"], capsys, "result.json")  # not a traceback
    (work / "run" / "tables.json").write_text("[1]")
    refused(study_main, ["results", "run", "--out", "page.md"], capsys, "tables.json")
    assert not (work / "page.md").exists()


def test_study_commands_check_outputs_and_inputs_before_work(work, capsys, monkeypatch):
    """Reproductions 2 (study tables, study live), 9 (--out of study live, --ngsim of
    sim-to-real) and 11 (--cache FILE): refused before any simulation or training."""
    import study.runner

    monkeypatch.setattr(study.runner, "run_study", lambda *a, **k: pytest.fail("the study started"))
    d = work / "d"
    d.mkdir()
    (d / "tables.md").write_text("mine\n")
    (d / "live.json").write_text("{}\n")
    (work / "cache-file").write_text("x")
    (work / "trunc.csv.gz").write_bytes(gzip.compress(b"Vehicle_ID,Frame_ID\n" * 100)[:30])
    before = snapshot(work)
    quick = ["cross-period", "--quick", "--models", "lstm", "--seeds", "0"]
    refused(study_main, quick + ["--out", str(d)], capsys, "tables.md", "not written by study")
    refused(study_main, quick + ["--out", str(work / "e"), "--cache", "cache-file"], capsys, "--cache")
    refused(study_main, ["sim-to-real", "--quick", "--ngsim", "trunc.csv.gz", "--out", str(work / "e")], capsys,
            "trunc.csv.gz")
    refused(study_main, ["live", "--minutes", "1", "--out", str(d)], capsys, "live.json", "not written by study live")
    refused(study_main, ["live", "--minutes", "1", "--out", "cache-file"], capsys, "--out")
    kept(work, before)
    assert not (work / "e").exists()


def test_calibration_report_and_calibrate_refuse_damaged_fields_before_writing(work, capsys):
    """Reproduction 4 (a truncated .txt.gz: calibrate left a journal, calibration-report an empty
    --out) and 2 (calibration-report replaced a user's calibration.md)."""
    macro = work / "macro"
    macro.mkdir()
    for loc, per in REAL_FILES:
        for name in macro_files(loc, per):
            tiny_field(macro / name)
    trunc = macro / macro_files("i80", "0400-0415")[0]
    good = trunc.read_bytes()
    trunc.write_bytes(gzip.compress(b"1 2 3\n" * 400)[:25])
    before = snapshot(work)
    refused(report_main, ["--macro", str(macro), "--periods", "i80:0400-0415", "--runs", "runs", "--out", "rep"],
            capsys, "--macro", trunc.name)
    refused(calibrate_main, ["--macro", str(macro), "--periods", "i80:0400-0415", "--out", "c.json"], capsys,
            "--macro", trunc.name)
    refused(scenes_main, ["--replay", "--macro", str(macro), "--period", "0400-0415", "--minutes", "1"], capsys,
            "--macro", trunc.name)
    kept(work, before)
    assert sorted(p.name for p in work.iterdir()) == ["macro"]  # no journal, no results file, no --out
    trunc.write_bytes(good)
    (work / "rep").mkdir()
    (work / "rep" / "calibration.md").write_text("my report\n")
    empty = work / "pairs.parquet"
    pd.DataFrame({"time_headway": pd.Series([], dtype=float), "space_headway": pd.Series([], dtype=float)}).to_parquet(empty)
    before = snapshot(work)
    refused(report_main, ["--macro", str(macro), "--periods", "i80:0400-0415", "--pairs", str(empty), "--out", "rep"],
            capsys, "--pairs", "pairs.parquet")
    refused(report_main, ["--macro", str(macro), "--periods", "i80:0400-0415", "--runs", "runs", "--out", "rep"],
            capsys, "calibration.md", "not written by calibration-report")
    kept(work, before)


def test_bounded_up_front(work, capsys):
    """Reproduction 9: --replications 100000000, and --minutes a jammed section could not hold in
    memory, are refused before anything is built."""
    refused(scenes_main, ["--replications", "100000000"], capsys, "--replications")
    from gen.simulate import RunSpec, memory_bytes

    mem = memory_bytes()
    spec = RunSpec("i80", "congested", None, 1440.0, 0, work / "x")
    if mem is not None and spec.recording_bytes() > mem:
        refused(scenes_main, ["--minutes", "1440"], capsys, "--minutes 1440", "GiB")
    assert list(work.iterdir()) == []


def test_a_users_temporary_looking_directory_is_left_alone(work, capsys):
    """Reproduction 11: a user's .NAME.tmp-<dead pid>/ beside --out (no marker) is not removed."""
    import subprocess

    dead = subprocess.Popen(["true"])
    dead.wait()
    mine = work / f".run.tmp-{dead.pid}"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work\n")
    assert scenes_main(SHORT + ["--out", str(work / "run")]) == 0
    assert (mine / "thesis.tex").read_text() == "years of work\n"


# ---------------------------------------------------------------- 3. strict NGSIM values


def _raw(work: Path, table=None, name="trajectories-0400-0415.txt") -> Path:
    write_raw(three_period_table() if table is None else table, work / name)
    return work / name


def _edit(path: Path, line: int, col: int, value: str, out: Path) -> Path:
    lines = path.read_text().splitlines()
    f = lines[line].split()
    f[col] = value
    lines[line] = " ".join(f)
    out.write_text("\n".join(lines) + "\n")
    return out


RAW_CASES = [  # (column index of the 18, value, the column named)
    (0, str(2**32 + 1), "Vehicle_ID"),
    (0, "31.5", "Vehicle_ID"),
    (0, "-3", "Vehicle_ID"),
    (1, "1.5", "Frame_ID"),
    (13, "300", "Lane_ID"),
    (13, "-1", "Lane_ID"),
    (10, "258", "v_Class"),
    (14, "1e11", "Preceding"),
    (15, "-2", "Following"),
    (12, "nan", "v_Acc"),
    (12, "inf", "v_Acc"),
    (12, "1e308", "v_Acc"),
    (11, "-5", "v_Vel"),
    (8, "1e30", "v_Length"),
    (9, "-1", "v_Width"),
    (16, "-4", "Space_Headway"),
    (17, "nan", "Time_Headway"),
]


@pytest.mark.parametrize("col,value,named", RAW_CASES)
def test_ngsim_values_out_of_range_are_refused_not_cast(work, capsys, col, value, named):
    """Reproduction 3: each value that used to wrap, truncate or pass is refused with file, line
    and column named; nothing is written."""
    src = _raw(work)
    bad = _edit(src, 41, col, value, work / "i80-bad.txt")
    before = snapshot(work)
    refused(ngsim_main, [str(bad), "--out", "o"], capsys, "i80-bad.txt", "line 42", repr(named))
    kept(work, before)
    assert not (work / "o").exists()


def test_ngsim_rows_of_two_files_compared(work, capsys):
    """Reproduction 3: a file and a shifted copy of it disagree on every shared (vehicle, frame):
    refused naming both; the same file twice: its rows dropped as duplicates and counted."""
    t = three_period_table()
    a = _raw(work, t, "i80-a.txt")
    shifted = t.copy()
    shifted["local_y_m"] = shifted["local_y_m"] + 3.0
    b = _raw(work, shifted, "i80-b.txt")
    before = snapshot(work)
    refused(ngsim_main, [str(a), str(b), "--out", "o"], capsys, "i80-a.txt", "i80-b.txt", "local_y_m")
    kept(work, before)
    shutil.copyfile(a, work / "i80-a-again.txt")
    table, summary = read_ngsim([a, work / "i80-a-again.txt"])
    assert len(table) == len(t) and summary.duplicates_dropped == len(t)


# ---------------------------------------------------------------- 4. damaged inputs: a property test


def _damaged(data: bytes, rng: np.random.Generator) -> bytes:
    """``data`` truncated at a random point, or with a few random bytes flipped."""
    if rng.random() < 0.5:
        return data[: int(rng.integers(0, len(data)))]
    b = bytearray(data)
    for i in rng.integers(0, len(b), size=int(rng.integers(1, 4))):
        b[i] ^= int(rng.integers(1, 256))
    return bytes(b)


def _kinds(work: Path) -> dict:
    """One good file of each kind a command reads, and how it is read."""
    from gen.scenes import load_scenes
    from study.paired import WindowErrors

    assert scenes_main(SHORT + ["--out", str(work / "run")]) == 0
    WindowErrors(np.ones((3, 25)), np.ones((3, 25), bool), np.array(["a", "b", "c"]), np.arange(3), 0.2).save(
        work / "target_test_errors.npz")
    pd.DataFrame({"time_headway": [1.0, 2.0, 3.0], "space_headway": [10.0, 20.0, 30.0]}).to_parquet(work / "pairs.parquet")
    (work / "result.json").write_text(json.dumps({"cell": {"setting": "s"}, "source_test": {}, "target_test": {}}))
    tiny_field(work / "field.txt.gz")
    (work / "field.txt.gz").write_bytes(gzip.compress(("\n".join(" ".join("1.5" for _ in range(20)) for _ in range(20))
                                                      + "\n").encode(), mtime=0))
    gz = work / "i80-x.txt.gz"
    raw = _raw(work, make_table({1: [(f, 1.8, 10.0 + f, 1) for f in range(1, 120)]}, "i80", "0400-0415"), "i80-x.txt")
    gz.write_bytes(gzip.compress(raw.read_bytes(), mtime=0))
    return {
        work / "run" / "scenes.npz": load_scenes,
        work / "target_test_errors.npz": WindowErrors.load,
        work / "pairs.parquet": read_pairs,
        work / "result.json": lambda p: read_json(p, "a result", ("cell",)),
        work / "field.txt.gz": load_text_table,
        gz: lambda p: read_ngsim([p]),
        raw: lambda p: read_ngsim([p]),
        work / "run" / "trajectories.parquet": read_parquet,
        work / "run" / "meta.json": read_json,
    }


def test_random_damage_to_each_input_kind_is_one_line_or_harmless(work):
    """Truncation and byte flips (seeded, a few per kind): reading either succeeds or raises the
    one-line error naming the file (never another exception); the CLI-level cases are in the
    tables above."""
    rng = np.random.default_rng(35)
    kinds = _kinds(work)
    for path, read in kinds.items():
        good = path.read_bytes()
        read(path)  # the good file reads
        for _ in range(6):
            path.write_bytes(_damaged(good, rng))
            try:
                read(path)
            except (InputError, NgsimFormatError, OutputError) as e:
                msg = str(e)
                assert path.name in msg and "\n" not in msg, msg
            except Exception as e:  # noqa: BLE001 - the test is that nothing else escapes
                pytest.fail(f"{path.name}: {type(e).__name__}: {e}")
        path.write_bytes(good)


def test_damaged_cached_scenes_and_cell_errors_through_the_commands(work, capsys):
    """Reproduction 4 at command level: a truncated scenes.npz read by gen's loader and a
    truncated cell errors file read by study results give one line naming the file."""
    from gen.scenes import load_scenes

    assert scenes_main(SHORT + ["--out", str(work / "run")]) == 0
    f = work / "run" / "scenes.npz"
    f.write_bytes(f.read_bytes()[:200])
    with pytest.raises(InputError, match="scenes.npz"):
        load_scenes(work / "run")
    with pytest.raises(InputError, match="x.npz"):
        (work / "x.npz").write_bytes(b"PK\x03\x04" + b"\x00" * 40)
        load_npz(work / "x.npz")


def test_ctrl_c_while_a_command_starts_is_one_line(tmp_path):
    """Reproduction 4: a Ctrl-C during the start-up imports of a console script."""
    import subprocess
    import sys

    code = "import sys; sys.argv = ['/bin/gen-scenes']; import gen; raise KeyboardInterrupt"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                       env={"PYTHONPATH": str(Path(__file__).parents[1]), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 130 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "gen-scenes: interrupted while starting; nothing was written"


def test_a_checkpoint_read_back_saves_to_the_same_bytes(tmp_path):
    """Reproduction 10: a resumed cell's model.pt held other bytes than an unbroken one's though
    its values were equal: the pickle wrote values shared in memory (the best validation figure,
    also in the epoch log) as references, and the same values read back from the file apart."""
    import dataclasses

    import torch

    from model.checkpoint import Checkpoint

    ck = Checkpoint.load(Path(__file__).parents[1] / "study" / "models" / "i80-lstm.pt")
    best = 0.123456789
    log = [{"epoch": 1, "val_rmse_average_m": best, "note": "x" * 3}, {"epoch": 2, "val_rmse_average_m": 0.2}]
    shared = dataclasses.replace(ck, train_state={"epoch": 2, "best_val": best, "log": log, "done": False},
                                 last_state={k: v.clone() for k, v in ck.state_dict.items()})
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    shared.save(tmp_path / "a" / "model.pt")
    back = Checkpoint.load(tmp_path / "a" / "model.pt")  # the values as a resumed run holds them: none shared
    assert back.train_state == shared.train_state
    dataclasses.replace(back, last_state={k: v.clone() for k, v in back.state_dict.items()}).save(tmp_path / "b" / "model.pt")
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()
    assert torch.load(tmp_path / "b" / "model.pt", weights_only=True)["train_state"]["best_val"] == best


def test_a_set_written_in_order_is_all_old_or_all_new(tmp_path):
    """Reproductions 5 and 6: an interrupt while ``study live`` (or ``study ship``) writes its set
    leaves the earlier set as it was and no temporary behind; on success all are new and recorded."""
    from gen.output import written_in_order

    names = [tmp_path / n for n in ("live.json", "overlay.html", "overlay.gif")]
    with written_in_order(names, "study live") as tmp:
        for p in names:
            tmp[p].write_text("old " + p.name)
    with pytest.raises(KeyboardInterrupt):
        with written_in_order(names, "study live") as tmp:
            tmp[names[0]].write_text("new")
            raise KeyboardInterrupt
    assert [p.read_text() for p in names] == ["old " + p.name for p in names]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([LEDGER] + [p.name for p in names])
    with written_in_order(names, "study live") as tmp:
        for p in names:
            tmp[p].write_text("new")
    assert all(p.read_text() == "new" for p in names)
    claim(names, "--out", "study live")  # all recorded: replaceable
