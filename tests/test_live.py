"""Live libsumo loop on a tiny freeway with tiny checkpoints: streaming figures equal the offline
evaluation of the same run, closed loop, the overlay in a real headless browser, bad input."""

import dataclasses
import json
import shutil
import subprocess

import numpy as np
import pytest

from gen.scenes import WindowConfig, extract_scenes
from gen.sumo_run import record
from model import registry
from model.checkpoint import Checkpoint, load_checkpoint
from model.train import TrainConfig, train
from study.live import LiveConfig, closed_loop_report, offline_metrics, run_scenario, write_outputs
from sumo_scenarios.build import build_scenario
from tests.factories import tiny_settings, tiny_site

SETTINGS = tiny_settings(main_vph=3000.0, bottleneck_lanes=1, bottleneck_speed_mps=8.0)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    return build_scenario(tiny_site(section_m=300.0, with_ramp=True), SETTINGS, seed=4, minutes=0.6, directory=d)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, tiny_run):
    sc, table, _ = tiny_run
    scenes = extract_scenes(table, dataclasses.replace(WindowConfig(), stride_s=1.0), site=sc.site)
    d = tmp_path_factory.mktemp("ck")
    out = {}
    for name in ("const_vel", "gcn_transformer_da"):
        cfg = registry.make_config(name, registry.TINY[name])
        train(name, cfg, scenes, scenes, TrainConfig(epochs=1, batch_size=32), d / f"{name}.pt", progress=False)
        out[name] = d / f"{name}.pt"
    return out


@pytest.mark.parametrize("name,every", [("const_vel", 0.2), ("gcn_transformer_da", 0.2), ("const_vel", 1.0)])
def test_streaming_equals_offline(scenario, checkpoints, name, every):
    model, norm, ck = load_checkpoint(checkpoints[name])
    res = run_scenario(LiveConfig(checkpoints[name], progress=False, predict_every_s=every), scenario, model, norm, ck)
    assert res.metrics.count["1s"] > (50 if every == 0.2 else 10)
    assert res.metrics.count["0s"] > 0  # every horizon (0s: the first 0.2 s step) is scored, whatever the prediction interval
    table, _ = record(scenario, progress=False)
    frames = np.arange(0, int(table["frame"].max()) + 1, int(round(every * 10)))
    off = offline_metrics(table, frames, model, norm, scenario.site, WindowConfig(stride_s=0.2))
    assert res.metrics.count == off.count
    assert res.metrics.windows == off.windows > 0  # each ego window counted once, live as offline
    if name == "const_vel":  # constant velocity's figures beside the model's: the same egos and frames
        assert res.cv_metrics.to_dict() == res.metrics.to_dict()
    for h, v in off.rmse.items():
        assert res.metrics.rmse[h] == pytest.approx(v, rel=1e-4, abs=1e-5), h
    assert res.metrics.ade == pytest.approx(off.ade, rel=1e-4)
    assert res.rtf > 0 and len(res.step_latency_ms) > 10


@pytest.mark.slow
def test_closed_loop_and_overlay(tmp_path, scenario, checkpoints):
    model, norm, ck = load_checkpoint(checkpoints["const_vel"])
    res = run_scenario(LiveConfig(checkpoints["const_vel"], drive=3, progress=False), scenario, model, norm, ck)
    assert len(res.driven) == 3
    from gen.sumo_run import IdState, fcd_to_table, run_libsumo
    import pandas as pd

    fcd_file = tmp_path / "fcd.parquet"
    run_libsumo(scenario, fcd_file, progress=False)
    state = IdState()
    base = fcd_to_table(pd.read_parquet(fcd_file), scenario, set(), state)
    rep = closed_loop_report(res, base, state.ids, scenario.site)
    assert rep["vehicles"] == 3 and rep["model"]["speed_mps"] and rep["sumo"]["speed_mps"]
    assert rep["max_drift_m"]["max"] is not None
    out = tmp_path / "out"
    write_outputs(res, out, {"title": "tiny", "closed_loop": rep})
    summary = json.loads((out / "live.json").read_text())
    assert summary["closed_loop"]["vehicles"] == 3
    assert (out / "overlay.gif").stat().st_size > 10_000
    assert summary["constant_velocity"]["windows"] == summary["metrics"]["windows"] > 0
    html = (out / "overlay.html").read_text()
    assert "__DATA__" not in html and "__BIN__" not in html
    _check_in_browser(out / "overlay.html", tmp_path)


def _synthetic_overlay(frames: int = 40, vehicles: int = 30, future: int = 25) -> dict:
    """An overlay of ``frames`` frames of ``vehicles`` vehicles driving at 10-30 m/s, each with a
    predicted path, rounded as :func:`study.live_output.overlay_frame` rounds them."""
    rng = np.random.default_rng(0)
    speed = rng.uniform(10, 30, vehicles)
    out = {"frames": [], "lane_width_m": 3.7, "section_length_m": 500.0, "lanes": 5, "dt_s": 0.2}
    for f in range(frames):
        t = 0.2 * f
        veh = [[int(100 + v), round(1.85 + 3.7 * (v % 5), 2), round(float(speed[v] * t + 10 * v) % 500, 2), 4.5, 1.8,
                int(v == 3)] for v in range(vehicles) if (v + f) % 7]
        paths = {str(v[0]): [[round(v[1] + 0.01 * k, 2), round(v[2] + 0.2 * (k + 1) * speed[v[0] - 100], 2)]
                             for k in range(future)] for v in veh[::2]}
        figs = {"rmse": {f"{h}s": (None if f < 3 else round(0.1 * h + 0.01 * f, 3)) for h in range(6)},
                "ade": None if f < 3 else 0.5}
        out["frames"].append({"frame": 2 * f, "t": round(t, 1), "vehicles": veh, "paths": paths, **figs,
                              **{"cv_" + k: v for k, v in figs.items()}})
    return out


def test_overlay_page_is_compact_and_lossless(tmp_path):
    """The page's binary part decodes back to the overlay's vehicles and paths exactly (to their
    cm), and the page plays in a headless browser."""
    import base64
    import gzip

    from study.overlay import write_html

    ov = _synthetic_overlay()
    summary = {"title": "synthetic", "metrics": {"ade": 0.5}, "constant_velocity": {"ade": 0.7}, "real_time_factor": 3.0}
    page = tmp_path / "overlay.html"
    write_html(ov, summary, page)
    html = page.read_text()
    head = json.loads(html.split('<script id="data" type="application/json">')[1].split("</script>")[0])["overlay"]
    blob = html.split('<script id="bin" type="application/octet-stream">')[1].split("</script>")[0]
    ints = np.frombuffer(gzip.decompress(base64.b64decode(blob)), "<i4")
    arr = {k: ints[a : a + n] for k, (a, n) in head["arrays"].items()}
    ids, F = arr["vehicle_ids"], head["path_points"]
    a = q = 0
    for f, frame in enumerate(ov["frames"]):
        n = arr["vehicles_per_frame"][f]
        v = arr["vehicle"][a : a + n]
        got = np.c_[ids[v], arr["x_cm"][a : a + n] / 100, arr["y_cm"][a : a + n] / 100, arr["length_dm"][v] / 10,
                    arr["width_dm"][v] / 10, arr["driven"][a : a + n]]
        np.testing.assert_allclose(got, np.asarray(frame["vehicles"]), atol=1e-9)
        a += n
        for k in range(arr["paths_per_frame"][f]):
            enc = arr["path_cm"][(q + k) * F * 2 : (q + k + 1) * F * 2].reshape(F, 2)
            d = np.cumsum(np.r_[np.zeros((1, 2), np.int64), enc[1:]], axis=0)  # first differences
            pts = enc[0] + np.cumsum(d, axis=0)
            np.testing.assert_allclose(pts / 100, frame["paths"][str(ids[arr["path_vehicle"][q + k]])], atol=1e-9)
        q += arr["paths_per_frame"][f]
    assert head["cv_rmse"][5] == ov["frames"][5]["cv_rmse"]
    assert len(html) < 0.2 * len(json.dumps(ov))  # far smaller than the frames as JSON text
    _check_in_browser(page, tmp_path)


def _browser():
    for b in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(b):
            return shutil.which(b)
    return None


def _check_in_browser(page, tmp_path):
    b = _browser()
    if b is None:
        pytest.skip("no headless browser (Debian's chromium) installed: the HTML page was written but not opened")
    # the page records how often it drew and any script error into the DOM title after 2 s
    probe = tmp_path / "probe.html"
    probe.write_text(page.read_text().replace(
        "</body>",
        "<script>window.onerror=function(m){document.title='ERR '+m};"
        "setTimeout(function(){if(!document.title.startsWith('ERR'))document.title='OK '+window.__overlay.shown+' '+"
        "document.getElementById('figs').rows.length;},2000);</script></body>"))
    cmd = [b, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=4000", "--dump-dom", probe.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    title = dom.split("<title>")[1].split("</title>")[0]
    assert title.startswith("OK "), title
    shown, rows = map(int, title.split()[1:3])
    assert shown > 3  # it plays: more frames drawn than the first
    assert rows == 7  # header + six horizons of live figures


def test_checkpoint_with_other_windows_is_refused(tmp_path, scenario, checkpoints):
    dataclasses.replace(Checkpoint.load(checkpoints["const_vel"]), history=10).save(tmp_path / "other.pt")
    model, norm, ck2 = load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(ValueError, match="trained on 10 history"):
        run_scenario(LiveConfig(tmp_path / "other.pt", progress=False), scenario, model, norm, ck2)
    from study.cli import main

    assert main(["live", "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "o")]) == 2
    assert main(["live", "--checkpoint", str(tmp_path / "other.pt"), "--out", str(tmp_path / "o")]) == 2  # before any run
    assert not (tmp_path / "o").exists()


def test_empty_section(tmp_path, checkpoints):
    """No demand at all: the loop runs, predicts nothing and reports no figures."""
    sc = build_scenario(tiny_site(), tiny_settings(main_vph=0.0, onramp_vph=0.0), 1, 0.2, tmp_path)
    model, norm, ck = load_checkpoint(checkpoints["const_vel"])
    res = run_scenario(LiveConfig(checkpoints["const_vel"], progress=False), sc, model, norm, ck)
    assert res.metrics.count["1s"] == 0 and not np.isfinite(res.metrics.ade)


def test_gui_draws_predicted_paths(scenario, checkpoints, monkeypatch):
    """``--gui``: the same run in sumo-gui through TraCI (on a virtual X display), with the
    predicted paths drawn as polygons, scores the same as the headless libsumo run."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("no Xvfb to show sumo-gui on (Debian: apt install xvfb; .ci/run installs it)")
    model, norm, ck = load_checkpoint(checkpoints["const_vel"])
    headless = run_scenario(LiveConfig(checkpoints["const_vel"], progress=False), scenario, model, norm, ck)
    proc = subprocess.Popen([xvfb, "-displayfd", "1", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        display = proc.stdout.readline().strip()
        assert display, "Xvfb did not report a display"
        monkeypatch.setenv("DISPLAY", f":{display}")
        gui = run_scenario(LiveConfig(checkpoints["const_vel"], progress=False, gui=True), scenario, model, norm, ck)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert gui.gui_paths_drawn > 5
    assert gui.metrics == headless.metrics


def test_section_circle_holds_the_section_lanes(scenario):
    """The one context subscription must see every row the offline recorder keeps."""
    from gen.sumo_run import write_selection
    from study.live import section_circle
    from sumo_scenarios.build import lane_shapes

    edges = write_selection(scenario)
    cx, cy, r = section_circle(scenario, edges)
    site = scenario.site
    x_lo, x_hi = site.origin_x_m, site.origin_x_m + site.section_length_m
    seen = 0
    for lane_id, xy in lane_shapes(scenario.net_file).items():
        if lane_id.rsplit("_", 1)[0] not in edges:
            continue
        for f in np.linspace(0, 1, 50):  # points along every piece of the lane inside the section
            for (x0, y0), (x1, y1) in zip(xy[:-1], xy[1:]):
                x, y = x0 + f * (x1 - x0), y0 + f * (y1 - y0)
                if x_lo <= x <= x_hi:
                    seen += 1
                    assert np.hypot(x - cx, y - cy) < r
    assert seen > 100 and r < site.section_length_m / 2 + 30


def test_path_drawer_updates_and_removes_polygons():
    """The ``--gui`` drawing without sumo-gui: paths are added once, then reshaped, then removed
    when their vehicle is no longer predicted (a stand-in records the TraCI calls)."""
    from types import SimpleNamespace

    from study.live_gui import PathDrawer

    calls = []
    polygon = SimpleNamespace(add=lambda pid, shape, *a, **k: calls.append(("add", pid, shape[0])),
                              setShape=lambda pid, shape: calls.append(("set", pid, shape[0])),
                              remove=lambda pid: calls.append(("remove", pid)))
    d = PathDrawer(SimpleNamespace(polygon=polygon), tiny_site())
    origin = tiny_site().origin_x_m
    d.draw({1: np.array([[1.0, 10.0]]), 2: np.array([[2.0, 20.0]])})
    d.draw({2: np.array([[3.0, 30.0]])})
    assert calls == [("add", "pred_1", (10.0 + origin, -1.0)), ("add", "pred_2", (20.0 + origin, -2.0)),
                     ("set", "pred_2", (30.0 + origin, -3.0)), ("remove", "pred_1")]
    assert d.drawn == {"pred_2"} and d.most == 2
