"""Bad input to ``gen-scenes``, ``gen-ngsim``, ``calibrate`` and ``calibration-report``: one line
``COMMAND: error: ...`` naming the argument or file, exit 2, no traceback, nothing written or
deleted, and no simulation started; a user's files in ``--out`` survive; Ctrl-C exits 130 and
leaves nothing; a run that records nothing writes nothing; ``calibrate`` writes only where told."""

import gzip
import json
import os
import subprocess
from dataclasses import asdict
from pathlib import Path

import pytest

from gen.calibration.cli import main as calibrate_main
from gen.calibration.report_cli import main as report_main
from gen.cli import main as scenes_main
from gen.ngsim.cli import main as ngsim_main
from gen.ngsim.write import write_raw
from gen.output import STAGING_MARKER, file_record
from gen.scenes import WindowConfig
from gen.traffic.macro import REAL_FILES, macro_files
from tests.factories import make_table
from tests.test_ngsim import three_period_table, write_export

PROGS = {scenes_main: "gen-scenes", ngsim_main: "gen-ngsim", calibrate_main: "calibrate", report_main: "calibration-report"}


def snapshot(root: Path) -> dict[str, tuple]:
    """Every path under ``root`` with its size and modification time (dirs: None)."""
    return {str(p.relative_to(root)): (None if p.is_dir() else (p.stat().st_size, p.stat().st_mtime_ns))
            for p in root.rglob("*")}


def refused(main, argv, capsys, needle: str) -> str:
    """Run ``main(argv)`` in-process; assert exit 2 and one error line holding ``needle``."""
    capsys.readouterr()  # what earlier calls printed
    try:
        rc = main(argv)
    except SystemExit as e:  # a parser error must not escape as SystemExit
        pytest.fail(f"SystemExit({e.code}) escaped main")
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{PROGS[main]}: error: "), lines[0]
    assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def work(tmp_path, monkeypatch):
    """An empty working directory (default outputs land here); no simulation may start."""
    def boom(*a, **k):
        pytest.fail("a simulation started before the arguments were checked")

    import multiprocessing

    import gen.sumo_run
    import sumo_scenarios.build

    monkeypatch.setattr(gen.sumo_run, "record", boom)
    monkeypatch.setattr(sumo_scenarios.build, "build_scenario", boom)
    monkeypatch.setattr(multiprocessing, "get_context", boom)
    d = tmp_path / "work"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


def compose(defaults: dict, extra: list) -> list[str]:
    """``defaults`` (flag -> value) as arguments, a flag of ``extra`` replacing its default (its
    value None: left out), then the rest of ``extra``; ``--install`` cases stand alone."""
    if "--install" in extra:
        return list(extra)
    extra, opts = list(extra), dict(defaults)
    for flag in defaults:
        if flag in extra:
            i = extra.index(flag)
            opts[flag] = extra[i + 1]
            del extra[i:i + 2]
    return [x for k, v in opts.items() if v is not None for x in (k, v)] + extra


def sumo_meta(**kw) -> dict:
    """A finished gen-scenes run's meta.json (congested I-80, seed 0, 1 min, default warm-up)."""
    meta = {"source": "sumo", "simulated": True, "key": "0" * 16, "location": "i80", "period": "0500-0515",
            "congestion": 0.7, "seed": 0, "minutes": 1.0, "warmup_s": 300.0, "window": asdict(WindowConfig()),
            "files": ["trajectories.parquet", "scenes.npz", "meta.json"]}
    return meta | kw


def run_dir(path: Path, meta: dict | str, *extra: str) -> Path:
    """A run directory holding ``meta`` (a dict, with the record of the run files it wrote; or raw
    text), the run files and ``extra`` files (the user's: not in the record)."""
    path.mkdir(parents=True)
    (path / "trajectories.parquet").write_bytes(b"PAR1")
    if isinstance(meta, dict):
        meta = meta | {"written": file_record(path)}
    (path / "meta.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    for name in extra:
        (path / name).write_text("the user's own file\n")
    return path


# ------------------------------------------------------------------ gen-scenes


@pytest.mark.parametrize("argv,needle", [
    (["--minutes", "inf"], "--minutes"),
    (["--minutes", "nan"], "--minutes"),
    (["--minutes", "abc"], "--minutes"),
    (["--minutes", "1e9"], "--minutes"),
    (["--minutes", "0.001", "--warmup-s", "0"], "--minutes 0.001"),
    (["--minutes", "0.05"], "--minutes 0.05"),
    (["--warmup-s", "nan"], "--warmup-s"),
    (["--warmup-s", "-1"], "--warmup-s"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "99999999999"], "--seed"),
    (["--seed", "2147483647", "--replications", "2"], "--replications"),
    (["--replications", "0"], "--replications"),
    (["--workers", "0"], "--workers"),
    (["--executor", "spark"], "argument --executor: 'spark': choose local, ray or ray:ADDRESS"),
    (["--executor", "local:4"], "--executor"),
    (["--executor", "ray:"], "--executor"),
    (["--stride-s", "0"], "--stride-s"),
    (["--stride-s", "nan"], "--stride-s"),
    (["--congestion", "nan"], "--congestion"),
    (["--congestion", "inf"], "--congestion"),
    (["--congestion", "2"], "--congestion"),
    (["--location", "lankershim"], "lankershim"),
    (["--period", "9999-0000"], "9999-0000"),
    (["--period", "0400-0415", "--congestion", "0.5"], "--congestion"),
    (["--bogus"], "--bogus"),
    (["--replay"], "argument --replay: needs --macro DIR"),
    (["--replay", "--congestion", "0.5", "--macro", "."], "argument --replay: replays a recorded period"),
    (["--macro", "."], "argument --macro: is read only with --replay"),
    (["--replay-control", "sign"], "argument --replay-control: is read only with --replay"),
    (["--replay", "--macro", ".", "--replay-control", "both"], "argument --replay-control: invalid choice"),
    (["--replay", "--macro", "nowhere"], "--macro nowhere: not a folder"),
    (["--replay", "--macro", "."], "lacks NGSIM_US80_5pm_Velocity_Data.txt.gz"),
])
@pytest.mark.parametrize("with_out", [False, True])
def test_gen_scenes_bad_arguments(work, capsys, argv, needle, with_out):
    before = snapshot(work.parent)
    refused(scenes_main, argv + (["--out", str(work / "run")] if with_out else []), capsys, needle)
    assert snapshot(work.parent) == before


@pytest.mark.parametrize("make,argv,needle", [
    (lambda d: run_dir(d, "{not json"), [], "meta.json"),
    (lambda d: run_dir(d, "[1, 2]"), [], "meta.json"),
    (lambda d: run_dir(d, sumo_meta(), "notes.txt"), [], "notes.txt"),
    (lambda d: run_dir(d, sumo_meta(), "notes.txt"), ["--overwrite"], "notes.txt"),
    (lambda d: run_dir(d, sumo_meta(), "thesis.tex"), ["--seed", "3"], "thesis.tex"),
    (lambda d: run_dir(d, {"source": "ngsim", "simulated": False}), [], "gen-ngsim"),
    (lambda d: run_dir(d, sumo_meta(seed=5)), [], "seed: 5 there, 0 here"),
    (lambda d: run_dir(d, sumo_meta(minutes=15.0)), [], "minutes"),
    (lambda d: (d.mkdir(), (d / "notes.txt").write_text("mine"))[0], ["--overwrite"], "notes.txt"),
    (lambda d: (d.mkdir(), (d / "trajectories.parquet").write_text("?"))[0], [], "trajectories.parquet"),
    (lambda d: d.write_text("a file"), [], "not a directory"),
])
def test_gen_scenes_leaves_other_directories_alone(work, capsys, make, argv, needle):
    out = work / "run"
    make(out)
    before = snapshot(work.parent)
    refused(scenes_main, ["--minutes", "1", "--out", str(out), *argv], capsys, needle)
    assert snapshot(work.parent) == before


def test_gen_scenes_checks_every_replication_first(work, capsys):
    """The second seed's directory is someone else's: refused before the first seed runs."""
    run_dir(work / "reps" / "i80-0500-0515-s1", sumo_meta(seed=1), "notes.txt")
    before = snapshot(work.parent)
    refused(scenes_main, ["--minutes", "1", "--replications", "2", "--out", str(work / "reps")], capsys, "notes.txt")
    assert snapshot(work.parent) == before


def test_gen_scenes_interrupt_and_empty_runs_write_nothing(tmp_path, monkeypatch, capsys):
    import gen.sumo_run
    from gen.sumo_run import RunStats
    from gen.table import empty_table

    out = tmp_path / "run"
    args = ["--minutes", "0.5", "--warmup-s", "10", "--no-progress", "--out", str(out)]

    def interrupted(scenario, progress=True, state=None):
        assert (scenario.directory / "site.sumocfg").exists()  # the scenario was written in the staging directory
        raise KeyboardInterrupt

    monkeypatch.setattr(gen.sumo_run, "record", interrupted)
    assert scenes_main(args) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gen-scenes: interrupted")
    assert list(tmp_path.iterdir()) == []  # neither the run nor its hidden staging directory

    monkeypatch.setattr(gen.sumo_run, "record", lambda *a, **k: (empty_table(), RunStats()))
    assert "no vehicle entered" in refused(scenes_main, args, capsys, str(out))
    # one vehicle for 2 s: no complete 8 s window
    short = make_table({1: [(f, 1.8, 10.0 + f, 1) for f in range(20)]}, "i80", "0500-0515")
    monkeypatch.setattr(gen.sumo_run, "record", lambda *a, **k: (short, RunStats()))
    assert "no complete 8 s scene window" in refused(scenes_main, args, capsys, str(out))
    assert list(tmp_path.iterdir()) == []


def test_gen_scenes_replaces_only_its_own_runs(tmp_path, capsys):
    """A real short run: rerun skipped, another seed refused, --overwrite replaces it; a user's
    file beside a run stops any replacement; stale staging directories of dead runs are removed."""
    out = tmp_path / "run"
    base = ["--minutes", "0.3", "--warmup-s", "30", "--no-progress", "--out", str(out)]
    assert scenes_main(base) == 0
    first = (out / "trajectories.parquet").read_bytes()
    assert scenes_main(base) == 0 and "already complete, skipped" in capsys.readouterr().err
    refused(scenes_main, base + ["--seed", "1"], capsys, "seed: 0 there, 1 here")
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".run.tmp-{dead.pid}"
    alive = tmp_path / f".run.tmp-{os.getppid()}"  # a live process's: not ours to remove
    users = [tmp_path / f".run.tmp-{dead.pid + 1}", tmp_path / f".run.old-{dead.pid}"]  # no marker, no record
    for d in (stale, alive, *users):
        d.mkdir()
        (d / "meta.json").write_text("{}")
    for d in (stale, alive):
        (d / STAGING_MARKER).write_text("")
    assert scenes_main(base + ["--seed", "1", "--overwrite"]) == 0
    assert json.loads((out / "meta.json").read_text())["seed"] == 1
    assert (out / "trajectories.parquet").read_bytes() != first
    assert not stale.exists() and alive.exists()
    assert all((d / "meta.json").read_text() == "{}" for d in users)  # a user's, whatever its name
    (out / "notes.txt").write_text("mine")
    refused(scenes_main, base + ["--seed", "2", "--overwrite"], capsys, "notes.txt")
    assert (out / "notes.txt").read_text() == "mine"
    assert scenes_main(base + ["--seed", "1"]) == 0  # the same run: skipped, the user's file stays
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "notes.txt", "scenario", "scenes.npz", "trajectories.parquet"]


# ------------------------------------------------------------------ gen-ngsim


@pytest.fixture
def i80_raw(work):
    """An I-80 raw file with three periods (two vehicles each), and a US-101 one."""
    write_raw(three_period_table(), work / "trajectories-0400-0415.txt")
    write_raw(three_period_table("us101", ("0750-0805", "0805-0820", "0820-0835")), work / "trajectories-0750am-0805am.txt")
    return work / "trajectories-0400-0415.txt"


def _ngsim_cases():
    return [
        (lambda w, f: [str(w)], "is a directory"),
        (lambda w, f: [str(w / "none.txt")], "none.txt: no such file"),
        (lambda w, f: [str(_write(w / "x.bin", b"\x7fELF\x00\x01\x02" * 100))], "binary"),
        (lambda w, f: [str(_write(w / "i80-empty.txt", b""))], "empty file"),
        (lambda w, f: [str(_write(w / "i80-x.txt.gz", gzip.compress(f.read_bytes())[:40]))], "gzip"),
        (lambda w, f: [str(_write(w / "i80.zip", b"PK\x03\x04garbage"))], "zip"),
        (lambda w, f: [str(f), "--stride-s", "0"], "--stride-s"),
        (lambda w, f: [str(f), "--stride-s", "inf"], "--stride-s"),
        (lambda w, f: [str(f), "--smooth", "-1"], "--smooth"),
        (lambda w, f: [str(f), "--smooth", "nan"], "--smooth"),
        (lambda w, f: [str(f), "--location", "peachtree"], "--location"),
        (lambda w, f: [str(f), "--period", "9999-0000"], "--period"),
        (lambda w, f: [str(f), "--location", "i80", "--period", "0750-0805"], "--period"),
        (lambda w, f: [str(f), str(w / "trajectories-0750am-0805am.txt")], "2 locations"),
        (lambda w, f: [str(write_export(w)[0])], "2 locations"),
        (lambda w, f: [str(f), "--out", str(run_dir(w / "o", sumo_meta()))], "gen-scenes"),
        (lambda w, f: [str(f), "--out", str(run_dir(w / "o", {"source": "ngsim"}, "notes.txt"))], "notes.txt"),
        (lambda w, f: [str(f), "--overwrite", "--out", str(run_dir(w / "o", {"source": "ngsim"}, "notes.txt"))], "notes.txt"),
        (lambda w, f: [str(f), "--out", str(run_dir(w / "o", {"source": "ngsim", "request": {}}))], "other settings"),
        (lambda w, f: [str(f), "--out", str(run_dir(w / "o", "{"))], "meta.json"),
    ]


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("case", range(len(_ngsim_cases())))
def test_gen_ngsim_bad_inputs(work, i80_raw, capsys, case):
    make, needle = _ngsim_cases()[case]
    argv = make(work, i80_raw)
    before = snapshot(work.parent)
    refused(ngsim_main, argv, capsys, needle)
    assert snapshot(work.parent) == before


def test_gen_ngsim_period_counts_kept_rows_and_reruns(work, i80_raw, capsys):
    out = work / "out"
    assert ngsim_main([str(i80_raw), "--period", "0400-0415", "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    s = meta["summary"]
    assert s["rows_read"] == 1800 and s["rows_kept"] == 600 == meta["counts"]["rows"]
    assert s["periods"] == {"0400-0415": 600} and s["other_periods_skipped"] == 1200
    assert s["vehicles"] == 2 == meta["counts"]["vehicles"] and meta["periods"] == ["0400-0415"]
    assert "1200 rows of other periods skipped" in capsys.readouterr().err
    # the same inputs and settings: rewritten; others refused unless --overwrite; a user's file: never
    assert ngsim_main([str(i80_raw), "--period", "0400-0415", "--out", str(out)]) == 0
    refused(ngsim_main, [str(i80_raw), "--out", str(out)], capsys, "period")
    assert ngsim_main([str(i80_raw), "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "meta.json").read_text())["summary"]["rows_kept"] == 1800
    (out / "notes.txt").write_text("mine")
    refused(ngsim_main, [str(i80_raw), "--out", str(out), "--overwrite"], capsys, "notes.txt")
    assert (out / "notes.txt").read_text() == "mine"
    # one location of an export CSV
    export, _ = write_export(work)
    assert ngsim_main([str(export), "--location", "us101", "--out", str(work / "us")]) == 0
    assert json.loads((work / "us" / "meta.json").read_text())["locations"] == ["us101"]


# ------------------------------------------------------------------ calibrate


@pytest.fixture
def macro(work):
    """A folder with tiny readable files (a 2 x 2 table of ones, gzipped) of every period's
    published fields: enough for the up-front checks, which open each one."""
    d = work / "macro"
    d.mkdir()
    for loc, per in REAL_FILES:
        for name in macro_files(loc, per):
            (d / name).write_bytes(gzip.compress(b"1 1\n1 1\n", mtime=0))
    return d


def _calibrate_cases():
    return [
        (lambda w, m: ["--periods", "i80:9999-0000"], "--periods"),
        (lambda w, m: ["--periods", "i80"], "--periods"),
        (lambda w, m: ["--periods", "i80:0400-0415,i80:0400-0415"], "--periods"),
        (lambda w, m: ["--workers", "0"], "--workers"),
        (lambda w, m: ["--executor", "dask"], "--executor"),
        (lambda w, m: ["--search", "grid"], "--search"),
        (lambda w, m: ["--batch", "0"], "--batch"),
        (lambda w, m: ["--refine", "2"], "--refine: perturbs the best of a random search"),
        (lambda w, m: ["--search", "random", "--batch", "2"], "--batch: the trials Optuna asks at once"),
        (lambda w, m: ["--minutes", "nan"], "--minutes"),
        (lambda w, m: ["--minutes", "0"], "--minutes"),
        (lambda w, m: ["--seed", "-1"], "--seed"),
        (lambda w, m: ["--seed", "99999999999"], "--seed"),
        (lambda w, m: ["--trials", "-1"], "--trials"),
        (lambda w, m: ["--validate", "-2"], "--validate"),
        (lambda w, m: ["--validate", "2", "--seeds", "0,0"], "--seeds"),
        (lambda w, m: ["--search-seeds", "-1"], "--search-seeds"),
        (lambda w, m: ["--fix", "tau_s=nan"], "--fix"),
        (lambda w, m: ["--fix", "bottleneck_lanes=0"], "--fix"),
        (lambda w, m: ["--fix", "stratified=2"], "stratified is 0 or 1"),
        (lambda w, m: ["--box", "tau_s=1:inf"], "--box"),
        (lambda w, m: ["--periods", "us101:0805-0820", "--box", "min_gap_m=1:2"], "--box min_gap_m: not drawn in the us101"),
        (lambda w, m: ["--periods", "us101:0805-0820", "--box", "hov_share=0.1:0.2"], "no HOV lane"),
        (lambda w, m: ["--periods", "i80:0400-0415", "--box", "idm_delta=1:2"], "--box idm_delta: not drawn"),
        (lambda w, m: ["--fix", "tau_sd=0.5", "--box", "tau_sd=0.2:0.4"], "held by --fix tau_sd=0.5"),
        (lambda w, m: ["--no-such-flag"], "--no-such-flag"),
        (lambda w, m: ["--out", None], "--out FILE is required"),
        (lambda w, m: ["--out", str(w)], "is a directory"),
        (lambda w, m: ["--out", str(_write(w / "c.json", b"{broken"))], "--out"),
        (lambda w, m: ["--out", str(_write(w / "c.json", b"[]"))], "--out"),
        (lambda w, m: ["--from-presets", "--out", str(_write(w / "c.json", b'{"periods": {}}'))], "--from-presets"),
        (lambda w, m: ["--macro", None], "--macro DIR is required"),
        (lambda w, m: ["--macro", str(w / "nowhere")], "--macro"),
        (lambda w, m: ["--macro", str(w)], "lacks"),
        (lambda w, m: ["--pairs", str(_write(w / "p.parquet", b"not parquet"))], "--pairs"),
        (lambda w, m: ["--drivers", "--pairs", str(w / "none.parquet")], "--pairs"),
        (lambda w, m: ["--validate", "2"], "holds no fitted period"),
        (lambda w, m: ["--validate", "2", "--periods", "i80:0400-0415",
                       "--out", str(_write(w / "c.json", b'{"periods": {}}'))], "i80:0400-0415"),
        (lambda w, m: ["--install", str(w / "none.json")], "--install"),
        (lambda w, m: ["--install", str(_write(w / "c.json", b'{"periods": {"i80:0400-0415": {"rounds": [], "best": '
                                                              b'{"params": {"main_vph": NaN}}}}}'))], "not finite"),
        (lambda w, m: ["--install", str(_write(w / "c.json", b'{"periods": {"i80:0400-0415": {"rounds": [], "best": '
                                                              b'{"params": {"speed": 3}}}}}'))], "unknown parameter"),
        (lambda w, m: ["--install", str(_write(w / "c.json", b'{"periods": {"x:y": {}}}'))], "'x:y'"),
        (lambda w, m: ["--install", str(w / "c.json"), "--macro", str(m)], "--install"),
    ]


@pytest.mark.parametrize("case", range(len(_calibrate_cases())))
def test_calibrate_bad_arguments(work, macro, capsys, case):
    from gen.calibration.install import ROUNDS_FILE
    from sumo_scenarios.periods import PRESETS_FILE

    make, needle = _calibrate_cases()[case]
    argv = compose({"--macro": str(macro), "--out": str(work / "results" / "c.json")}, make(work, macro))
    shipped = PRESETS_FILE.read_bytes(), ROUNDS_FILE.read_bytes()
    before = snapshot(work.parent)
    refused(calibrate_main, argv, capsys, needle)
    assert snapshot(work.parent) == before
    assert (PRESETS_FILE.read_bytes(), ROUNDS_FILE.read_bytes()) == shipped


def _calibrate_verb_cases():
    """The verb form: each verb takes its own options only."""
    return [
        (lambda w, m: ["search", "--validate", "2"], "unrecognized arguments: --validate 2"),
        (lambda w, m: ["search", "--drivers"], "--drivers"),
        (lambda w, m: ["search", "--refine", "2"], "--refine: perturbs the best of a random search"),
        (lambda w, m: ["search", "--search", "random", "--batch", "2"], "--batch: the trials Optuna asks at once"),
        (lambda w, m: ["search", "--spacing"], "--spacing scores a search round against the pairs"),
        (lambda w, m: ["search", "--out", None], "--out FILE is required"),
        (lambda w, m: ["search", "--macro", None], "--macro DIR is required"),
        (lambda w, m: ["search", "--fix", "bottleneck_lanes=0"], "--fix"),
        (lambda w, m: ["validate", "--best", "0"], "argument --best: must be >= 1"),
        (lambda w, m: ["validate", "--seeds", "0,0"], "--seeds"),
        (lambda w, m: ["validate", "--spacing"], "unrecognized arguments: --spacing"),
        (lambda w, m: ["validate", "--trials", "3"], "unrecognized arguments: --trials 3"),
        (lambda w, m: ["validate"], "calibrate validate: "),
        (lambda w, m: ["validate", "--periods", "i80:0400-0415",
                       "--out", str(_write(w / "c.json", b'{"periods": {}}'))], "i80:0400-0415 has no rounds"),
        (lambda w, m: ["drivers"], "calibrate drivers needs --pairs FILE"),
        (lambda w, m: ["drivers", "--refine", "2"], "unrecognized arguments: --refine 2"),
        (lambda w, m: ["drivers", "--pairs", str(w / "none.parquet")], "--pairs"),
        (lambda w, m: ["install", str(w / "none.json")], "calibrate install"),
        (lambda w, m: ["install", str(w / "c.json"), "--macro", str(m)], "unrecognized arguments: --macro"),
        (lambda w, m: ["install"], "the following arguments are required: FILE"),
    ]


@pytest.mark.parametrize("case", range(len(_calibrate_verb_cases())))
def test_calibrate_verbs_bad_arguments(work, macro, capsys, case):
    make, needle = _calibrate_verb_cases()[case]
    verb, *extra = make(work, macro)
    argv = [verb] + (extra if verb == "install" else
                     compose({"--macro": str(macro), "--out": str(work / "results" / "c.json")}, extra))
    before = snapshot(work.parent)
    refused(calibrate_main, argv, capsys, needle)
    assert snapshot(work.parent) == before


@pytest.mark.parametrize("verbs", [True, False], ids=["verbs", "flag-form"])
def test_calibrate_writes_only_where_told_and_installs_separately(work, macro, monkeypatch, capsys, verbs):
    """``calibrate search`` writes its --out alone; ``calibrate install`` alone writes the presets.
    The deprecated flag form does the same and says once that it is deprecated."""

    import gen.calibration.cli as cal
    import gen.calibration.install
    import gen.calibration.runs
    import gen.calibration.stages
    from gen.calibration.install import ROUNDS_FILE
    from gen.calibration.records import Trial
    from sumo_scenarios.periods import PRESETS_FILE

    def fake_score(args):
        params, seed = args.params, args.seed
        fig = {"speed_kmh": 1.0, "flow_vph": 1.0, "density_vpkm": 1.0}
        return Trial(params=params, seed=seed, objective=abs(params["tau_s"] - 1.45), sim=fig, real=fig,
                     teleports=0, collisions=0, wall_s=0.0)

    monkeypatch.setattr(gen.calibration.runs, "score", fake_score)
    shipped = PRESETS_FILE.read_bytes(), ROUNDS_FILE.read_bytes()
    before = snapshot(work.parent)
    out = work / "runs" / "calibration" / "calibrated.json"
    round_ = (["search"] if verbs else []) + ["--macro", str(macro), "--periods", "i80:0400-0415", "--trials", "2",
                                              "--workers", "1"]
    install = ["install"] if verbs else ["--install"]
    capsys.readouterr()
    assert cal.main(round_ + ["--out", str(out)]) == 0
    assert (cal.DEPRECATED in capsys.readouterr().err) != verbs
    after = snapshot(work.parent)
    assert set(after) - set(before) == {"work/runs", "work/runs/calibration", "work/runs/calibration/calibrated.json"}
    assert all(after[k] == v for k, v in before.items())
    assert (PRESETS_FILE.read_bytes(), ROUNDS_FILE.read_bytes()) == shipped
    refused(cal.main, round_ + ["--out", str(PRESETS_FILE)], capsys, "is the presets file")
    refused(cal.main, round_ + ["--out", str(ROUNDS_FILE)], capsys, "is the presets' round log")
    # install: checked first; a file that fits fewer periods than the presets is refused
    presets, rounds = work / "presets.json", work / "rounds.json"
    presets.write_bytes(shipped[0])
    rounds.write_bytes(shipped[1])
    monkeypatch.setattr(gen.calibration.install, "PRESETS_FILE", presets)
    monkeypatch.setattr(gen.calibration.install, "ROUNDS_FILE", rounds)
    refused(cal.main, install + [str(out)], capsys, "lacks fits of")
    assert (presets.read_bytes(), rounds.read_bytes()) == shipped
    full = work / "full.json"
    assert cal.main(round_ + ["--out", str(full), "--from-presets"]) == 0
    assert cal.main(install + [str(full)]) == 0
    # the round log is the installed file; the presets are its fitted parameters alone
    assert json.loads(rounds.read_text()) == json.loads(full.read_text())
    assert len(json.loads(rounds.read_text())["periods"]) == 6
    assert json.loads(presets.read_text()) == gen.calibration.install.presets_of(json.loads(full.read_text()))
    assert json.loads(presets.read_text())["us101:0750-0805"] == json.loads(shipped[0])["us101:0750-0805"]
    assert not list(work.glob("*.tmp"))
    assert (PRESETS_FILE.read_bytes(), ROUNDS_FILE.read_bytes()) == shipped


def test_gen_scenes_replay_bad_fields(work, macro, capsys):
    """Unreadable fields, and more minutes than the recorded quarter-hour, are refused up front."""
    before = snapshot(work.parent)
    refused(scenes_main, ["--replay", "--macro", str(macro), "--period", "0400-0415"], capsys, "cannot be read")
    assert snapshot(work.parent) == before
    from tests.factories import need_shared

    real = need_shared("ngsim", "macro")
    refused(scenes_main, ["--replay", "--macro", str(real), "--period", "0400-0415", "--minutes", "16"], capsys,
            "--minutes 16: a replay records at most the 15 recorded minutes")
    assert snapshot(work.parent) == before


# ------------------------------------------------------------------ calibration-report


def _report_cases():
    return [
        (lambda w, m: ["--periods", "i80:0400"], "--periods"),
        (lambda w, m: ["--periods", "nowhere"], "--periods"),
        (lambda w, m: ["--periods", ""], "--periods"),
        (lambda w, m: ["--seeds", "a"], "--seeds"),
        (lambda w, m: ["--seeds", "-3"], "--seeds"),
        (lambda w, m: ["--minutes", "inf"], "--minutes"),
        (lambda w, m: ["--minutes", "0.05"], "--minutes 0.05"),
        (lambda w, m: ["--warmup-s", "nan"], "--warmup-s"),
        (lambda w, m: ["--workers", "0"], "--workers"),
        (lambda w, m: ["--macro", None], "--macro"),
        (lambda w, m: ["--macro", str(w / "nowhere")], "--macro"),
        (lambda w, m: ["--macro", str(w)], "lacks"),
        (lambda w, m: ["--pairs", str(w / "none.parquet")], "--pairs"),
        (lambda w, m: ["--pairs", str(_write(w / "p.parquet", b"PAR1 not really"))], "--pairs"),
        (lambda w, m: ["--out", str(_write(w / "report", b"a file"))], "--out"),
        (lambda w, m: ["--runs", str(_write(w / "runs", b"a file"))], "--runs"),
        (lambda w, m: (run_dir(w / "runs" / "i80-0400-0415-s0", sumo_meta(period="0400-0415", congestion=0.45, minutes=15.0)),
                       [])[1], "other settings"),
        (lambda w, m: (run_dir(w / "runs" / "us101-0750-0805-s0", sumo_meta(), "notes.txt"), ["--overwrite"])[1], "notes.txt"),
        (lambda w, m: ["--replay", "--periods", "i80:0400-0415"], "cannot be read"),
        (lambda w, m: ["--replay-control", "sign"], "argument --replay-control: is read only with --replay"),
        (lambda w, m: ["--replay", "--replay-control", "both"], "--replay-control"),
    ]


@pytest.mark.parametrize("case", range(len(_report_cases())))
def test_calibration_report_bad_arguments(work, macro, capsys, case):
    make, needle = _report_cases()[case]
    argv = compose({"--macro": str(macro), "--runs": str(work / "runs"), "--out": str(work / "report"), "--minutes": "1"},
                   make(work, macro))
    before = snapshot(work.parent)
    refused(report_main, argv, capsys, needle)
    assert snapshot(work.parent) == before
