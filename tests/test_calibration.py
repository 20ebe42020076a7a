"""Edie's definitions against hand-made trajectories, the calibration report on a short run, the
congestion knob's ends, the calibration records (typed trials and rounds, merging), the search's
draws, and the shipped calibration: its round log, and the presets installed from it."""

import dataclasses
import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from gen.calibration.install import ROUNDS_FILE
from gen.calibration.records import DriverStage, Round, Trial, fitted_params, preset_params
from gen.traffic.macro import Fields, edie, fields, profile_kmh, speed_percentiles
from sumo_scenarios.periods import FIRST_SETTINGS, PERIODS, PRESETS_FILE, congestion_settings, with_params
from gen.calibration.runs import ScoreTerms
from tests.factories import SerialPool, make_table, need_shared, tiny_field


def two_vehicles():
    # A drives 100 m at 10 m/s in 10 s; B drives 50 m at 5 m/s in the same 10 s
    t = make_table({1: [(f, 1.8, 1.0 * f, 1) for f in range(100)], 2: [(f, 5.5, 0.5 * f, 2) for f in range(100)]})
    t.loc[t["vehicle_id"] == 1, "speed_mps"] = 10.0
    t.loc[t["vehicle_id"] == 2, "speed_mps"] = 5.0
    return t


def test_edie_hand_computed():
    e = edie(two_vehicles(), length_m=100.0, duration_s=10.0)
    # q = (100 + 50) m / (100 m * 10 s) = 0.15 veh/s; k = (10 + 10) s / 1000 m s = 0.02 veh/m
    assert e["flow_vph"] == pytest.approx(540.0)
    assert e["density_vpkm"] == pytest.approx(20.0)
    assert e["speed_kmh"] == pytest.approx(27.0)  # q / k = 7.5 m/s


def test_fields_hand_computed():
    f = fields(two_vehicles(), length_m=100.0, duration_s=10.0, cell_m=50.0, cell_s=5.0)
    # A covers 0-50 m in the first 5 s and 50-100 m in the next; B covers 0-25 m then 25-50 m
    assert f.speed_mps.shape == (2, 2)
    assert f.speed_mps[0, 0] == pytest.approx(7.5)  # A and B samples average (50 + 50 rows)
    assert f.speed_mps[1, 1] == pytest.approx(10.0) and np.isnan(f.speed_mps[1, 0])
    assert f.density_vpm[0, 0] == pytest.approx(10.0 / 250.0)  # 10 s spent in a 250 m s cell
    assert f.flow_vps[1, 1] == pytest.approx(50.0 / 250.0)
    assert profile_kmh(f)[1] == pytest.approx(36.0)
    p = speed_percentiles(f)
    assert p["p10_kmh"] <= p["p50_kmh"] <= p["p90_kmh"]


@pytest.mark.slow
def test_congestion_knob_ends_on_the_same_seed(tmp_path):
    from gen.simulate import RunSpec, run_one
    import pandas as pd

    speeds = {}
    for level in (0.0, 1.0):
        out = tmp_path / f"c{level}"
        run_one(RunSpec("i80", None, level, 1.0, 0, out, progress=False, warmup_s=240.0))
        speeds[level] = pd.read_parquet(out / "trajectories.parquet")["speed_mps"].mean()
    assert speeds[0.0] > 1.5 * speeds[1.0]


def test_shipped_calibration_is_applied():
    assert ROUNDS_FILE.exists() and PRESETS_FILE.exists()
    fitted = json.loads(ROUNDS_FILE.read_text())["periods"]
    assert len(fitted) == 6
    for key, entry in fitted.items():
        loc, per = key.split(":")
        params = preset_params(entry)
        assert PERIODS[(loc, per)].bottleneck_lanes == params["bottleneck_lanes"]
        assert PERIODS[(loc, per)].main_vph == pytest.approx(params["main_vph"])
        assert PERIODS[(loc, per)] == with_params(FIRST_SETTINGS[(loc, per)], fitted_params(entry))
        if "validation" in entry and entry["validation"]["trials_of_rounds"] == len(entry["rounds"]):
            v = entry["validation"]
            held = [c for c in v["candidates"] if c.get("within", True)] if "within_pct" in v else v["candidates"]
            assert v["best"]["mean_objective"] == min(c["mean_objective"] for c in held or v["candidates"])
            assert all(len(c["runs"]) == len(v["seeds"]) for c in v["candidates"])
        trials = [t for r in entry["rounds"] for t in r["trials"]]
        assert entry["best"]["objective"] <= min(t["objective"] for t in trials) + 1e-12
        assert all("command" in r and "search" in r for r in entry["rounds"])
    assert FIRST_SETTINGS.keys() == PERIODS.keys()
    lo, hi = congestion_settings("us101", 0.0), congestion_settings("us101", 1.0)
    assert lo.main_vph < hi.main_vph


def test_shipped_presets_are_the_install_of_the_shipped_round_log(tmp_path, capsys):
    """The presets the sites read are exactly what ``calibrate --install`` makes of the round log
    beside them (so the two cannot drift apart), and the round log reinstalls byte for byte."""
    from gen.calibration.install import install, presets_of
    from sumo_scenarios.periods import apply_presets, read_presets

    presets, rounds = tmp_path / "presets.json", tmp_path / "rounds.json"
    assert install(ROUNDS_FILE, presets=presets, rounds=rounds) == 0
    assert presets.read_bytes() == PRESETS_FILE.read_bytes()
    assert rounds.read_bytes() == ROUNDS_FILE.read_bytes()
    result = json.loads(ROUNDS_FILE.read_text())
    assert json.loads(PRESETS_FILE.read_text()) == presets_of(result)
    assert apply_presets(read_presets(presets)) == PERIODS


def test_presets_are_plain_parameters(tmp_path):
    """The sites read parameters only: a results file (rounds, trials) is not a presets file."""
    from sumo_scenarios.periods import read_presets

    assert read_presets(tmp_path / "absent.json") == {}
    with pytest.raises(ValueError, match="not a recorded period"):
        read_presets(ROUNDS_FILE)
    (tmp_path / "p.json").write_text(json.dumps({"i80:0400-0415": {"rounds": []}}))
    with pytest.raises(ValueError, match="unknown parameter"):
        read_presets(tmp_path / "p.json")


def test_trials_and_rounds_read_and_write_the_shipped_json():
    result = json.loads(ROUNDS_FILE.read_text())
    for entry in result["periods"].values():
        for r in entry["rounds"] + entry.get("superseded", []):
            assert Round.from_dict(r).to_dict() == r
        assert Trial.from_dict(entry["best"]).to_dict() == entry["best"]
        for t in entry.get("drivers", {}).get("trials", []):
            assert Trial.from_dict(t).to_dict() == t
        for c in entry["validation"]["candidates"]:
            assert all(Trial.from_dict(t).to_dict() == t for t in c["runs"])
    with pytest.raises(ValueError, match="unknown key"):
        Trial.from_dict(dict(entry["best"], speed=1))
    with pytest.raises(ValueError, match="lacks"):
        Round.from_dict({"command": "c", "trials": []})


def test_validations_and_driver_stages_read_and_write_the_committed_json():
    """Every validation (current and superseded) and driver stage of the committed results files
    reads and writes back exactly (``from_dict(d).to_dict() == d``)."""
    from gen.calibration.records import Validation

    files = [ROUNDS_FILE, *sorted((Path(__file__).parents[1] / "experiments" / "calibration").glob("*.json"))]
    seen = {"validation": 0, "superseded_validation": 0, "drivers": 0}
    for f in files:
        for entry in json.loads(f.read_text())["periods"].values():
            for key in ("validation", "superseded_validation"):
                if key in entry:
                    seen[key] += 1
                    assert Validation.from_dict(entry[key]).to_dict() == entry[key]
            if "drivers" in entry:
                seen["drivers"] += 1
                assert DriverStage.from_dict(entry["drivers"]).to_dict() == entry["drivers"]
    # the shipped round log's six validations, six superseded ones and its driver stage at least
    # (the experiments' results files add their own)
    assert seen["validation"] >= 6 and seen["superseded_validation"] >= 6 and seen["drivers"] >= 1, seen
    with pytest.raises(ValueError, match="lacks"):
        Validation.from_dict({"seeds": [0]})


def _verb_form(command: str) -> str:
    """A flag-form ``calibrate`` command as the verb form writes it (the mode flag to its verb)."""
    argv = command.split(" ")[1:]
    if argv and argv[0] in ("search", "validate", "drivers", "install"):
        return command  # already the verb form
    if "--validate" in argv:
        i = argv.index("--validate")
        argv = ["validate", "--best", argv[i + 1]] + argv[:i] + argv[i + 2:]
    elif "--drivers" in argv:
        argv = ["drivers"] + [a for a in argv if a != "--drivers"]
    elif "--install" in argv:
        argv = ["install"] + [a for a in argv if a != "--install"]
    else:
        argv = ["search"] + argv
    return " ".join(["calibrate"] + argv)


def test_a_committed_round_is_found_by_its_verb_form():
    """A round's identity is its parsed settings, never its command's text: the verb form of the
    command that made a committed round is that round (a rerun says it is already there and skips
    it), in any option order and on any workers; another setting is another round. Every command
    the committed results files record (rounds, validations, driver stages) has the identity of its
    verb form. No SUMO run."""
    from gen.calibration.settings import command_identity
    from gen.calibration.stages import _recorded

    f = Path(__file__).parents[1] / "experiments" / "calibration" / "us101-0750-0805.json"
    entry = json.loads(f.read_text())["periods"]["us101:0750-0805"]
    rnd = entry["rounds"][-1]
    head = {k: v for k, v in rnd.items() if k != "trials"}
    old = rnd["command"]
    assert old.startswith("calibrate --macro ../shared/ngsim/macro --subset ") and " --behaviour " in old
    verb = _verb_form(old)
    assert verb.startswith("calibrate search --macro ")
    reordered = verb.replace(" --behaviour", "").replace("--workers 2", "--workers 1 --executor local") + " --behaviour"
    for command in (old, verb, reordered):
        assert _recorded(entry, {**head, "command": command}), command
    for other in (verb.replace("--seed 32", "--seed 33"), verb.replace("--trials 22", "--trials 23"),
                  verb.replace(" --behaviour", ""), verb.replace("calibrate search", "calibrate drivers")):
        assert not _recorded(entry, {**head, "command": other}), other
    assert isinstance(command_identity(verb), dict) and command_identity(verb)["trials"] == 22

    def commands(x):
        if isinstance(x, dict):
            for k, v in x.items():
                yield from ([v] if k == "command" and isinstance(v, str) else commands(v))
        elif isinstance(x, list):
            for v in x:
                yield from commands(v)

    files = [ROUNDS_FILE, *sorted(f.parent.glob("*.json"))]
    recorded = {c for g in files for c in commands(json.loads(g.read_text()))}
    assert len(recorded) > 20
    for c in recorded:
        ident = command_identity(c)
        assert isinstance(ident, dict), c  # every recorded command parses
        assert command_identity(_verb_form(c)) == ident, c


def _trial(objective: float) -> Trial:
    return Trial(params={}, objective=objective, sim={}, real={}, teleports=0, collisions=0, wall_s=0.0)


def _round(command: str, *objectives: float, **kw) -> Round:
    return Round(**{"command": command, "seed": 0, "minutes": 5.0, "search": {}, "trials": [_trial(o) for o in objectives], **kw})


def test_merge_keeps_every_round_and_the_best():
    from gen.calibration.records import merge_entry

    r1 = _round("a", 0.3, 0.5)
    r2 = _round("b", 0.4)
    m = merge_entry(merge_entry(None, r1), r2)
    assert m["best"]["objective"] == 0.3 and [r["command"] for r in m["rounds"]] == ["a", "b"]
    # a round on a newer network sets the older ones aside, whatever their objective
    r3 = _round("c", 0.9, network=2)
    m3 = merge_entry(m, r3)
    assert m3["best"]["objective"] == 0.9 and [r["command"] for r in m3["rounds"]] == ["c"]
    assert [r["command"] for r in m3["superseded"]] == ["a", "b"]
    # another seed set is another scoring: the earlier rounds and their validation are set aside
    how = {"network": 2, "terms": ["macro"], "seeds": [0, 1], "minutes": 15.0}
    m3["validation"] = {"trials_of_rounds": 1}
    r4 = _round("d", 1.2, network=2, scoring=how)
    m4 = merge_entry(m3, r4)
    assert m4["best"]["objective"] == 1.2 and [r["command"] for r in m4["rounds"]] == ["d"]
    assert [r["command"] for r in m4["superseded"]] == ["a", "b", "c"] and "validation" not in m4
    assert m4["superseded_validation"] == {"trials_of_rounds": 1}
    r5 = _round("e", 1.1, network=2, scoring=how)
    assert [r["command"] for r in merge_entry(m4, r5)["rounds"]] == ["d", "e"]


def test_candidates_scored_on_several_seeds(monkeypatch):
    import gen.calibration.runs as cal
    from gen.calibration.search import JOINT_DRIVERS, candidates

    def fake_score(args):
        params, seed = args.params, args.seed
        v = params["main_vph"] / 100 + seed
        return Trial(params=params, seed=seed, objective=v, sim={"speed_kmh": 10.0 * v}, real={"speed_kmh": 1.0},
                     teleports=seed, collisions=0, wall_s=1.0)

    monkeypatch.setattr(cal, "score", fake_score)
    cands = [{"main_vph": 100.0}, {"main_vph": 300.0}]
    one = cal.score_candidates(SerialPool, "i80", "0400-0415", cands, [4], 15.0, "m")
    assert [t.objective for t in one] == [5.0, 7.0] and "runs" not in one[0].to_dict()
    two = cal.score_candidates(SerialPool, "i80", "0400-0415", cands, [0, 2], 15.0, "m")
    assert [t.objective for t in two] == [2.0, 4.0] and two[1].objective_by_seed == {"0": 3.0, "2": 5.0}
    assert two[0].sim["speed_kmh"] == 20.0 and two[0].teleports == 2 and "seed" not in two[0].to_dict()
    assert cal.runs_by_seed(two[1], _round("r", seed=9)) == {0: two[1].runs[0], 2: two[1].runs[1]}
    assert cal.runs_by_seed(one[0], Round("r", 4, 15.0, {}, [])) == {4: one[0]}
    # the joint driver fit draws the spread and jam distance too, inside their box
    from sumo_scenarios.periods import resolve_period

    base = resolve_period("i80", "0400-0415", calibrated=False)
    drawn = candidates(base, 6, np.random.default_rng(0), 20, drivers=True)
    assert all(JOINT_DRIVERS["min_gap_m"][0] <= c["min_gap_m"] <= JOINT_DRIVERS["min_gap_m"][1] for c in drawn)
    near = candidates(base, 6, np.random.default_rng(1), 5, around=drawn[0])
    assert all(set(c) == set(drawn[0]) for c in near)


def test_the_report_gives_the_seeds_median_wave_speed_and_each_seed():
    """A seed whose peak lies at or near lag 0 (no speed, or hundreds of km/h) does not set the
    seeds' wave speed: the median over the seeds with one is shown, and every seed beside it."""
    from gen.calibration.report import seeds_wave_cell
    from gen.traffic.waves import Wave

    ws = [Wave(-17.0, 0.2, 60.0, 280.0), Wave(-612.0, 0.3, 1.7, 280.0), Wave(-19.0, 0.1, 53.0, 280.0)]
    assert seeds_wave_cell(ws) == "-19.0 km/h, 0.20 (seeds: -17.0 / -612.0 / -19.0 km/h; 0.20 / 0.30 / 0.10)"
    ws[1] = Wave(float("nan"), 0.3, 0.0, 280.0)
    assert seeds_wave_cell(ws) == "-18.0 km/h, 0.20 (seeds: -17.0 / lag 0 / -19.0 km/h; 0.20 / 0.30 / 0.10)"
    assert seeds_wave_cell([ws[1], ws[1]]).startswith("no wave speed, 0.30")
    assert seeds_wave_cell(ws[:1]) == "-17.0 km/h, 0.20"


@pytest.mark.slow
def test_report_on_a_short_run(tmp_path, capsys):
    macro = need_shared("ngsim", "macro")
    pairs = need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")
    from gen.calibration.report_cli import main

    subset = need_shared("ngsim", "us101_subset_metric.csv.gz")
    out = tmp_path / "report"
    assert main(["--macro", str(macro), "--pairs", str(pairs), "--periods", "i80:0400-0415,us101:0750-0805",
                 "--minutes", "1", "--warmup-s", "120", "--runs", str(tmp_path / "runs"), "--out", str(out),
                 "--seeds", "0,1", "--subset", str(subset)]) == 0
    text = (out / "calibration.md").read_text()
    # the behaviour section: both periods with real trajectories, the seeds' range, the real figures
    assert "Behaviour, i80 0400-0415, lanes 1, 2, 3" in text and "Behaviour, us101 0750-0805, lanes 1, 2, 3, 4, 5" in text
    row = next(line for line in text.splitlines() if line.startswith("| lane changes per vehicle-km |")
               and "[" in line and float(line.split("|")[3]) > 1.0)  # US-101's real rate, 1.26
    assert row
    for stem in ("i80-0400-0415", "us101-0750-0805"):
        assert (out / f"{stem}-behaviour.png").stat().st_size > 5000
    assert "| i80 0400-0415 |" in text and "time headway" in text and "6-8 (auxiliary and ramps): SUMO" in text
    assert text.startswith("Seeds 0, 1:") and text.count("] |") >= 6  # mean of the seeds, their range beside
    assert "| period | 0-1 min |" in text  # one block of the one recorded minute
    assert "(seeds: " in text  # each seed's wave figures beside their median
    assert (tmp_path / "runs" / "i80-0400-0415-s1" / "trajectories.parquet").exists()
    for stem in ("i80-0400-0415", "us101-0750-0805"):
        assert (out / f"{stem}-spacetime.png").stat().st_size > 5000
        assert (out / f"{stem}-profile.png").stat().st_size > 3000


@pytest.mark.slow
def test_report_with_replays_waves_and_spacing(tmp_path, capsys):
    macro = need_shared("ngsim", "macro")
    pairs = need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")
    from gen.calibration.report_cli import main

    out = tmp_path / "report"
    assert main(["--macro", str(macro), "--pairs", str(pairs), "--periods", "i80:0400-0415", "--minutes", "1",
                 "--warmup-s", "120", "--runs", str(tmp_path / "runs"), "--out", str(out), "--replay"]) == 0
    text = (out / "calibration.md").read_text()
    assert "| i80 0400-0415 | " in text and "Waves (" in text and "Spacing against speed" in text
    assert "| 12-20 |" in text and "Replays (" in text and "field correlation |" in text and "spacing at the real speeds" in text
    row = next(line for line in text.splitlines() if line.startswith("| i80 0400-0415 |") and "km/h," in line and line.count("|") == 12)
    anomaly, _, up = row.split("|")[8:11]  # the field correlation without the rows' means; the upstream tenth sim / real
    assert -1.0 <= float(anomaly) <= 1.0 and 5 < float(up.split("/")[1]) < 100  # km/h, the real first minute
    assert (tmp_path / "runs" / "i80-0400-0415-replay-s0" / "meta.json").exists()
    for name in ("i80-0400-0415-replay-spacetime.png", "i80-0400-0415-spacing.png"):
        assert (out / name).stat().st_size > 5000
    assert "--replay-control track" in text
    # another control: its own run folder and diagram; the report's own track diagram, an output of
    # its earlier settings, goes (the run folder stays)
    assert main(["--macro", str(macro), "--periods", "i80:0400-0415", "--minutes", "1", "--warmup-s", "120",
                 "--runs", str(tmp_path / "runs"), "--out", str(out), "--replay", "--replay-control", "sign"]) == 0
    assert (tmp_path / "runs" / "i80-0400-0415-replay-sign-s0" / "meta.json").exists()
    assert (out / "i80-0400-0415-replay-sign-spacetime.png").stat().st_size > 5000
    assert not (out / "i80-0400-0415-replay-spacetime.png").exists()
    assert (tmp_path / "runs" / "i80-0400-0415-replay-s0" / "meta.json").exists()
    assert "--replay-control sign" in (out / "calibration.md").read_text()


def test_driver_fit_applies_only_on_its_own_macroscopic_fit(tmp_path):
    from gen.calibration.install import presets_of
    from sumo_scenarios.periods import apply_presets, read_presets

    fit = {"main_vph": 8000.0, "onramp_vph": 700.0, "bottleneck_lanes": 5, "bottleneck_speed_mps": 15.0, "tau_s": 1.2}
    best = dataclasses.replace(_trial(0.1), params=dict(fit, tau_s=1.1, tau_sd=0.3, min_gap_m=2.2))
    drivers = DriverStage(base_params=fit, best=best, trials=[best], minutes=5.0, seed=0, search={}, command="c",
                          objective="o").to_dict()
    f = tmp_path / "presets.json"
    for base, applied in ((fit, True), (dict(fit, main_vph=9000.0), False)):
        result = {"periods": {"i80:0400-0415": {"best": {"params": base}, "drivers": drivers}}}
        f.write_text(json.dumps(presets_of(result)))
        d = apply_presets(read_presets(f))[("i80", "0400-0415")].drivers
        assert (d.tau_s[:2], d.min_gap_m[0]) == (((1.1, 0.3), 2.2) if applied else ((1.2, 0.57), 1.7))


def test_calibrate_refuses_bad_arguments(tmp_path, capsys):
    from gen.calibration.cli import main

    for argv, msg in ((["--fix", "bogus=1"], "--fix 'bogus=1'"), (["--drivers"], "--drivers needs --pairs"),
                      (["--pairs", str(tmp_path / "none.parquet")], "--pairs"),
                      (["--search-seeds", "0,x"], "argument --search-seeds: not comma-separated integers: '0,x'"),
                      (["--drivers-from", "i80:0400-0415"], "--drivers-from i80:0400-0415: no fit"),
                      (["--box", "tau_s=2:1"], "--box 'tau_s=2:1'"), (["--box", "tau_s=a:b"], "is not a number range"),
                      (["--start", "main_vph=9000"], "missing onramp_vph"), (["--start", "speed=3"], "'speed' is not one of"),
                      (["--fix", "action_step_s=0.8"], "action_step_s: 0 to 0.6 s"),
                      (["--fix", "action_step_s=0.25"], "a multiple of the 0.1 s step"),
                      (["--fix", "warmup_s=-5"], "warmup_s is 0 to 3600 s")):
        assert main(["--macro", str(tmp_path), "--out", str(tmp_path / "c.json"), *argv]) == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def test_lane_shares():
    macro = need_shared("ngsim", "macro")
    from gen.calibration.objective import aux_error
    from gen.traffic.macro import lane_shares

    # vehicle time: lane 1 40 rows, lane 3 20, lane 6 20, lanes 7 and 8 10 each (lane 6-8 together)
    lanes = {1: (1, 40), 2: (3, 20), 3: (6, 20), 4: (7, 10), 5: (8, 10)}
    t = make_table({v: [(f, 1.8, float(f), lane) for f in range(n)] for v, (lane, n) in lanes.items()}, "us101", "0750-0805")
    sim, real = lane_shares(t, macro, "us101", "0750-0805")
    assert sim.tolist() == pytest.approx([0.4, 0.0, 0.2, 0.0, 0.0, 0.4])
    assert real.sum() == pytest.approx(1.0) and 0.01 < real[-1] < 0.03 and all(0.15 < r < 0.25 for r in real[:5])
    assert aux_error(0.04, 0.02) == pytest.approx(0.5)


def test_validation_scores_as_the_rounds_did(tmp_path, capsys):
    from gen.calibration.cli import main

    how = {"network": 2, "terms": ["macro", "headways"], "seeds": [0, 1], "minutes": 15.0}
    out = tmp_path / "c.json"
    out.write_text(json.dumps({"periods": {"i80:0400-0415": {"rounds": [_round("r", scoring=how).to_dict()]}}}))
    assert main(["--macro", str(tmp_path), "--out", str(out), "--validate", "3", "--workers", "1"]) == 2
    assert "scored headways: --validate needs --pairs" in capsys.readouterr().err


def test_validation_within_picks_the_best_candidate_holding_the_section_figures_and_reuses_its_runs(
        tmp_path, monkeypatch, capsys):
    """``--validate K --within PCT``: the preset is the best mean among the candidates within PCT %
    of the real speed, flow and density on every seed (the best mean of all where none is, said
    so); a validation made again over the same rounds takes the runs it already made."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.calibration.records import preset_params
    from gen.traffic.macro import macro_files

    # candidate main_vph=1 scores best but runs 30 % fast on seed 4; main_vph=2 holds within 10 %
    speed = {(1, 3): 1.05, (1, 4): 1.30, (2, 3): 0.95, (2, 4): 1.10, (3, 3): 1.40, (3, 4): 1.40,
             (1, 5): 1.0, (2, 5): 1.0, (3, 5): 1.0}
    calls = []

    def fake_score(args):
        params, seed = args.params, args.seed
        calls.append((params["main_vph"], seed))
        real = {"speed_kmh": 30.0, "flow_vph": 7000.0, "density_vpkm": 250.0}
        sim = dict(real, speed_kmh=30.0 * speed[(params["main_vph"], seed)])
        return Trial(params=params, seed=seed, objective=0.1 * params["main_vph"], sim=sim, real=real,
                     teleports=0, collisions=0, wall_s=0.0)

    monkeypatch.setattr(gen.calibration.runs, "score", fake_score)
    for name in macro_files("i80", "0500-0515"):
        tiny_field(tmp_path / name)
    how = {"network": 2, "terms": ["macro"], "seeds": [0], "minutes": 15.0}
    trials = [Trial(params={"main_vph": v}, objective=0.1 * v, sim={}, real={}, teleports=0, collisions=0, wall_s=0.0)
              for v in (1, 2, 3)]
    rnd = Round(command="r", seed=0, minutes=15.0, search={}, trials=trials, scoring=how)
    out = tmp_path / "c.json"
    out.write_text(json.dumps({"periods": {"i80:0500-0515": {"rounds": [rnd.to_dict()]}}}))
    argv = ["--macro", str(tmp_path), "--out", str(out), "--validate", "3", "--seeds", "3,4", "--minutes", "15",
            "--workers", "1"]
    entry = lambda: json.loads(out.read_text())["periods"]["i80:0500-0515"]  # noqa: E731
    assert cal.main(argv) == 0
    assert preset_params(entry()) == {"main_vph": 1} and len(calls) == 6
    assert cal.main(argv + ["--within", "15"]) == 0
    val = entry()["validation"]
    assert preset_params(entry()) == {"main_vph": 2} and val["within_pct"] == 15.0
    assert [c["within"] for c in val["candidates"]] == [False, True, False]
    assert len(calls) == 6  # every run taken from the validation it replaces
    assert "1 of 3 candidates within 15 % on every seed" in capsys.readouterr().err
    assert cal.main(argv + ["--within", "5"]) == 0
    assert preset_params(entry()) == {"main_vph": 1}
    assert "none of 3 candidates within 5 % on every seed: the best mean of all" in capsys.readouterr().err
    # a seed the validation did not have is run; the others are taken
    assert cal.main(argv[:7] + ["3,5"] + argv[8:]) == 0
    assert sorted(calls[6:]) == [(1, 5), (2, 5), (3, 5)]
    # real fields of other contents: nothing is taken, every run is made again
    (tmp_path / macro_files("i80", "0500-0515")[0]).write_bytes(gzip.compress(b"2 2\n2 2\n", mtime=0))
    assert cal.main(argv[:7] + ["3,5"] + argv[8:]) == 0
    assert len(calls) == 15
    assert cal.main(["--macro", str(tmp_path), "--out", str(out), "--within", "15", "--workers", "1"]) == 2
    assert "--within" in capsys.readouterr().err


def test_validation_takes_a_search_run_only_from_the_current_network(tmp_path, monkeypatch):
    """A search's own run on a validation seed is taken as that seed's run where the round ran as
    long on the current network; a round of an older network's runs are made again."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.traffic.macro import macro_files
    from sumo_scenarios.build import NETWORK_VERSION

    calls = []

    def fake_score(args):
        params, seed = args.params, args.seed
        calls.append((params["main_vph"], seed))
        return Trial(params=params, seed=seed, objective=0.5, sim={}, real={}, teleports=0, collisions=0, wall_s=0.0)

    monkeypatch.setattr(gen.calibration.runs, "score", fake_score)
    for name in macro_files("i80", "0500-0515"):
        tiny_field(tmp_path / name)
    out = tmp_path / "c.json"
    for network, made in ((NETWORK_VERSION, [(1, 4)]), (NETWORK_VERSION - 1, [(1, 3), (1, 4)])):
        how = {"network": network, "terms": ["macro"], "seeds": [3], "minutes": 15.0}
        searched = Trial(params={"main_vph": 1}, seed=3, objective=0.1, sim={}, real={}, teleports=0, collisions=0,
                         wall_s=0.0)
        rnd = Round(command="r", seed=3, minutes=15.0, search={}, trials=[searched], scoring=how, network=network)
        out.write_text(json.dumps({"periods": {"i80:0500-0515": {"rounds": [rnd.to_dict()]}}}))
        calls.clear()
        assert cal.main(["--macro", str(tmp_path), "--out", str(out), "--validate", "1", "--seeds", "3,4",
                         "--minutes", "15", "--workers", "1"]) == 0
        assert calls == made
        runs = json.loads(out.read_text())["periods"]["i80:0500-0515"]["validation"]["best"]["runs"]
        assert [r["objective"] for r in runs] == ([0.1, 0.5] if network == NETWORK_VERSION else [0.5, 0.5])


def test_ramp_and_lane_change_parameters_reach_the_drivers():
    import gen.calibration.search as cal
    from sumo_scenarios.build import driver_types
    from sumo_scenarios.periods import resolve_period, with_params

    base = resolve_period("us101", "0805-0820", calibrated=False)
    autos = [t for t in driver_types(base, 3) if t["id"].startswith("auto_")]
    assert not any("lcKeepRight" in t or "lcStrategic" in t for t in autos)  # unset: SUMO's defaults, files unchanged
    s = with_params(base, {"offramp_share": 0.04, "lc_speed_gain": 0.5, "lc_keep_right": 0.2, "lc_strategic": 3.0})
    assert s.offramp_share == 0.04 and s.drivers.lc_speed_gain == (0.5, base.drivers.lc_speed_gain[1])
    fitted = [t for t in driver_types(s, 3) if t["id"].startswith("auto_")]
    assert {t["lcKeepRight"] for t in fitted} == {"0.20"} and {t["lcStrategic"] for t in fitted} == {"3.00"}
    # the same standard-normal draws, scaled by the median: half the eagerness for every driver
    assert [float(t["lcSpeedGain"]) for t in fitted] == pytest.approx([0.5 * float(t["lcSpeedGain"]) for t in autos], abs=0.006)
    drawn = cal.candidates(base, 5, np.random.default_rng(0), 20, ramps=True, lanes=True)
    for k, (lo, hi) in (cal.RAMP_SEARCH | cal.LANE_CHANGE_SEARCH).items():
        assert all(lo <= c[k] <= hi for c in drawn)
    near = cal.candidates(base, 5, np.random.default_rng(1), 5, around=drawn[0])
    assert all(set(c) == set(drawn[0]) for c in near)
    boxed = cal.candidates(base, 5, np.random.default_rng(0), 20, ramps=True, box={"tau_s": (1.5, 1.6), "offramp_share": (0.03, 0.04)})
    assert all(1.5 <= c["tau_s"] <= 1.6 and 0.03 <= c["offramp_share"] <= 0.04 for c in boxed)


def test_the_idm_exponent_reaches_the_autos_and_only_a_departure_from_4_enters_the_key():
    from sumo_scenarios.build import driver_types
    from sumo_scenarios.periods import resolve_period

    base = resolve_period("i80", "0400-0415")
    assert {t["delta"] for t in driver_types(base, 3)} == {"4"}
    assert "idm_delta" not in base.to_dict()["drivers"]  # the default drivers' settings read as before it existed
    s = with_params(base, {"idm_delta": 1.5})
    types = driver_types(s, 3)
    assert {t["delta"] for t in types if t["id"].startswith("auto")} == {"1.5"}
    assert {t["delta"] for t in types if not t["id"].startswith("auto")} == {"4"}  # trucks and motorcycles keep 4
    assert s.to_dict()["drivers"]["idm_delta"] == 1.5
    # the same attributes otherwise, in the same order (a file of the default drivers keeps its bytes)
    for a, b in zip(driver_types(base, 3), types):
        assert list(a) == list(b) and {k: v for k, v in a.items() if k != "delta"} == {k: v for k, v in b.items() if k != "delta"}
    lo, hi = congestion_settings("i80", 0.0), congestion_settings("i80", 1.0)
    assert lo.drivers.idm_delta == hi.drivers.idm_delta == 4.0


def test_the_action_step_reaches_the_autos_as_a_multiple_of_the_step_and_enters_the_key_only_when_set():
    from sumo_scenarios.build import driver_types
    from sumo_scenarios.periods import action_step, resolve_period

    base = resolve_period("i80", "0400-0415")
    assert not any("actionStepLength" in t for t in driver_types(base, 3))
    assert "action_step_s" not in base.to_dict()["drivers"]
    s = with_params(base, {"action_step_s": 0.4})
    assert s.drivers.action_step_s == 0.4 and s.to_dict()["drivers"]["action_step_s"] == 0.4
    types = driver_types(s, 3)
    assert {t.get("actionStepLength") for t in types if t["id"].startswith("auto")} == {"0.4"}
    assert not any("actionStepLength" in t for t in types if not t["id"].startswith("auto"))
    for a, b in zip(driver_types(base, 3), types):  # nothing else moves
        assert a == {k: v for k, v in b.items() if k != "actionStepLength"}
    assert action_step(0) is None and action_step(0.1) is None and action_step(0.6) == 0.6
    assert with_params(base, {"action_step_s": 0}).to_dict() == base.to_dict()
    from sumo_scenarios.build import STEP_LENGTH_S
    from sumo_scenarios.periods import ACTION_GRID_S

    assert ACTION_GRID_S == STEP_LENGTH_S and action_step(0.3) == 0.3 and action_step(0.30000001) == 0.3
    for bad in (0.7, -0.1, "x", 0.44, 0.15):
        with pytest.raises(ValueError):
            action_step(bad)


def test_a_fitted_warm_up_is_the_runs_warm_up_and_enters_the_key():
    from gen.simulate import RunSpec
    from sumo_scenarios.periods import resolve_period

    base = resolve_period("i80", "0400-0415")
    s = with_params(base, {"warmup_s": 900})
    assert s.warmup_s == 900.0 and with_params(base, {}).warmup_s == base.warmup_s == 300.0
    assert s.to_dict()["warmup_s"] == 900.0 and with_params(base, {"warmup_s": 300}).to_dict() == base.to_dict()
    with pytest.raises(ValueError, match="warmup_s"):
        with_params(base, {"warmup_s": 4000})
    # gen-scenes --warmup-s still overrides a preset's
    spec = RunSpec("i80", "0400-0415", None, 1.0, 0, Path("x"), warmup_s=60.0)
    assert spec.settings().warmup_s == 60.0


def test_the_congestion_knob_gives_a_recorded_period_its_own_warm_up_and_draw(monkeypatch):
    import dataclasses

    for fitted_key in (("i80", "0400-0415"), ("i80", "0500-0515")):
        with monkeypatch.context() as m:
            p = PERIODS[fitted_key]
            m.setitem(PERIODS, fitted_key, dataclasses.replace(
                p, warmup_s=900.0, drivers=dataclasses.replace(p.drivers, stratified=True, action_step_s=0.3)))
            for key, q in PERIODS.items():
                if key[0] == "i80":
                    s = congestion_settings("i80", q.congestion)
                    want = (900.0, True, 0.3) if key == fitted_key else (300.0, False, None)
                    assert (s.warmup_s, s.drivers.stratified, s.drivers.action_step_s) == want, key


def redrawn_optuna_round(key: str, r: dict, journal) -> list[dict]:
    """The candidates an Optuna round's record asks again when each is told its recorded
    objective: its box, fixed values, enqueued starts, seed, batch and trial count, as recorded."""
    from gen.calibration import optuna_round
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    from gen.calibration.search import search_box

    from gen.calibration.search import LANE_CHANGE_SEARCH
    from gen.traffic.macro import AUX_LANES

    loc, per = key.split(":")
    base = resolve_period(loc, per, calibrated=False)
    sm = r["sampler"]
    # the box in the order a round's command builds it (search_box's groups in turn, those the
    # round drew as gen.calibration.stages.round_box picks them; the record's JSON is key-sorted):
    # TPE draws the parameters in the space's order
    fixed, site = r.get("fixed") or {}, get_site(loc)
    terms = (r.get("scoring") or {}).get("terms") or []
    joint = "headways" in terms and not {"tau_sd", "min_gap_m"} <= fixed.keys()
    hov = site.hov_lane is not None and "hov_share" not in fixed
    ramps = any(rp.kind == "off" for rp in site.ramps) and "offramp_share" not in fixed
    lanes = (loc in AUX_LANES or "--lane-change" in r["command"]) and not set(LANE_CHANGE_SEARCH) & fixed.keys()
    order = list(search_box(joint, hov, ramps, lanes, None, True, True))
    box = {k: tuple(r["search"][k]) for k in sorted(r["search"], key=order.index)}
    space = optuna_round.search_space(base, len(get_site(loc).main_lanes), box, r["fixed"])
    recorded = [Trial.from_dict(t) for t in r["trials"]]
    asked = []

    def score(cands, on_trial=None):
        out = []
        for c in cands:
            t = recorded[len(asked)]
            asked.append(c)
            on_trial(len(out), t)
            out.append(t)
        return out

    optuna_round.run_round(journal=journal, name=key, identity={"round": r["command"]}, seed=r["seed"], space=space,
                           enqueued=[t.params for t in recorded[:sm["enqueued"]]], base=base, fixed=r["fixed"],
                           trials=sm["trials"], batch=sm["batch"], score=score)
    return asked


def test_shipped_i80_rounds_are_reproducible(tmp_path):
    """Rerunning a recorded round's command draws its trials again, on every shipped round (the
    parameters added later leave the earlier rounds' draws alone): a random round's draws from its
    seed, an Optuna round's asks when each trial is told its recorded objective."""
    import zlib

    import gen.calibration.search as cal
    from sumo_scenarios.periods import resolve_period
    from sumo_scenarios.sites import get_site

    fitted = json.loads(ROUNDS_FILE.read_text())["periods"]
    for key, entry in fitted.items():
        loc, per = key.split(":")
        base = resolve_period(loc, per, calibrated=False)
        for i, r in enumerate(entry["rounds"]):
            if r.get("sampler"):
                asked = redrawn_optuna_round(key, r, tmp_path / f"{key.replace(':', '-')}-{i}.journal")
                assert asked == [t["params"] for t in r["trials"]], (key, r["command"])
                continue
            n = int(r["command"].split("--trials ")[1].split()[0])
            rng = np.random.default_rng([r["seed"], zlib.crc32(key.encode())])
            box = {k: tuple(v) for k, v in r["search"].items()}  # the recorded box, --box ranges included
            drawn = cal.candidates(base, len(get_site(loc).main_lanes), rng, n, drivers="tau_sd" in box and "tau_sd" not in r["fixed"],
                                   hov="hov_share" in box, ramps="offramp_share" in box, lanes="lc_keep_right" in box, box=box)
            assert [c | r["fixed"] for c in drawn] == [t["params"] for t in r["trials"][:n]], (key, r["command"])
            assert [s | r["fixed"] for s in r.get("starts", [])] == [t["params"] for t in r["trials"][n:n + len(r.get("starts", []))]]


def test_congestion_knob_passes_through_the_recorded_periods():
    import dataclasses

    for (loc, _), p in PERIODS.items():
        k = congestion_settings(loc, p.congestion)
        assert dataclasses.replace(k, period=p.period, label=p.label) == p


def test_search_records_its_box_and_starts(tmp_path, monkeypatch):

    import gen.calibration.cli as cal
    import gen.calibration.runs
    import gen.calibration.stages
    from gen.calibration.search import LANE_CHANGE_SEARCH

    def fake_score(args):
        params, seed = args.params, args.seed
        obj = abs(params["tau_s"] - 1.45) + seed  # the start (tau_s 1.45) is the best candidate
        fig = {"speed_kmh": 1.0, "flow_vph": 1.0, "density_vpkm": 1.0}
        return Trial(params=params, seed=seed, objective=obj, sim=fig, real=fig, teleports=0, collisions=0, wall_s=0.0)

    monkeypatch.setattr(gen.calibration.runs, "score", fake_score)
    from gen.traffic.macro import macro_files

    for name in macro_files("us101", "0805-0820") + macro_files("i80", "0400-0415"):
        tiny_field(tmp_path / name)  # the fields are looked for up front; the fake score reads none
    out = tmp_path / "c.json"
    start = "main_vph=8800,onramp_vph=250,offramp_share=0.04,bottleneck_speed_mps=13,tau_s=1.45"
    assert cal.main(["--macro", str(tmp_path), "--out", str(out), "--periods", "us101:0805-0820", "--search", "random",
                     "--workers", "1", "--trials", "4", "--refine", "2",
                     "--search-seeds", "0,1", "--fix", "bottleneck_lanes=5", "--box", "tau_s=1.2:1.3,offramp_share=0.02:0.03",
                     "--start", start]) == 0
    entry = json.loads(out.read_text())["periods"]["us101:0805-0820"]
    (r,) = entry["rounds"]
    assert r["search"]["tau_s"] == [1.2, 1.3] and r["search"]["offramp_share"] == [0.02, 0.03]
    assert r["search"]["lc_strategic"] == list(LANE_CHANGE_SEARCH["lc_strategic"])
    assert r["starts"] == [{"main_vph": 8800.0, "onramp_vph": 250.0, "offramp_share": 0.04, "bottleneck_speed_mps": 13.0, "tau_s": 1.45}]
    drawn = r["trials"][:4]
    assert all(1.2 <= t["params"]["tau_s"] <= 1.3 and t["params"]["bottleneck_lanes"] == 5 for t in drawn)
    assert r["trials"][4]["params"] == r["starts"][0] | {"bottleneck_lanes": 5}
    assert entry["best"]["params"]["tau_s"] == 1.45 and len(r["trials"]) == 4 + 1 + 2  # draws, start, refinement
    assert r["scoring"]["seeds"] == [0, 1] and entry["best"]["objective_by_seed"] == {"0": 0.0, "1": 1.0}
    # I-80 draws the lane-change eagerness only when asked
    for flag, drawn_lc in (([], False), (["--lane-change"], True)):
        assert cal.main(["--macro", str(tmp_path), "--out", str(out), "--periods", "i80:0400-0415", "--trials", "2",
                         "--search", "random", "--workers", "1", "--refine", "1", *flag]) == 0
        r = json.loads(out.read_text())["periods"]["i80:0400-0415"]["rounds"][-1]
        assert ("lc_keep_right" in r["search"]) == drawn_lc == all("lc_keep_right" in t["params"] for t in r["trials"][:2])


def test_one_fixed_driver_leaves_the_other_drawn(tmp_path, monkeypatch):
    """``--fix tau_sd=V`` with the pairs draws s0 still (in its ``--box`` range), T's spread held."""
    import gen.calibration.cli as cal
    import gen.calibration.runs

    pairs = need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")

    def fake_score(args):
        params, seed = args.params, args.seed
        fig = {"speed_kmh": 1.0, "flow_vph": 1.0, "density_vpkm": 1.0}
        return Trial(params=params, seed=seed, objective=params["tau_s"], sim=fig, real=fig, teleports=0, collisions=0,
                     wall_s=0.0)

    monkeypatch.setattr(gen.calibration.runs, "score", fake_score)
    from gen.traffic.macro import macro_files

    for name in macro_files("i80", "0400-0415"):
        tiny_field(tmp_path / name)
    out = tmp_path / "c.json"
    for search in ("random", "optuna"):
        assert cal.main(["--macro", str(tmp_path), "--out", str(out), "--periods", "i80:0400-0415", "--search", search,
                         "--workers", "1", "--trials", "3", "--pairs", str(pairs), "--fix", "tau_sd=0.553",
                         "--box", "min_gap_m=0.5:0.9"] + (["--refine", "1"] if search == "random" else [])) == 0
        r = json.loads(out.read_text())["periods"]["i80:0400-0415"]["rounds"][-1]
        assert r["search"]["min_gap_m"] == [0.5, 0.9] and "tau_sd" not in r["search"], search
        drawn = r["trials"][:3]
        assert all(t["params"]["tau_sd"] == 0.553 and 0.5 <= t["params"]["min_gap_m"] <= 0.9 for t in drawn), search


def test_spacing_curve_selects_car_following_as_the_real_pairs():
    from gen.calibration.objective import spacing_error
    from gen.table import derive_leaders
    from gen.traffic.spacing import SpacingCurve, following_rows, spacing_curve, table_curve
    from tests.factories import straight

    # lane 2: 1 follows 2 at 20 m and 10 m/s for 40 s (kept); lane 3: 3 follows 4 at 60 m (6 s, cut);
    # lane 4: 5 follows 6 (not a lane of the pairs); lane 1: 7 follows 8 for 20 s only (too short)
    tracks = straight([(1, 2, 0.0, 10.0), (2, 2, 20.0, 10.0), (3, 3, 0.0, 10.0), (4, 3, 60.0, 10.0),
                       (5, 4, 0.0, 10.0), (6, 4, 20.0, 10.0)], range(400))
    tracks.update(straight([(7, 1, 0.0, 10.0), (8, 1, 20.0, 10.0)], range(200)))
    t = derive_leaders(make_table(tracks))
    rows = following_rows(t)
    assert set(rows["vehicle_id"]) == {1} and len(rows) == 400
    c = table_curve(t)  # make_table's vehicles drive at 10 m/s: the 8-12 m/s bin, 20 m, 2 s
    assert c.n == (0, 0, 400, 0) and c.spacing_p50_m[2] == pytest.approx(20.0) and c.headway_p50_s[2] == pytest.approx(2.0)
    c = spacing_curve([3.0, 6.0, 6.0, 9.0, 15.0], [10.0, 14.0, 16.0, 20.0, 30.0], [3.3, 2.3, 2.7, 2.2, 2.0])
    assert c.n == (1, 2, 1, 1) and c.spacing_p50_m == (10.0, 15.0, 20.0, 30.0)
    assert c.headway_p50_s == pytest.approx((3.3, 2.5, 2.2, 2.0))
    assert SpacingCurve.from_dict(c.to_dict()) == c
    assert spacing_error(c, c) == 0.0
    wide = SpacingCurve(c.bins, c.n, c.speed_p50_mps, c.spacing_p10_m,
                        tuple(1.1 * v for v in c.spacing_p50_m), c.spacing_p90_m, c.headway_p50_s)
    assert spacing_error(wide, c) == pytest.approx(0.1)
    empty = spacing_curve([], [], [])
    assert spacing_error(empty, c) == pytest.approx(1.5)  # every bin a full miss, medians and tails


def test_matched_spacing_reads_the_relation_at_the_real_speeds():
    from gen.traffic.spacing import FINE_BINS_MPS, SpacingCurve, matched_cell, matched_spacing, spacing_curve

    rng = np.random.default_rng(0)
    rel = lambda v: 3 + 1.8 * v  # noqa: E731  (the real relation)
    # inside 12-20 m/s the real followers crowd near 13 m/s (uneven counts), the simulated spread
    # evenly to 19.5 m/s; both fill 5.5-7.5 m/s; only the real ones drive at 2-4 m/s
    real_v = np.concatenate([rng.gamma(2.0, 0.6, 20000) + 12.5, rng.uniform(5.5, 7.5, 4000), rng.uniform(2.5, 4.0, 3000)])
    real_v = real_v[real_v <= 20.0]
    sim_v = np.concatenate([rng.uniform(12.5, 19.5, 20000), rng.uniform(5.5, 7.5, 4000), rng.uniform(4.0, 5.0, 3000)])
    real = spacing_curve(real_v, rel(real_v), np.full(real_v.size, 2.0))
    same = spacing_curve(sim_v, rel(sim_v), np.full(sim_v.size, 2.0))
    assert len(real.fine_n) == len(FINE_BINS_MPS) and sum(real.fine_n) == real_v.size
    assert same.spacing_p50_m[3] > 1.15 * real.spacing_p50_m[3]  # the bin median is wide
    m = matched_spacing(same, real)
    assert np.isnan(m[2][0]) and m[2][2] == 0.0  # no samples in 8-12: no figure
    for sm, rm, share in (m[1], m[3]):  # the same relation read at the real speeds: the same figure
        assert sm == pytest.approx(rm, rel=0.01) and share > 0.95
    assert m[1][2] == 1.0  # 5.5-7.5 m/s: every real sample in a fine bin both fill
    top = [i for i in range(20, 36) if min(real.fine_n[i], same.fine_n[i]) >= 200]  # 12-20 m/s bins both fill
    assert len(top) < 16 and m[3][1] == pytest.approx(np.average([real.fine_spacing_p50_m[i] for i in top],
                                                                 weights=[real.fine_n[i] for i in top]))
    # 2-5 m/s: the simulated followers fill only 4-5 m/s, the real ones 2.5-4 and none there: no figure
    assert np.isnan(m[0][0]) and m[0][2] == 0.0 and matched_cell(*m[0]) == "-"
    # a relation 20 % wide at 15-17 m/s only: weighted by the real followers, crowded near 13 m/s,
    # the bin is wide by 20 % times their share there (the simulated followers' share is ~5 x theirs)
    bent = np.where((sim_v > 15.0) & (sim_v <= 17.0), 1.2, 1.0) * rel(sim_v)
    sm, rm, _ = matched_spacing(spacing_curve(sim_v, bent, np.full(sim_v.size, 2.0)), real)[3]
    mid = [i for i in top if 15.0 <= FINE_BINS_MPS[i][0] < 17.0]
    w_real = sum(real.fine_n[i] for i in mid) / sum(real.fine_n[i] for i in top)
    w_sim = sum(same.fine_n[i] for i in mid) / sum(same.fine_n[i] for i in top)
    assert w_sim > 3 * w_real and sm / rm - 1 == pytest.approx(0.2 * w_real, abs=0.004)
    # the covered share: a simulated curve without followers at 12.5-14 m/s leaves most real samples out
    gap = sim_v[(sim_v < 12.0) | (sim_v > 14.0)]
    part = matched_spacing(spacing_curve(gap, rel(gap), np.full(gap.size, 2.0)), real)[3]
    assert part[2] < 0.5 and "% of the real samples" in matched_cell(*part)
    old = {k: v for k, v in real.to_dict().items() if not k.startswith("fine")}  # a curve recorded without fine bins
    assert np.isnan(matched_spacing(same, SpacingCurve.from_dict(old))[1][0])
    with pytest.raises(ValueError, match="min_samples"):
        matched_spacing(same, real, min_samples=0)


def test_real_spacing_curve():
    from gen.traffic.spacing import pairs_curve
    import pandas as pd

    pairs = pd.read_parquet(need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet"))
    c = pairs_curve(pairs)
    assert c.n == (5448, 24363, 30500, 7980)
    assert c.spacing_p50_m == pytest.approx((10.98, 14.80, 20.04, 28.785), abs=0.01)
    assert c.headway_p50_s == pytest.approx((2.51, 2.22, 2.10, 2.07), abs=0.01)


def _tiny_score(args) -> Trial:
    """A calibration run on the tiny freeway: its demand and bottleneck speed from the candidate,
    scored by how far its mean speed is from 8 m/s (a real libsumo run, a noisy objective)."""
    import tempfile
    from pathlib import Path

    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario
    from tests.factories import tiny_settings, tiny_site

    params, seed = args.params, args.seed
    settings = tiny_settings(main_vph=params["main_vph"] / 3, bottleneck_lanes=1,
                             bottleneck_speed_mps=params["bottleneck_speed_mps"])
    with tempfile.TemporaryDirectory() as td:
        sc = build_scenario(tiny_site(section_m=300.0, with_ramp=False), settings, seed=seed, minutes=0.3, directory=Path(td))
        table, stats = record(sc, progress=False)
    v = float(table["speed_mps"].mean())
    fig = {"speed_kmh": 3.6 * v, "flow_vph": float(len(table)), "density_vpkm": 1.0}
    return Trial(params=params, seed=seed, objective=abs(v - 8.0), sim=fig, real=fig, teleports=stats.teleports,
                 collisions=stats.collisions, wall_s=0.0)


def test_optuna_round_is_reproducible_and_resumes(tmp_path, monkeypatch, capsys):
    """An Optuna round of a few trials (real libsumo runs on the tiny freeway) draws the same
    trials from its seed; cut short in its second batch it resumes from its journal, running only
    the trials not yet scored, into the same round; a journal of another command is refused."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.calibration.optuna_round import journal_path
    from gen.traffic.macro import macro_files

    for name in macro_files("i80", "0500-0515"):
        tiny_field(tmp_path / name)  # looked for up front; the tiny score reads none
    calls = []

    def score(args):
        calls.append(args.params)
        if len(calls) == stop_at:
            raise KeyboardInterrupt
        return _tiny_score(args)

    monkeypatch.setattr(gen.calibration.runs, "score", score)
    argv = ["--macro", str(tmp_path), "--periods", "i80:0500-0515", "--trials", "4", "--batch", "2", "--minutes", "0.3",
            "--workers", "1", "--start", "main_vph=6600,onramp_vph=300,bottleneck_lanes=5,bottleneck_speed_mps=9,tau_s=1.4"]

    def trials(out):
        (r,) = json.loads(out.read_text())["periods"]["i80:0500-0515"]["rounds"]
        return r, [(t["params"], t["objective"]) for t in r["trials"]]

    stop_at = 0
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert cal.main(argv + ["--out", str(a)]) == 0
    ra, ta = trials(a)
    assert len(ta) == 5 and len(calls) == 5 and ra["sampler"]["name"] == "optuna-tpe" and ra["sampler"]["enqueued"] == 1
    assert ta[0][0] == {"main_vph": 6600.0, "onramp_vph": 300.0, "bottleneck_lanes": 5, "bottleneck_speed_mps": 9.0,
                        "tau_s": 1.4, "hov_share": ta[0][0]["hov_share"]}  # the start first; the box's others at the first settings
    assert not journal_path(a, "i80", "0500-0515").exists()  # the round is in the results file
    calls.clear()
    stop_at = 4  # the second batch's second run
    assert cal.main(argv + ["--out", str(b)]) == 130
    journal = journal_path(b, "i80", "0500-0515")
    assert journal.exists() and not b.exists()
    refused = argv[:argv.index("--trials") + 1] + ["5"] + argv[argv.index("--trials") + 2:]
    assert cal.main(refused + ["--out", str(b)]) == 2
    assert "holds an interrupted round of another command" in capsys.readouterr().err
    calls.clear()
    stop_at = 0
    assert cal.main(argv + ["--out", str(b)]) == 0
    assert len(calls) == 2  # the trials the cut left unscored, nothing else
    rb, tb = trials(b)
    assert tb == ta and not journal.exists()
    # a rerun of the same command finds its round recorded: nothing runs
    calls.clear()
    assert cal.main(argv + ["--out", str(b)]) == 0 and calls == [] and "already in" in capsys.readouterr().err
    assert trials(b)[1] == ta
    # the record alone asks its trials again (the shipped rounds' check, test_shipped_i80_rounds_are_reproducible)
    assert redrawn_optuna_round("i80:0500-0515", ra, tmp_path / "redraw.journal") == [t["params"] for t in ra["trials"]]
    # another seed draws other trials
    assert cal.main(argv + ["--out", str(tmp_path / "c.json"), "--seed", "1"]) == 0
    assert trials(tmp_path / "c.json")[1][1:] != ta[1:]


def recording_score(asked: list, objective):
    """A stand-in for :func:`gen.calibration.runs.score`: records the optional arguments each run is
    asked with (its :class:`~gen.calibration.runs.ScoreTerms`) into ``asked`` and scores ``objective(params)``."""
    def fake(args):
        asked.append(args.terms)
        params, seed = args.params, args.seed
        fig = {"speed_kmh": 1.0, "flow_vph": 1.0, "density_vpkm": 1.0}
        return Trial(params=params, seed=seed, objective=objective(params), sim=fig, real=fig,
                     teleports=0, collisions=0, wall_s=0.0)
    return fake


def test_a_spacing_round_scores_the_spacing_speed_relation_and_draws_the_idm_exponent(tmp_path, monkeypatch, capsys):
    """``--spacing --pairs``: the round's scoring holds the term ``spacing``, its box the IDM
    exponent, and every run is asked to score the pairs' spacing curve; a validation of that
    round asks the same. Without ``--pairs`` the flag is refused."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.calibration.search import SPACING_SEARCH
    from gen.traffic.macro import macro_files

    pairs = need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")
    asked = []
    monkeypatch.setattr(gen.calibration.runs, "score",
                        recording_score(asked, lambda params: abs(params.get("idm_delta", 4.0) - 1.5)))
    for name in macro_files("i80", "0400-0415"):
        tiny_field(tmp_path / name)
    out = tmp_path / "c.json"
    argv = ["--macro", str(tmp_path), "--out", str(out), "--periods", "i80:0400-0415", "--workers", "1"]
    assert cal.main(argv + ["--spacing", "--trials", "3"]) == 2
    assert "--spacing" in capsys.readouterr().err and not out.exists()
    assert cal.main(argv + ["--spacing", "--pairs", str(pairs), "--trials", "3", "--search", "random", "--refine", "1"]) == 0
    (r,) = json.loads(out.read_text())["periods"]["i80:0400-0415"]["rounds"]
    assert r["scoring"]["terms"] == ["macro", "headways", "spacing"]
    assert r["search"]["idm_delta"] == list(SPACING_SEARCH["idm_delta"])
    lo, hi = SPACING_SEARCH["idm_delta"]
    assert all(lo <= t["params"]["idm_delta"] <= hi for t in r["trials"][:3])
    assert asked and all(a == ScoreTerms(pairs=str(pairs), spacing=True) for a in asked)
    asked.clear()
    assert cal.main(["--macro", str(tmp_path), "--out", str(out), "--periods", "i80:0400-0415", "--workers", "1",
                     "--validate", "1", "--seeds", "0,1", "--pairs", str(pairs)]) == 0
    assert asked and all(a == ScoreTerms(pairs=str(pairs), spacing=True) for a in asked)
    # a round without --spacing keeps the scoring and box it had
    out2 = tmp_path / "d.json"
    assert cal.main(argv[:3] + [str(out2)] + argv[4:] + ["--pairs", str(pairs), "--trials", "2", "--search", "random",
                                                          "--refine", "0"]) == 0
    (r2,) = json.loads(out2.read_text())["periods"]["i80:0400-0415"]["rounds"]
    assert "spacing" not in r2["scoring"]["terms"] and "idm_delta" not in r2["search"]


def test_the_driver_stage_on_optuna_starts_from_the_fit_keeps_its_demand_and_resumes(tmp_path, monkeypatch):
    """``--drivers``: the fit as it is first, then TPE's trials inside the driver box, the demand and
    bottleneck held at the fit; the same command draws the same trials; cut short it resumes from
    its journal, scoring only what was left."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.calibration.optuna_round import journal_path
    from gen.calibration.search import DRIVER_SEARCH
    from gen.traffic.macro import macro_files

    pairs = need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")
    calls = []

    def fake_score(args):
        calls.append(args.params)
        if len(calls) == stop_at:
            raise KeyboardInterrupt
        params, seed = args.params, args.seed
        assert args.terms.pairs == str(pairs)
        fig = {"speed_kmh": 1.0, "flow_vph": 1.0, "density_vpkm": 1.0}
        h = {"th_p10": 1.0, "th_p50": 2.0, "th_p90": 3.0}
        return Trial(params=params, seed=seed, objective=abs(params["tau_s"] - 1.3) + abs(params.get("min_gap_m", 1.7) - 2.0),
                     sim=fig, real=fig, teleports=0, collisions=0, wall_s=0.0, sim_headways=h, real_headways=h)

    monkeypatch.setattr(gen.calibration.runs, "score", fake_score)
    for name in macro_files("i80", "0400-0415"):
        tiny_field(tmp_path / name)
    fit = {"main_vph": 8000.0, "onramp_vph": 700.0, "bottleneck_lanes": 5, "bottleneck_speed_mps": 15.0, "tau_s": 1.2}
    start = {"periods": {"i80:0400-0415": {"best": {"params": fit}, "rounds": []}}}
    argv = ["--macro", str(tmp_path), "--drivers", "--pairs", str(pairs), "--trials", "4", "--batch", "2", "--workers", "1"]

    def stage(out):
        return json.loads(out.read_text())["periods"]["i80:0400-0415"]["drivers"]

    stop_at = 0
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for f in (a, b):
        f.write_text(json.dumps(start))
    assert cal.main(argv + ["--out", str(a)]) == 0
    da = stage(a)
    params = [t["params"] for t in da["trials"]]
    assert len(params) == 5 and da["sampler"]["name"] == "optuna-tpe"
    assert params[0] == fit | {"tau_sd": 0.57, "min_gap_m": 1.7}  # the fit as it is (drivers unset: the first settings')
    lo, hi = DRIVER_SEARCH["tau_s_factor"]
    for p in params[1:]:
        assert {k: p[k] for k in fit if k != "tau_s"} == {k: v for k, v in fit.items() if k != "tau_s"}
        assert 1.2 * lo - 1e-9 <= p["tau_s"] <= 1.2 * hi + 1e-9
        assert DRIVER_SEARCH["min_gap_m"][0] <= p["min_gap_m"] <= DRIVER_SEARCH["min_gap_m"][1]
    assert da["best"]["objective"] == min(t["objective"] for t in da["trials"])
    assert not journal_path(a, "i80", "0400-0415-drivers").exists()
    calls.clear()
    stop_at = 4
    assert cal.main(argv + ["--out", str(b)]) == 130
    assert journal_path(b, "i80", "0400-0415-drivers").exists() and "drivers" not in json.loads(b.read_text())["periods"]["i80:0400-0415"]
    calls.clear()
    stop_at = 0
    assert cal.main(argv + ["--out", str(b)]) == 0
    assert len(calls) == 2  # only the trials the cut left
    assert stage(b)["trials"] == da["trials"]
    # the random draws stay available
    c = tmp_path / "c.json"
    c.write_text(json.dumps(start))
    assert cal.main(argv[:-4] + ["--workers", "1", "--search", "random", "--out", str(c)]) == 0
    assert "sampler" not in stage(c) and stage(c)["trials"][0]["params"] == fit


def test_block_speeds_follow_a_queue_through_the_quarter_hour():
    """``block_speed_kmh``: the mean cell speed of a band of rows per time block, hand-made field."""
    from gen.traffic.macro import block_speed_kmh

    v = np.full((10, 12), 20.0)  # 10 space rows, 12 columns of 5 s
    v[:5, :6] = 10.0  # the upstream half slow in the first 30 s
    v[0, 6] = np.nan
    f = Fields(speed_mps=v, density_vpm=np.zeros_like(v), flow_vps=np.zeros_like(v), cell_m=6.1, cell_s=5.0)
    assert block_speed_kmh(f, 0.0, 0.5, 30.0) == pytest.approx([36.0, 72.0])
    assert block_speed_kmh(f, 0.5, 1.0, 30.0) == pytest.approx([72.0, 72.0])
    # a block of 9 columns: 30 cells at 10 m/s, 14 at 20 (one unsampled): the mean over the sampled cells
    assert block_speed_kmh(f, 0.0, 0.5, 45.0) == pytest.approx([(30 * 10 + 14 * 20) / 44 * 3.6, 72.0])
    v[:5, 6:] = np.nan
    assert np.isnan(block_speed_kmh(f, 0.0, 0.5, 30.0)[1])


def test_block_error_hand_computed():
    from gen.calibration.objective import block_error

    # blocks 30 / 40 against 20 / 40: RMS 7.07 over a real mean of 30, halved
    assert block_error([30.0, 40.0], [20.0, 40.0]) == pytest.approx(0.5 * np.sqrt(50.0) / 30.0)
    assert block_error([30.0, np.nan, 50.0], [20.0, 40.0]) == pytest.approx(0.5 * 10.0 / 20.0)  # shared blocks only
    assert block_error([np.nan], [20.0]) == 0.5 and block_error([25.0, 35.0], [25.0, 35.0]) == 0.0


def test_a_blocks_round_scores_the_time_course_and_its_validation_too(tmp_path, monkeypatch, capsys):
    """``--blocks``: the round's scoring holds the term ``blocks`` and every run is asked to score
    the block speeds, with or without pairs; its validation asks the same; with ``--validate`` the
    flag is refused (a validation scores as the rounds did)."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.traffic.macro import macro_files

    asked = []
    monkeypatch.setattr(gen.calibration.runs, "score", recording_score(asked, lambda params: params["main_vph"] / 1e4))
    for name in macro_files("i80", "0500-0515"):
        tiny_field(tmp_path / name)
    out = tmp_path / "c.json"
    argv = ["--macro", str(tmp_path), "--out", str(out), "--periods", "i80:0500-0515", "--workers", "1"]
    assert cal.main(argv + ["--blocks", "--trials", "2", "--search", "random", "--refine", "0"]) == 0
    (r,) = json.loads(out.read_text())["periods"]["i80:0500-0515"]["rounds"]
    assert r["scoring"]["terms"] == ["macro", "blocks"]
    assert asked and all(a == ScoreTerms(blocks=True) for a in asked)
    asked.clear()
    assert cal.main(argv + ["--validate", "1", "--seeds", "3"]) == 0
    assert asked == [ScoreTerms(blocks=True)]
    assert cal.main(argv + ["--validate", "1", "--blocks"]) == 2
    assert "--blocks scores a search round" in capsys.readouterr().err


def test_score_terms_follow_the_rounds_scoring():
    """A round's scoring terms name the optional terms each run is scored with, and the real file
    each reads: the pairs for headways and I-80's behaviour, the subset for US-101's."""
    from gen.calibration.stages import score_terms

    assert score_terms("i80", "0500-0515", ["macro"], Path("p"), Path("s")) == ScoreTerms()
    assert score_terms("i80", "0400-0415", ["macro", "headways", "spacing"], Path("p"), None) == \
        ScoreTerms(pairs="p", spacing=True)
    assert score_terms("i80", "0400-0415", ["macro", "behaviour"], Path("p"), Path("s")) == ScoreTerms(behaviour="p")
    assert score_terms("us101", "0805-0820", ["macro", "aux", "behaviour", "blocks"], Path("p"), Path("s")) == \
        ScoreTerms(blocks=True, behaviour="s")

def test_a_behaviour_round_scores_behaviour_where_real_trajectories_exist(tmp_path, monkeypatch, capsys):
    """``--behaviour --subset``: a US-101 round's scoring holds the term ``behaviour``, its box the
    drivers' behaviour, every run is asked to score against the subset, and its validation asks
    the same (and refuses to run without the subset); an I-80 5:00 round has no real trajectories
    and scores as before."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.calibration.search import BEHAVIOUR_SEARCH
    from gen.traffic.macro import macro_files

    subset = need_shared("ngsim", "us101_subset_metric.csv.gz")
    asked = []
    monkeypatch.setattr(gen.calibration.runs, "score", recording_score(asked, lambda params: params["main_vph"] / 1e4))
    for name in macro_files("us101", "0805-0820") + macro_files("i80", "0500-0515"):
        tiny_field(tmp_path / name)
    out = tmp_path / "c.json"
    argv = ["--macro", str(tmp_path), "--out", str(out), "--workers", "1"]
    assert cal.main(argv + ["--periods", "us101:0805-0820,i80:0500-0515", "--behaviour", "--subset", str(subset),
                            "--trials", "3", "--batch", "3"]) == 0
    periods = json.loads(out.read_text())["periods"]
    (r,) = periods["us101:0805-0820"]["rounds"]
    assert r["scoring"]["terms"] == ["macro", "aux", "behaviour"]
    assert set(BEHAVIOUR_SEARCH) <= set(r["search"])
    assert all(set(BEHAVIOUR_SEARCH) <= set(t["params"]) for t in r["trials"][-3:])
    (r80,) = periods["i80:0500-0515"]["rounds"]
    assert r80["scoring"]["terms"] == ["macro"] and "awareness" not in r80["search"]
    assert ScoreTerms(behaviour=str(subset)) in asked and ScoreTerms() in asked
    asked.clear()
    assert cal.main(argv + ["--periods", "us101:0805-0820", "--validate", "1", "--seeds", "7"]) == 2
    assert "needs --subset FILE" in capsys.readouterr().err
    assert cal.main(argv + ["--periods", "us101:0805-0820", "--validate", "1", "--seeds", "7", "--subset", str(subset)]) == 0
    assert asked == [ScoreTerms(behaviour=str(subset))]
    assert cal.main(argv + ["--behaviour"]) == 2
    assert "--behaviour needs the real trajectories" in capsys.readouterr().err
    assert cal.main(argv + ["--fix", "awareness=0.01"]) == 2
    assert "awareness" in capsys.readouterr().err
    bad = tmp_path / "bad.csv.gz"
    bad.write_bytes(subset.read_bytes()[:5000])  # a truncated subset
    for path in (tmp_path / "absent.csv.gz", bad):
        assert cal.main(argv + ["--behaviour", "--subset", str(path)]) == 2
        err = capsys.readouterr().err
        assert "--subset" in err and str(path) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_the_lateral_term_adds_the_lateral_error_to_the_us101_behaviour_term(tmp_path, monkeypatch, capsys):
    """``--behaviour --lateral``: the US-101 round's scoring names the term ``lateral`` (so its
    objectives are not compared with, nor its validation runs reused from, a round without it),
    its runs and its validation are asked to score the lateral constant-velocity error; the I-80
    pairs' target (positions not smoothed) does not take it; ``--lateral`` alone is refused."""
    import gen.calibration.cli as cal
    import gen.calibration.runs
    from gen.calibration.objective import BEHAVIOUR_TARGETS, LATERAL_FIGURE, scored_figures, scoring
    from gen.traffic.macro import macro_files

    us, i80 = BEHAVIOUR_TARGETS[("us101", "0750-0805")], BEHAVIOUR_TARGETS[("i80", "0400-0415")]
    assert scored_figures(us) == us.figures and LATERAL_FIGURE not in us.figures
    assert scored_figures(us, lateral=True) == (*us.figures, LATERAL_FIGURE)
    assert scored_figures(i80, lateral=True) == i80.figures
    assert scoring("us101", "0750-0805", [0], 5, None, behaviour=True, subset="s", lateral=True)["terms"] == \
        ["macro", "aux", "behaviour", "lateral"]
    assert scoring("i80", "0400-0415", [0], 5, "p", behaviour=True, lateral=True)["terms"] == \
        ["macro", "headways", "behaviour"]
    assert scoring("us101", "0750-0805", [0], 5, None, lateral=True)["terms"] == ["macro", "aux"]
    # the US-101 behaviour term measures part of the subset's rows, so its scoring names them; the
    # I-80 one (all of the pairs) and a scoring without the term keep their identity
    assert scoring("us101", "0750-0805", [0], 5, None, behaviour=True, subset="s")["behaviour_rows"] == \
        "the first 50% of each period's time less 8 s"
    assert "behaviour_rows" not in scoring("i80", "0400-0415", [0], 5, "p", behaviour=True)
    assert "behaviour_rows" not in scoring("us101", "0750-0805", [0], 5, None, subset="s")

    for name in macro_files("us101", "0805-0820"):
        tiny_field(tmp_path / name)
    out = tmp_path / "c.json"
    argv = ["--macro", str(tmp_path), "--out", str(out), "--workers", "1", "--periods", "us101:0805-0820"]
    assert cal.main(argv + ["--lateral"]) == 2
    assert "--lateral" in capsys.readouterr().err and not out.exists()
    subset = need_shared("ngsim", "us101_subset_metric.csv.gz")
    asked = []
    monkeypatch.setattr(gen.calibration.runs, "score", recording_score(asked, lambda params: params["main_vph"] / 1e4))
    assert cal.main(argv + ["--behaviour", "--lateral", "--subset", str(subset), "--trials", "2", "--batch", "2"]) == 0
    (r,) = json.loads(out.read_text())["periods"]["us101:0805-0820"]["rounds"]
    assert r["scoring"]["terms"] == ["macro", "aux", "behaviour", "lateral"]
    assert set(asked) == {ScoreTerms(behaviour=str(subset), lateral=True)}
    asked.clear()
    assert cal.main(argv + ["--validate", "1", "--seeds", "7", "--subset", str(subset)]) == 0
    assert asked == [ScoreTerms(behaviour=str(subset), lateral=True)]


def test_a_lateral_term_scores_the_lateral_error():
    """The behaviour term with the lateral figure: a run whose lateral error is off by half
    scores half an error more, over one more figure, than the same run without it."""
    import dataclasses

    from gen.calibration.objective import BEHAVIOUR_TARGETS, behaviour_error, real_behaviour, scored_figures

    subset = str(need_shared("ngsim", "us101_subset_metric.csv.gz"))
    rb = real_behaviour(subset, "us101", "0750-0805")
    b = rb.behaviour
    off = dataclasses.replace(b, cv_lat_rmse_m=b.cv_lat_rmse_m[:-1] + (b.cv_lat_rmse_m[-1] / 2,))
    target = BEHAVIOUR_TARGETS[("us101", "0750-0805")]
    assert behaviour_error(off, b, scored_figures(target)) == 0.0
    figs = scored_figures(target, lateral=True)
    assert behaviour_error(off, b, figs) == pytest.approx(0.5 / len(figs))


def test_a_runs_behaviour_record_scores_the_figures_its_terms_name():
    """:func:`gen.calibration.runs.behaviour_record` (what a scored run records and adds to its
    objective): the target's four figures without ``lateral``, the lateral error fifth with it,
    the error the mean relative error of exactly those figures plus the share of vehicles lost."""
    from gen.calibration.objective import BEHAVIOUR_TARGETS, LATERAL_FIGURE, behaviour_error, measure, real_behaviour
    from gen.calibration.runs import ScoreTerms, behaviour_record

    subset = str(need_shared("ngsim", "us101_subset_metric.csv.gz"))
    frames = range(0, 600)
    tracks = {v: [(f, 1.8 + 3.66 * (lane - 1) + 0.3 * np.sin(f / 40 + v), 20.0 * v + 1.2 * f, lane) for f in frames]
              for v, lane in ((1, 1), (2, 2), (3, 3), (4, 2))}
    tracks[5] = [(f, 1.8 + (3.66 if f >= 300 else 0.0), 30.0 + 1.1 * f, 2 if f >= 300 else 1) for f in frames]
    table = make_table(tracks, location="us101", period="0750-0805")
    table.loc[table["vehicle_id"] == 4, "flagged"] = True  # one of five lost
    target = BEHAVIOUR_TARGETS[("us101", "0750-0805")]
    real = real_behaviour(subset, "us101", "0750-0805").behaviour
    sim = measure(table, target)
    plain = behaviour_record(table, "us101", "0750-0805", ScoreTerms(behaviour=subset))
    lat = behaviour_record(table, "us101", "0750-0805", ScoreTerms(behaviour=subset, lateral=True))
    assert plain["figures"] == list(target.figures) and lat["figures"] == [*target.figures, LATERAL_FIGURE]
    assert plain["lost_share"] == lat["lost_share"] == pytest.approx(0.2)
    assert plain["error"] == pytest.approx(behaviour_error(sim, real, target.figures, 0.2))
    assert lat["error"] == pytest.approx(behaviour_error(sim, real, (*target.figures, LATERAL_FIGURE), 0.2))
    assert lat["error"] != pytest.approx(plain["error"])


def test_behaviour_error_and_the_real_targets():
    from gen.calibration.objective import BEHAVIOUR_TARGETS, behaviour_error, real_behaviour
    from gen.traffic.behaviour import figure

    pairs = need_shared("ngsim", "i80_0400-0415_carfollowing_pairs.parquet")
    rb = real_behaviour(str(pairs), "i80", "0400-0415")
    assert rb.target == BEHAVIOUR_TARGETS[("i80", "0400-0415")] and rb.target.lanes == (1, 2, 3)
    figs = rb.target.figures
    assert behaviour_error(rb.behaviour, rb.behaviour, figs) == 0.0
    import dataclasses

    half = dataclasses.replace(rb.behaviour, dv_1s_sd_mps=rb.behaviour.dv_1s_sd_mps / 2,
                               cv_lon_rmse_m=rb.behaviour.cv_lon_rmse_m[:-1] + (float("nan"),))
    # dv_1s off by 50 %, the 5 s error unsampled (1), the other two exact: mean 1.5 / 4
    assert behaviour_error(half, rb.behaviour, figs) == pytest.approx(1.5 / len(figs))
    assert behaviour_error(half, rb.behaviour, figs, lost_share=0.1) == pytest.approx(1.5 / len(figs) + 0.1)
    assert figure(rb.behaviour, "cv_lon_rmse_5s") == rb.behaviour.cv_lon_rmse_m[-1]
    with pytest.raises(ValueError, match="no real trajectories"):
        real_behaviour(str(pairs), "i80", "0500-0515")
    # the US-101 targets: 7:50 its own vehicles, 8:05 and 8:20 the three periods pooled, each
    # period's first half less 8 s (of its 239, 51 and 10 vehicles, 158, 34 and 4 are seen there)
    subset = str(need_shared("ngsim", "us101_subset_metric.csv.gz"))
    own, pooled = real_behaviour(subset, "us101", "0750-0805"), real_behaviour(subset, "us101", "0805-0820")
    assert own.behaviour.vehicles == 158 and pooled.behaviour.vehicles == 196
    assert real_behaviour(subset, "us101", "0820-0835").behaviour == pooled.behaviour
    assert own.behaviour.lane_changes_per_vkm == pytest.approx(1.24, abs=0.02)


def test_a_target_measures_both_sides_alike():
    """The I-80 target measures car following as the pairs hold it: a vehicle that changes lanes
    or follows for less than 30 s leaves no window; the US-101 target smooths before measuring."""
    from gen.calibration.objective import BEHAVIOUR_TARGETS, measured_rows
    from gen.table import derive_leaders

    f = np.arange(0, 500)
    tracks = {1: [(int(k), 1.8, 100.0 + k, 1) for k in f], 2: [(int(k), 1.8, 80.0 + k, 1) for k in f],
              3: [(int(k), 5.4, 60.0 + k, 2) for k in f[:200]]}  # 3 has no leader
    t = derive_leaders(make_table(tracks))
    rows = measured_rows(t, BEHAVIOUR_TARGETS[("i80", "0400-0415")])
    assert set(rows["vehicle_id"]) == {2}  # the follower only, all of its 50 s
    assert len(rows) == 500
    noisy = t.copy()
    noisy["local_y_m"] += np.where(noisy["frame"] % 2 == 0, 0.05, -0.05).astype("float32")
    sm = measured_rows(noisy, BEHAVIOUR_TARGETS[("us101", "0750-0805")])
    inner = sm["frame"].between(10, 480) & (sm["vehicle_id"] == 1)
    assert np.abs(sm.loc[inner, "local_y_m"] - (100.0 + sm.loc[inner, "frame"])).max() < 0.01


def test_a_round_on_other_workers_is_the_same_round(tmp_path):
    """The executor's options (--workers, --executor) say where runs go, not what they compute: a
    round interrupted on two workers resumes on one, and a recorded round is skipped whatever
    workers the rerun names; any other change of the command is another round."""
    from optuna.distributions import FloatDistribution

    from gen.calibration import optuna_round
    from gen.calibration.stages import _recorded
    from gen.executor_args import without_executor

    assert without_executor("calibrate --macro m --workers 2 --executor ray:a:1 --trials 3") == \
        "calibrate --macro m --trials 3"
    assert without_executor("calibrate --workers=2 --seed 1") == "calibrate --seed 1"
    fig = {"speed_kmh": 1.0, "flow_vph": 1.0, "density_vpkm": 1.0}

    def score(cands, on_trial=None):
        out = [Trial(params=c, seed=0, objective=abs(c["main_vph"] - 7000.0), sim=fig, real=fig, teleports=0,
                     collisions=0, wall_s=0.0) for c in cands]
        for i, t in enumerate(out):
            if on_trial:
                on_trial(i, t)
        return out

    base = FIRST_SETTINGS[("i80", "0500-0515")]
    space = {"main_vph": FloatDistribution(6000.0, 8000.0)}
    journal = tmp_path / "r.journal"

    def run(command, trials):
        return optuna_round.run_round(journal=journal, name="i80:0500-0515", identity={"command": command, "seed": 0},
                                      seed=0, space=space, enqueued=[], base=base, fixed={}, trials=trials, batch=1,
                                      score=score)

    first = run("calibrate --trials 2 --workers 2", 1)  # as if interrupted after one trial
    again = run("calibrate search --workers 1 --trials 2", 2)  # the verb form resumes the flag form's journal
    assert [t.params for t in again[:1]] == [t.params for t in first]
    with pytest.raises(ValueError, match="another command"):
        run("calibrate --trials 2 --seed 5", 2)
    head = dict(command="calibrate --macro m --workers 2", seed=0, minutes=5.0, search={}, network=1)
    entry = {"rounds": [Round(trials=[], **head).to_dict()]}
    assert _recorded(entry, {**head, "command": "calibrate --macro m --workers 1"})
    assert not _recorded(entry, {**head, "command": "calibrate --macro n --workers 2"})


def test_report_runs_in_a_pool_stop_cleanly_on_a_failing_run(tmp_path):
    """A run that fails in a pool worker ends calibration-report's runs with that run's error (the
    pool stopped, the stopped workers' temporary run directories cleaned), not another one."""
    from dataclasses import replace

    from gen.calibration.report import period_run, run_periods

    spec = period_run("i80", "0400-0415", 0.1, tmp_path / "runs", seed=0)
    bad = [replace(spec, period="0000-0015", out=tmp_path / "runs" / f"bad-s{i}") for i in range(2)]
    with pytest.raises(Exception) as e:
        run_periods(bad, 2)
    assert not isinstance(e.value, TypeError), e.value
    assert "0000-0015" in str(e.value)
    assert not list((tmp_path / "runs").glob(".*tmp*"))


@pytest.mark.parametrize("stride_s", [2.0, 8.0])  # the studies' presets' strides (checked below)
def test_us101_behaviour_targets_share_no_frame_with_the_studies_real_test_windows(stride_s):
    """The US-101 behaviour targets measure real rows the sim-to-real study never tests on: every
    measured row's frame is before the first frame (history included, any agent) of the study's
    real test windows, and their share is the study's target test share."""
    from gen.calibration.objective import BEHAVIOUR_TARGETS, US101_MEASURED_SHARE, measured_real_rows
    from gen.ngsim.read import read_metric_subset
    from gen.ngsim.run import NgsimRequest, read_run
    from gen.scenes import WindowConfig
    from study.catalogue import PRESETS, STUDIES, TEST_FRACTION
    from study.splits import _frames, time_blocks

    subset = need_shared("ngsim", "us101_subset_metric.csv.gz")
    assert US101_MEASURED_SHARE == 1 - TEST_FRACTION["target"]
    assert {p.stride_s for p in PRESETS.values()} == {2.0, 8.0}
    target = STUDIES["sim-to-real"][1]
    sc = read_run(NgsimRequest((str(subset),), target.location, target.period,
                               window=WindowConfig(stride_s=stride_s))).scenes
    _, _, te = time_blocks(sc, TEST_FRACTION["target"], PRESETS["standard"].val_fraction)
    first_test_frame = int(_frames(sc.subset(te)).min())
    sub, _ = read_metric_subset(subset, "us101")
    for (loc, per), t in BEHAVIOUR_TARGETS.items():
        if loc != target.location or target.period not in t.real_periods:
            continue
        assert t.measured_share == US101_MEASURED_SHARE
        rows = sub[sub["period"].isin(t.real_periods).to_numpy()]
        kept = measured_real_rows(rows, t.measured_share)
        mine = kept[kept["period"] == target.period]
        assert 0 < len(mine) < (rows["period"] == target.period).sum()
        assert int(mine["frame"].max()) < first_test_frame


def test_a_validation_refuses_rounds_scored_against_other_real_rows():
    """A US-101 period's rounds whose behaviour term measured all of the subset's rows (the target
    before it held out the studies' test time) are refused by a validation under the current
    target, whose rows they name otherwise; the I-80 target (all of the pairs) is unaffected."""
    from gen.calibration import stages
    from gen.calibration.objective import scoring

    old = {"network": 1, "terms": ["macro", "aux", "behaviour"], "seeds": [0], "minutes": 5}
    with pytest.raises(ValueError, match="us101:0750-0805: its rounds scored behaviour against the real rows all"):
        stages._same_behaviour_rows("us101:0750-0805", old)
    stages._same_behaviour_rows("us101:0750-0805", scoring("us101", "0750-0805", [0], 5, None, behaviour=True, subset="s"))
    stages._same_behaviour_rows("i80:0400-0415", scoring("i80", "0400-0415", [0], 5, "p", behaviour=True))
    with pytest.raises(ValueError, match="target now measures all"):
        stages._same_behaviour_rows("i80:0400-0415", {**old, "behaviour_rows": "the first 50% of each period's time less 8 s"})


def test_the_measured_rows_end_before_a_test_block_of_a_wider_recording():
    """A user's full NGSIM file may start its 7:50-8:05 rows earlier than the subset (frame 0): the
    study's first test frame is then earliest, the middle of its windows' span less the history;
    the subset's measured rows still end before it."""
    from gen.calibration.objective import US101_MEASURED_SHARE, measured_real_rows
    from gen.ngsim.read import read_metric_subset
    from study.catalogue import TEST_FRACTION

    sub, _ = read_metric_subset(need_shared("ngsim", "us101_subset_metric.csv.gz"), "us101")
    rows = sub[sub["period"] == "0750-0805"]
    kept = measured_real_rows(rows, US101_MEASURED_SHARE)
    history, future = 30, 50  # 10 Hz frames of a window's 3 s history and 5 s future
    f0, f1 = 0 + history, int(rows["frame"].max()) - future  # the widest span of current frames
    first_test_frame = f1 - TEST_FRACTION["target"] * (f1 - f0) - history
    assert int(kept["frame"].max()) < first_test_frame


def test_the_report_says_when_the_installed_preset_was_scored_against_other_real_rows(tmp_path):
    from gen.calibration.behaviour_report import rows_note
    from gen.calibration.objective import scoring

    def log(how):
        f = tmp_path / "rounds.json"
        f.write_text(json.dumps({"periods": {"us101:0750-0805": {"rounds": [
            Round(command="r", seed=0, minutes=15.0, search={}, trials=[], scoring=how).to_dict()]}}}))
        return f

    new = scoring("us101", "0750-0805", [0], 15, None, behaviour=True, subset="s")
    assert rows_note("us101", "0750-0805", log(new)) == ""
    old = {k: v for k, v in new.items() if k != "behaviour_rows"}
    assert "fitted against the real rows of all, not these (the first 50%" in rows_note("us101", "0750-0805", log(old))
    assert rows_note("us101", "0750-0805", log(scoring("us101", "0750-0805", [0], 15, None))) == ""
