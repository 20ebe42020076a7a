"""NGSIM readers: both public formats written by the tests, the shared real subset, bad input."""

import gzip
import zipfile

import numpy as np
import pandas as pd
import pytest

from gen.ngsim.cli import main as ngsim_main
from gen.ngsim.fileformat import EXPORT_EXTRA, RAW_COLUMNS
from gen.ngsim.read import NgsimFormatError, lanes_from_local_x, read_export, read_metric_subset, read_ngsim, read_raw
from gen.ngsim.smooth import smooth_positions
from gen.ngsim.write import write_raw
from gen.table import conform
from tests.factories import make_table, need_shared


def three_period_table(location="i80", periods=("0400-0415", "0500-0515", "0515-0530")):
    """Two vehicles per period, 30 s each; vehicle 2 changes from lane 2 to lane 3 at frame 150."""
    parts = []
    for per in periods:
        tracks = {
            1: [(f, 1.83, 10 + 1.0 * f, 1) for f in range(1, 301)],
            2: [(f, 5.49 if f < 150 else 9.15, 5 + 1.2 * f, 2 if f < 150 else 3) for f in range(1, 301)],
        }
        parts.append(make_table(tracks, location, per))
    return conform(pd.concat(parts, ignore_index=True))


def raw_lines(tmp_path, table):
    write_raw(table, tmp_path / "src.txt")
    return (tmp_path / "src.txt").read_text().splitlines()


def test_raw_reader_three_periods_and_lane_change(tmp_path):
    t = three_period_table()
    write_raw(t, tmp_path / "trajectories-0400-0415.txt")
    back, s = read_raw(tmp_path / "trajectories-0400-0415.txt")
    assert s.periods == {"0400-0415": 600, "0500-0515": 600, "0515-0530": 600}
    assert set(back["location"]) == {"i80"}
    v2 = back[(back["vehicle_id"] == 2) & (back["period"] == "0500-0515")]
    assert v2["lane_id"].iloc[0] == 2 and v2["lane_id"].iloc[-1] == 3
    assert back["local_y_m"].max() == pytest.approx(t["local_y_m"].max(), abs=1e-3)  # feet -> metres


def test_compressed_raw(tmp_path):
    t = three_period_table("us101", ("0750-0805", "0805-0820", "0820-0835"))
    write_raw(t, tmp_path / "a.txt")
    data = (tmp_path / "a.txt").read_bytes()
    (tmp_path / "trajectories-0750am-0805am.txt.gz").write_bytes(gzip.compress(data))
    with zipfile.ZipFile(tmp_path / "us-101.zip", "w") as zf:
        zf.writestr("trajectories-0750am-0805am.txt", data)
    a, _ = read_raw(tmp_path / "trajectories-0750am-0805am.txt.gz")
    b, _ = read_raw(tmp_path / "us-101.zip")
    pd.testing.assert_frame_equal(a, b)
    assert set(a["period"]) == {"0750-0805", "0805-0820", "0820-0835"}


def test_the_parser_reads_exactly_the_bytes_checked_through_a_private_copy(tmp_path, monkeypatch):
    """Raw text is parsed by path from a private in-memory copy of the bytes read and checked
    (pandas' parallel reader for local files runs on files from 5 MiB): the frame equals the
    buffer parse's, LF and CRLF, and a plain file under a compressed file's name reads as text."""
    import io

    import gen.ngsim.read as R

    rng = np.random.default_rng(0)
    rows = np.column_stack([rng.integers(1, 3000, 70_000), rng.integers(1, 9000, 70_000),
                            rng.normal(0, 500, (70_000, 16)).round(3)])
    text = "\n".join(" ".join(f"{v:g}" for v in r) for r in rows).encode() + b"\n"
    assert len(text) > 5 << 20
    seen = []
    real = R.pd.read_csv
    monkeypatch.setattr(R.pd, "read_csv", lambda src, **kw: seen.append(str(src)[:14]) or real(src, **kw))
    for data in (text, text.replace(b"\n", b"\r\n")):
        got = R._read_text(data, sep=r"\s+", header=None, names=RAW_COLUMNS, engine="c")
        want = real(io.BytesIO(data), sep=r"\s+", header=None, names=RAW_COLUMNS, engine="c")
        pd.testing.assert_frame_equal(got, want)
    assert seen == ["/proc/self/fd/"] * 2
    t = three_period_table()
    write_raw(t, tmp_path / "trajectories-0400-0415.txt.gz")  # plain text, a gzip file's name
    back, s = read_raw(tmp_path / "trajectories-0400-0415.txt.gz")
    assert s.rows_read == len(t) and set(back["period"]) == {"0400-0415", "0500-0515", "0515-0530"}


def write_export(tmp_path, lower=False, dup=True):
    i80 = three_period_table()
    us = three_period_table("us101", ("0750-0805", "0805-0820", "0820-0835"))
    frames = []
    for t, loc in ((i80, "i-80"), (us, "us-101")):
        write_raw(t, tmp_path / "x.txt")
        df = pd.read_csv(tmp_path / "x.txt", sep=" ", header=None, names=RAW_COLUMNS)
        for c in EXPORT_EXTRA:
            df[c] = ""
        df["Location"] = loc
        frames.append(df)
    other = frames[0].head(50).copy()
    other["Location"] = "peachtree"
    df = pd.concat(frames + [other], ignore_index=True)
    if dup:
        df = pd.concat([df, df.iloc[::7]], ignore_index=True)  # exact duplicate rows
    df = df.sample(frac=1.0, random_state=0)  # unsorted
    if lower:
        df.columns = [c.lower() for c in df.columns]
    path = tmp_path / "NGSIM.csv"
    df.to_csv(path, index=False)
    return path, df


@pytest.mark.parametrize("lower", [False, True])
def test_export_reader(tmp_path, lower):
    path, df = write_export(tmp_path, lower=lower)
    t, s = read_export(path)
    loc = df["location" if lower else "Location"]
    assert s.rows_read == len(df)
    assert s.other_locations_skipped == int((loc == "peachtree").sum())
    freeway = df[loc != "peachtree"]
    assert s.duplicates_dropped == int(freeway.duplicated().sum()) > 0
    assert len(t) == 3600
    raw_t = three_period_table()
    mine = conform(t[t["location"] == "i80"])
    assert np.allclose(mine["local_y_m"], raw_t["local_y_m"], atol=1e-3)
    only_us, _ = read_export(path, location="us101")
    assert set(only_us["location"]) == {"us101"} and len(only_us) == 1800


def test_cli_writes_run_and_summary(tmp_path):
    path, _ = write_export(tmp_path)
    out = tmp_path / "out"
    assert ngsim_main([str(path), "--out", str(out), "--location", "i80", "--smooth", "0.5"]) == 0
    import json

    meta = json.loads((out / "meta.json").read_text())
    assert meta["source"] == "ngsim" and meta["summary"]["duplicates_dropped"] > 0
    assert meta["smoothing"].startswith("symmetric moving average")
    from gen import load_scenes

    sc = load_scenes(out)
    assert len(sc) > 0 and set(sc.source) == {"ngsim"}


def test_shared_us101_subset():
    path = need_shared("ngsim", "us101_subset_metric.csv.gz")
    t, s = read_metric_subset(path)
    assert t.groupby("period")["vehicle_id"].nunique().to_dict() == {"0750-0805": 239, "0805-0820": 51, "0820-0835": 10}
    assert s.rows_read == 171914 and s.lanes_from_local_x
    assert t["speed_mps"].between(0, 35).all() and 8 < t["speed_mps"].mean() < 15
    lanes = t["lane_id"].value_counts()
    assert set(lanes.index) <= {1, 2, 3, 4, 5, 6} and all(lanes.get(k, 0) > 10000 for k in (1, 2, 3, 4, 5))
    from gen.scenes import extract_scenes

    sc = extract_scenes(t, source="ngsim")
    assert len(sc) > 1000


def test_lanes_from_local_x():
    x = np.array([2.0, 5.9, 9.0, 12.7, 16.2, 19.6])
    assert lanes_from_local_x(x, np.array([2.1, 5.7, 9.2, 12.6, 16.0])).tolist() == [1, 2, 3, 4, 5, 6]


def test_smoothing_keeps_straight_tracks():
    t = three_period_table()
    sm, desc = smooth_positions(t, 1.0)
    v1 = sm[(sm["vehicle_id"] == 1)]
    assert np.allclose(v1["speed_mps"], 10.0, atol=1e-3)  # 1 m per frame = 10 m/s
    assert "11 frames" in desc


# ------------------------------------------------------------------ bad input


def _raw_file(tmp_path, lines, name="trajectories-0400-0415.txt"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("mutate,match", [
    (lambda ls: ls[:5] + [" ".join(ls[5].split()[:10])] + ls[6:], r"line 6: truncated line"),
    (lambda ls: ls[:-1] + [" ".join(ls[-1].split()[:12])], r"line 1800: truncated line"),
    (lambda ls: ls[:3] + [ls[3] + " 7"] + ls[4:], r"line 4: extra column"),
    (lambda ls: ls[:8] + [ls[8].replace(ls[8].split()[5], "abc", 1)] + ls[9:], r"line 9, column 'Local_Y': not a number"),
    (lambda ls: ls[:8] + [ls[8].replace(ls[8].split()[5], "nan", 1)] + ls[9:], r"line 9, column 'Local_Y': missing or NaN"),
    (lambda ls: ls[:2] + [ls[3], ls[2]] + ls[4:], r"line 4, column 'Frame_ID'.*jumps backwards"),
])
def test_bad_raw_input(tmp_path, mutate, match):
    ls = raw_lines(tmp_path, three_period_table())
    p = _raw_file(tmp_path, mutate(ls))
    with pytest.raises(NgsimFormatError, match=match) as e:
        read_raw(p)
    assert str(p) in str(e.value)


def test_empty_file_and_unknown_period(tmp_path):
    p = _raw_file(tmp_path, [""], "trajectories-0400-0415.txt")
    with pytest.raises(NgsimFormatError, match="empty file"):
        read_raw(p)
    ls = raw_lines(tmp_path, three_period_table())
    bad = []
    for ln in ls:  # shift Global_Time by 2 hours: no I-80 period starts then
        f = ln.split()
        f[3] = str(int(f[3]) + 2 * 3600 * 1000)
        bad.append(" ".join(f))
    with pytest.raises(NgsimFormatError, match="line 1, column 'Global_Time': period cannot be told"):
        read_raw(_raw_file(tmp_path, bad))


def test_metres_declared_but_feet_given(tmp_path):
    path = tmp_path / "sub.csv"
    df = pd.DataFrame({"period": "0750am-0805am", "Vehicle_ID": 1, "Frame_ID": np.arange(1, 101),
                       "Total_Frames": 100, "Global_Time": 1118846978900 + 100 * np.arange(1, 101),
                       "local_x(m)": 20.0, "local_y(m)": 1500.0 + np.arange(100), "v_Vel(m)": 30.0,
                       "v_Acc(m)": 0.0})
    df.to_csv(path, index=False)
    with pytest.raises(NgsimFormatError, match=r"line 2, column 'Local_Y'.*feet given where metres"):
        read_metric_subset(path)


def test_export_missing_and_extra_columns(tmp_path):
    path, _ = write_export(tmp_path, dup=False)
    df = pd.read_csv(path)
    df.drop(columns=["v_Vel"]).to_csv(tmp_path / "missing.csv", index=False)
    with pytest.raises(NgsimFormatError, match=r"line 1: missing column\(s\) \['v_vel'\]"):
        read_export(tmp_path / "missing.csv")
    df.assign(Extra=1).to_csv(tmp_path / "extra.csv", index=False)
    with pytest.raises(NgsimFormatError, match=r"unexpected column\(s\) \['extra'\]"):
        read_export(tmp_path / "extra.csv")


def test_cli_bad_input_writes_nothing(tmp_path, capsys):
    ls = raw_lines(tmp_path, three_period_table())
    p = _raw_file(tmp_path, ls[:-1] + [" ".join(ls[-1].split()[:5])])
    out = tmp_path / "out"
    assert ngsim_main([str(p), "--out", str(out)]) == 2
    assert "truncated line" in capsys.readouterr().err
    assert not out.exists() and not any(x.name.startswith(".out") for x in tmp_path.iterdir())


def test_read_ngsim_mixed_and_duplicates_across_files(tmp_path):
    t = three_period_table()
    write_raw(t, tmp_path / "trajectories-0400-0415.txt")
    write_raw(t, tmp_path / "copy-i80.txt")
    both, s = read_ngsim([tmp_path / "trajectories-0400-0415.txt", tmp_path / "copy-i80.txt"])
    assert len(both) == len(t) and s.duplicates_dropped == len(t)
