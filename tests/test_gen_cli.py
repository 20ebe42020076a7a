"""``gen-scenes`` end to end on the shipped I-80 site (short run), and its bad arguments."""

import json

import numpy as np
import pandas as pd
import pytest

from gen import load_scenes
from gen.cli import main


@pytest.mark.parametrize("argv,msg", [
    (["--location", "lankershim"], "unknown location"),
    (["--period", "0750-0805"], "unknown period"),
    (["--minutes", "0"], "argument --minutes: must be > 0"),
    (["--minutes", "-3"], "argument --minutes: must be > 0"),
    (["--congestion", "2"], "--congestion must be in [0, 1]"),
    (["--replications", "0"], "argument --replications: must be >= 1"),
])
def test_bad_arguments_exit_nonzero_and_write_nothing(tmp_path, capsys, argv, msg):
    out = tmp_path / "out"
    assert main(argv + ["--out", str(out)]) == 2
    assert msg in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["--out", str(blocker / "run")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["--out", "/proc/trajadapt-run"]) == 2
    assert "not writable" in capsys.readouterr().err


def test_short_run_outputs_resume_and_replications(tmp_path):
    out = tmp_path / "run"
    args = ["--minutes", "0.5", "--warmup-s", "60", "--no-progress", "--ngsim-txt"]
    assert main(args + ["--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["location"] == "i80" and meta["period"] == "0500-0515" and meta["simulated"]
    c = meta["counts"]
    table = pd.read_parquet(out / "trajectories.parquet")
    scenes = load_scenes(out)
    assert c["rows"] == len(table) > 1000 and c["scenes"] == len(scenes)
    assert (out / meta["sumo_config"]).exists() and (out / "trajectories.txt").exists()
    assert set(scenes.source) == {"sumo"} and set(scenes.seed) == {0}
    before = (out / "trajectories.parquet").read_bytes()
    assert main(args + ["--out", str(out)]) == 0  # complete: skipped, unchanged
    assert (out / "trajectories.parquet").read_bytes() == before
    reps = tmp_path / "reps"
    assert main(["--minutes", "0.3", "--warmup-s", "30", "--no-progress", "--location", "us101",
                 "--period", "uncongested", "--replications", "2", "--workers", "2", "--out", str(reps)]) == 0
    dirs = sorted(p.name for p in reps.iterdir())
    assert dirs == ["us101-0750-0805-s0", "us101-0750-0805-s1"]
    a = pd.read_parquet(reps / dirs[0] / "trajectories.parquet")
    b = pd.read_parquet(reps / dirs[1] / "trajectories.parquet")
    assert not (len(a) == len(b) and np.array_equal(a["local_y_m"], b["local_y_m"]))
    assert set(a["lane_id"].unique()) >= {1, 2, 3, 4, 5}


def test_every_command_option_comes_from_its_config():
    """Each console script's options are its config dataclass's fields (and the executor's
    options where its units run on one), each with the field's docstring as its help."""
    import dataclasses

    from gen.args import field_docs
    from gen.calibration import report_cli, settings
    from gen.cli import ScenesConfig, build_parser as scenes_parser
    from gen.ngsim.cli import NgsimOptions, build_parser as ngsim_parser

    parsers = [(scenes_parser(), ScenesConfig, True), (ngsim_parser(), NgsimOptions, False),
               (report_cli.build_parser(), report_cli.ReportConfig, False)]
    parsers += [(settings.build_parser(v), settings.CONFIGS[v], v != "install") for v in settings.VERBS]
    for p, cls, executor in parsers:
        dests = {a.dest for a in p._actions} - {"help"}
        fields = {f.name for f in dataclasses.fields(cls)}
        assert dests == fields | ({"executor", "workers"} if executor else set()), (p.prog, dests ^ fields)
        docs = field_docs(cls)
        assert fields <= docs.keys(), (cls.__name__, fields - docs.keys())
        for a in p._actions:
            if a.dest in fields:
                assert docs[a.dest].rstrip(".")[:30].lower() in a.help.lower().replace("%%", "%"), (p.prog, a.dest)
        p.format_help()  # every help string formats
