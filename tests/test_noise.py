"""Observation noise (gen.ngsim.noise): the band-limited noise's spread and correlation, its
addition (seeded, positions only, the input untouched), the fit recovering a known noise, the
real subset's residual, and ``gen-scenes --observation-noise ngsim`` end to end."""

import json

import numpy as np
import pandas as pd
import pytest

from gen.ngsim.noise import NGSIM_NOISE, ObservationNoise, add_noise, band_noise, fit_noise, residual_figures
from gen.table import conform
from tests.factories import need_shared


def straight_table(n_veh=40, n_frames=600, seed=1) -> pd.DataFrame:
    """Vehicles at constant speeds along straight lines: no residual about a moving average."""
    rng = np.random.default_rng(seed)
    rows = []
    for v in range(1, n_veh + 1):
        f = np.arange(n_frames) + int(rng.integers(0, 50))
        speed, x0 = rng.uniform(5, 25), rng.uniform(1, 15)
        rows.append(pd.DataFrame({"location": "us101", "period": "0750-0805", "vehicle_id": v, "frame": f,
                                  "time_s": f * 0.1, "local_x_m": x0, "local_y_m": speed * (f - f[0]) * 0.1,
                                  "speed_mps": speed, "accel_mps2": 0.0, "lane_id": 1 + int(x0 // 3.7), "length_m": 4.5,
                                  "width_m": 1.8, "v_class": 2, "preceding_id": 0, "following_id": 0,
                                  "space_headway_m": 0.0, "time_headway_s": 0.0, "flagged": False}))
    return conform(pd.concat(rows, ignore_index=True))


def test_band_noise_has_its_spread_and_a_linear_correlation():
    n = 200_000
    z = np.random.default_rng(0).standard_normal(n)
    e = band_noise(np.array([0]), np.array([n]), 0.3, 5, z)
    assert e.std() == pytest.approx(0.3, rel=0.02)
    for lag in (1, 2, 4, 5, 7):
        r = np.corrcoef(e[lag:], e[:-lag])[0, 1]
        assert r == pytest.approx(max(0.0, 1 - lag / 5), abs=0.02)
    # tracks laid end to end never average across a boundary
    e2 = band_noise(np.array([0, 3]), np.array([3, 3]), 1.0, 5, np.r_[np.ones(3), -np.ones(3)])
    assert np.all(e2[:3] > 0) and np.all(e2[3:] < 0)


def test_add_noise_is_seeded_changes_positions_only_and_leaves_the_input():
    t = straight_table(5, 200)
    before = t.copy()
    a, b, c = add_noise(t, NGSIM_NOISE, 3), add_noise(t, NGSIM_NOISE, 3), add_noise(t, NGSIM_NOISE, 4)
    pd.testing.assert_frame_equal(t, before)
    pd.testing.assert_frame_equal(a, b)
    assert not np.array_equal(a["local_y_m"], c["local_y_m"])
    for col in t.columns:
        same = np.array_equal(a[col].to_numpy(), t[col].to_numpy())
        assert same == (col not in ("local_x_m", "local_y_m")), col
    d = (a["local_y_m"] - t["local_y_m"]).to_numpy()
    assert d.std() == pytest.approx(NGSIM_NOISE.sd_y_m, rel=0.15)


def test_the_fit_recovers_a_known_noise():
    clean = straight_table()
    truth = ObservationNoise(sd_x_m=0.05, sd_y_m=0.2, width_x=3, width_y=7)
    noisy = add_noise(clean, truth, 11)
    fit = fit_noise(noisy, clean, seed=0)
    assert (fit.width_x, fit.width_y) == (3, 7)
    assert fit.sd_x_m == pytest.approx(0.05, rel=0.1) and fit.sd_y_m == pytest.approx(0.2, rel=0.1)


def test_the_real_subsets_residual_and_the_shipped_model():
    """The measured rows of the subset (the behaviour targets' first halves) have the residual the
    shipped model was fitted to; the model added to straight tracks makes a residual no larger."""
    from gen.calibration.objective import US101_MEASURED_SHARE, measured_real_rows
    from gen.ngsim.read import read_metric_subset

    sub, _ = read_metric_subset(need_shared("ngsim", "us101_subset_metric.csv.gz"), "us101")
    real = measured_real_rows(sub[sub["lane_id"].between(1, 5).to_numpy()], US101_MEASURED_SHARE)
    fig = residual_figures(real)
    assert fig["local_x_m"]["sd"] == pytest.approx(0.030, abs=0.003)
    assert fig["local_y_m"]["sd"] == pytest.approx(0.076, abs=0.008)
    on_straight = residual_figures(add_noise(straight_table(), NGSIM_NOISE, 0))
    for col in ("local_x_m", "local_y_m"):
        assert on_straight[col]["sd"] <= 1.05 * fig[col]["sd"]
    assert on_straight["local_y_m"]["sd"] > 0.5 * fig["local_y_m"]["sd"]  # laterally SUMO's own wander makes most of it


def test_gen_scenes_with_observation_noise(tmp_path, capsys):
    from gen import load_scenes
    from gen.cli import main

    args = ["--minutes", "0.3", "--warmup-s", "30", "--no-progress", "--location", "us101", "--period", "uncongested"]
    clean, noisy = tmp_path / "clean", tmp_path / "noisy"
    assert main(args + ["--out", str(clean)]) == 0
    assert main(args + ["--observation-noise", "ngsim", "--out", str(noisy)]) == 0
    meta = json.loads((noisy / "meta.json").read_text())
    assert meta["observation_noise"]["name"] == "ngsim" and meta["observation_noise"]["seed"] == 0
    assert meta["observation_noise"]["sd_y_m"] == NGSIM_NOISE.sd_y_m
    assert meta["key"] != json.loads((clean / "meta.json").read_text())["key"]
    a, b = pd.read_parquet(clean / "trajectories.parquet"), pd.read_parquet(noisy / "trajectories.parquet")
    assert len(a) == len(b) and np.array_equal(a["speed_mps"], b["speed_mps"])  # the same traffic
    d = (b["local_y_m"] - a["local_y_m"]).to_numpy()
    assert d.std() == pytest.approx(NGSIM_NOISE.sd_y_m, rel=0.3)
    sa, sb = load_scenes(clean), load_scenes(noisy)
    assert len(sa) == len(sb) and not np.array_equal(sa.pos, sb.pos)
    # the clean run's folder is another run's: replacing it takes --overwrite
    assert main(args + ["--observation-noise", "ngsim", "--out", str(clean)]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_a_noisy_run_has_its_own_default_folder():
    from gen.cli import ScenesConfig, run_specs

    _, clean = run_specs(ScenesConfig(location="us101", period="uncongested"), False)
    _, noisy = run_specs(ScenesConfig(location="us101", period="uncongested", observation_noise="ngsim"), False)
    assert [p.name for p in clean] == ["us101-0750-0805-s0"] and [p.name for p in noisy] == ["us101-0750-0805-noise-ngsim-s0"]


def test_the_fit_command_refuses_a_noisy_run(tmp_path, capsys):
    from gen.ngsim.noise import main

    run = tmp_path / "run"
    run.mkdir()
    straight_table(2, 50).to_parquet(run / "trajectories.parquet")
    (run / "meta.json").write_text(json.dumps({"observation_noise": {"name": "ngsim"}}))
    assert main(["unused.csv.gz", str(run / "trajectories.parquet")]) == 2
    assert "observation noise added" in capsys.readouterr().err
