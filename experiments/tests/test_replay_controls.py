"""experiments/replay_controls.py end to end on one short replay of a real period: its run line, the
goals summary and the table that says where the field correlation is lost (gen.traffic.waves.field_match,
experiments.measures), and its argument checks."""

import pytest

from experiments import replay_controls
from tests.factories import need_shared


@pytest.mark.slow
def test_replay_controls_prints_the_goals_and_where_the_field_is_lost(capsys):
    macro = need_shared("ngsim", "macro")
    assert replay_controls.main(["--macro", str(macro), "--periods", "i80:0500-0515", "--controls", "track", "--seeds", "0",
                         "--minutes", "2", "--end-lead-s", "10", "--drivers", "tau_s=1.3,stratified=1"]) == 0
    out = capsys.readouterr().out
    tables = [line for line in out.splitlines() if line.startswith("| i80 0500-0515 | track |")]
    assert len(tables) == 2  # the goals' summary, then the diagnosis
    cells = [c.strip() for c in tables[1].split("|")[1:-1]]
    assert len(cells) == 10
    field, anomaly = float(cells[2]), float(cells[3])
    assert -1 <= field <= 1 and -1 <= anomaly <= 1
    up, down = (float(x) for x in cells[4].split("/"))
    assert all(-1 <= float(x) <= 1 for x in cells[5].split("/"))  # waves under a minute: end, 70-80 %, upstream half
    sim_up, real_up = (float(x) for x in cells[6].split("/"))
    assert 5 < real_up < 80 and 0 < sim_up < 120  # km/h
    assert cells[9].endswith("%") and len(cells[9].split("/")) == 4


def test_replay_controls_bad_arguments(capsys):
    for argv in (["--end-lead-s", "-5"], ["--track-measure-m", "-1"], ["--controls", "both"]):
        with pytest.raises(SystemExit) as e:
            replay_controls.main(["--macro", "nowhere", *argv])
        assert e.value.code == 2
        assert argv[0] in capsys.readouterr().err
