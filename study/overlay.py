"""The prediction overlay of a live run: a self-contained HTML page that plays the run (lanes,
vehicles, each vehicle's predicted 5 s path and, once it has driven it, the path it really took,
with the streaming error figures of the model and of constant velocity beside it), and the same
view as an animated GIF. The page keeps its vehicles and paths compact (:func:`encode`): a one-minute
US-101 run's overlay is a few MB rather than the 34 MB its frames take as JSON text."""

from __future__ import annotations

import base64
import gzip
import json
from pathlib import Path

import numpy as np

_HTML = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>trajadapt live run</title>
<style>
body { font-family: sans-serif; margin: 12px; background: #fafafa; }
#wrap { display: flex; gap: 16px; align-items: flex-start; }
canvas { background: #3a3a3a; border: 1px solid #222; }
table { border-collapse: collapse; font-size: 13px; }
td, th { border: 1px solid #bbb; padding: 2px 8px; text-align: right; }
.legend span { display: inline-block; margin-right: 14px; }
</style></head><body>
<h3>trajadapt live run &mdash; <span id="title"></span></h3>
<div class="legend"><span style="color:#1e90ff">&#9632; vehicle</span><span style="color:#ff8c00">&#9632; model-driven</span>
<span style="color:#ffd700">&mdash; predicted 5 s path</span><span style="color:#7fff00">&mdash; path taken</span></div>
<div><button id="play">pause</button> <input id="slider" type="range" min="0" value="0" style="width:600px">
 <span id="clock"></span></div>
<div id="wrap"><canvas id="view" width="1000" height="260"></canvas>
<div><b>Streaming RMSE (ego vehicles, metres)</b><table id="figs"><tr><th>horizon</th><th>model</th><th>constant velocity</th></tr></table>
<p id="ade"></p><p id="summary"></p></div></div>
<script id="data" type="application/json">__DATA__</script>
<script id="bin" type="application/octet-stream">__BIN__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const cv = document.getElementById("view"), ctx = cv.getContext("2d");
const slider = document.getElementById("slider"), btn = document.getElementById("play");
const W = cv.width, H = cv.height, L = D.overlay.section_length_m, lanes = D.overlay.lanes, lw = D.overlay.lane_width_m;
const sx = W / L, sy = (H - 20) / (lanes * lw);
document.getElementById("title").textContent = D.summary.title || "";
window.__overlay = { frames: D.overlay.t.length, shown: 0, errors: 0 };
let frames = [], byVehicle = {}, i = 0, playing = true;
// the vehicles and paths: one gzip-compressed little-endian Int32 buffer (base64), arrays at the
// offsets of D.overlay.arrays; positions in cm, lengths in dm, a path as its first point and then
// the second differences of its points (what changes from one 0.2 s step to the next)
async function decode() {
  const b64 = document.getElementById("bin").textContent.trim();
  const raw = Uint8Array.from(atob(b64), c => c.charCodeAt(0));
  const buf = await new Response(new Blob([raw]).stream().pipeThrough(new DecompressionStream("gzip"))).arrayBuffer();
  const I = new Int32Array(buf), A = k => I.subarray(D.overlay.arrays[k][0], D.overlay.arrays[k][0] + D.overlay.arrays[k][1]);
  const ids = A("vehicle_ids"), len = A("length_dm"), wid = A("width_dm"), nv = A("vehicles_per_frame");
  const vi = A("vehicle"), vx = A("x_cm"), vy = A("y_cm"), dr = A("driven");
  const np_ = A("paths_per_frame"), pv = A("path_vehicle"), pp = A("path_cm"), F = D.overlay.path_points;
  let a = 0, q = 0;
  for (let f = 0; f < nv.length; f++) {
    const vehicles = [], paths = {};
    for (let k = 0; k < nv[f]; k++, a++) { const v = vi[a]; vehicles.push([ids[v], vx[a] / 100, vy[a] / 100, len[v] / 10, wid[v] / 10, dr[a]]); }
    for (let k = 0; k < np_[f]; k++, q++) {
      const o = q * F * 2, pts = []; let x = 0, y = 0, dx = 0, dy = 0;
      for (let j = 0; j < F; j++) {
        if (j === 0) { x = pp[o]; y = pp[o + 1]; } else { dx += pp[o + 2 * j]; dy += pp[o + 2 * j + 1]; x += dx; y += dy; }
        pts.push([x / 100, y / 100]);
      }
      paths[ids[pv[q]]] = pts;
    }
    frames.push({ t: D.overlay.t[f], vehicles: vehicles, paths: paths, rmse: D.overlay.rmse[f], ade: D.overlay.ade[f],
                  cv_rmse: D.overlay.cv_rmse[f], cv_ade: D.overlay.cv_ade[f] });
  }
  frames.forEach((f, i) => f.vehicles.forEach(v => { (byVehicle[v[0]] = byVehicle[v[0]] || []).push([i, v[1], v[2]]); }));
}
function X(y) { return y * sx; } function Y(x) { return 10 + x * sy; }
function fmt(r) { return r === null || r === undefined ? "&ndash;" : r.toFixed(2); }
function draw() {
  const f = frames[i]; if (!f) return;
  ctx.fillStyle = "#3a3a3a"; ctx.fillRect(0, 0, W, H);
  ctx.strokeStyle = "#ddd"; ctx.setLineDash([8, 8]);
  for (let k = 0; k <= lanes; k++) { ctx.beginPath(); ctx.moveTo(0, Y(k * lw)); ctx.lineTo(W, Y(k * lw)); ctx.stroke(); }
  ctx.setLineDash([]);
  for (const v of f.vehicles) {
    const taken = (byVehicle[v[0]] || []).filter(p => p[0] >= i && p[0] <= i + 25);
    if (taken.length > 1) { ctx.strokeStyle = "#7fff00"; ctx.beginPath(); taken.forEach((p, k) => k ? ctx.lineTo(X(p[2]), Y(p[1])) : ctx.moveTo(X(p[2]), Y(p[1]))); ctx.stroke(); }
    const path = f.paths[v[0]];
    if (path) { ctx.strokeStyle = "#ffd700"; ctx.beginPath(); ctx.moveTo(X(v[2]), Y(v[1])); path.forEach(p => ctx.lineTo(X(p[1]), Y(p[0]))); ctx.stroke(); }
    ctx.fillStyle = v[5] ? "#ff8c00" : "#1e90ff";
    ctx.fillRect(X(v[2] - v[3]), Y(v[1] - v[4] / 2), Math.max(2, v[3] * sx), Math.max(2, v[4] * sy));
  }
  document.getElementById("clock").textContent = "t = " + f.t.toFixed(1) + " s, " + f.vehicles.length + " vehicles";
  const t = document.getElementById("figs");
  t.innerHTML = "<tr><th>horizon</th><th>model</th><th>constant velocity</th></tr>" + Object.entries(f.rmse).map(([h, r]) =>
    "<tr><td>" + h + "</td><td>" + fmt(r) + "</td><td>" + fmt(f.cv_rmse[h]) + "</td></tr>").join("");
  document.getElementById("ade").innerHTML = "ADE so far: model " + fmt(f.ade) + " m, constant velocity " + fmt(f.cv_ade) + " m";
  slider.value = i; window.__overlay.shown++;
}
const cvs = D.summary.constant_velocity || {};
document.getElementById("summary").textContent = "whole run: ADE " + (D.summary.metrics.ade || 0).toFixed(2) + " m (constant velocity "
  + (cvs.ade || 0).toFixed(2) + " m), real-time factor " + D.summary.real_time_factor.toFixed(1);
btn.onclick = () => { playing = !playing; btn.textContent = playing ? "pause" : "play"; };
slider.oninput = () => { i = +slider.value; draw(); };
function tick() { if (playing && frames.length) { i = (i + 1) % frames.length; draw(); } }
decode().then(() => { slider.max = Math.max(0, frames.length - 1); draw(); setInterval(tick, 1000 * D.overlay.dt_s); })
  .catch(e => { window.__overlay.errors++; document.title = "ERR " + e; });
</script></body></html>
"""


PATH_ARRAYS = ("vehicle_ids", "length_dm", "width_dm", "vehicles_per_frame", "vehicle", "x_cm", "y_cm", "driven",
               "paths_per_frame", "path_vehicle", "path_cm")
"""The Int32 arrays of the page's binary part, in their order there."""


def encode(overlay: dict) -> tuple[dict, bytes]:
    """The overlay as the page stores it: a small JSON header (geometry, times, live figures, the
    arrays' offsets) and the vehicles and paths as one gzip-compressed buffer of Int32 arrays.
    Positions are kept to the cm and lengths to the dm, as the overlay's data rounds them; a path
    is its first point followed by the second differences of its points, which stay near zero for
    the smooth 5 s paths, so the compression takes most of them to a few bits."""
    frames = overlay["frames"]
    veh = [np.asarray(f["vehicles"], np.float64).reshape(-1, 6) for f in frames]
    allv = np.concatenate(veh) if veh else np.zeros((0, 6))
    ids, first, inv = np.unique(allv[:, 0].astype(np.int64), return_index=True, return_inverse=True)
    pids = [np.array([int(k) for k in f["paths"]], np.int64) for f in frames]
    F = max((len(p) for f in frames for p in f["paths"].values()), default=0)
    pts = [np.asarray(list(f["paths"].values()), np.float64).reshape(-1, F, 2) for f in frames if f["paths"]]
    pcm = np.rint(np.concatenate(pts) * 100).astype(np.int64) if pts else np.zeros((0, F, 2), np.int64)  # (P, F, 2) cm
    enc = pcm.copy()
    if F > 1:
        enc[:, 1] = pcm[:, 1] - pcm[:, 0]
        enc[:, 2:] = np.diff(pcm, 2, axis=1)
    allp = np.concatenate(pids) if pids else np.zeros(0, np.int64)
    arrays = {"vehicle_ids": ids, "length_dm": np.rint(allv[first, 3] * 10), "width_dm": np.rint(allv[first, 4] * 10),
              "vehicles_per_frame": [len(v) for v in veh], "vehicle": inv, "x_cm": np.rint(allv[:, 1] * 100),
              "y_cm": np.rint(allv[:, 2] * 100), "driven": allv[:, 5], "paths_per_frame": [len(p) for p in pids],
              "path_vehicle": np.searchsorted(ids, allp), "path_cm": enc}
    parts, offsets, at = [], {}, 0
    for k in PATH_ARRAYS:
        a = np.asarray(arrays[k]).astype("<i4").ravel()
        offsets[k] = [at, int(a.size)]
        at += a.size
        parts.append(a)
    head = {k: v for k, v in overlay.items() if k != "frames"}
    head.update(arrays=offsets, path_points=F, t=[f["t"] for f in frames],
                **{k: [f.get(k) for f in frames] for k in ("rmse", "ade", "cv_rmse", "cv_ade")})
    return head, gzip.compress(np.concatenate(parts).tobytes() if parts else b"", 9, mtime=0)


def write_html(overlay: dict, summary: dict, path: Path) -> None:
    head, blob = encode(overlay)
    data = json.dumps({"overlay": head, "summary": summary}, default=lambda o: None, allow_nan=False,
                      separators=(",", ":")).replace("</", "<\\/")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(_HTML.replace("__DATA__", data).replace("__BIN__", base64.b64encode(blob).decode("ascii")))
    tmp.replace(path)


def write_gif(overlay: dict, path: Path, every: int = 2, max_frames: int = 150) -> None:
    """GIF of the overlay (every ``every``-th frame), drawn with matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    frames = overlay["frames"][::every][:max_frames]
    if not frames:
        return
    L, lanes, lw = overlay["section_length_m"], overlay["lanes"], overlay["lane_width_m"]
    fig, ax = plt.subplots(figsize=(10, 2.6))
    ax.set_facecolor("#3a3a3a")

    def draw(k):
        f = frames[k]
        ax.clear()
        ax.set_xlim(0, L)
        ax.set_ylim(lanes * lw, 0)
        ax.set_facecolor("#3a3a3a")
        for j in range(lanes + 1):
            ax.axhline(j * lw, color="#ddd", lw=0.6, ls="--")
        for v in f["vehicles"]:
            ax.add_patch(plt.Rectangle((v[2] - v[3], v[1] - v[4] / 2), v[3], v[4], color="#ff8c00" if v[5] else "#1e90ff"))
            p = f["paths"].get(str(v[0]))
            if p:
                p = np.asarray(p)
                ax.plot(np.r_[v[2], p[:, 1]], np.r_[v[1], p[:, 0]], color="#ffd700", lw=0.8)
        ax.set_title(f"t = {f['t']:.1f} s   RMSE 1 s: {f['rmse'].get('1s')}   5 s: {f['rmse'].get('5s')}", fontsize=8)
        ax.set_xlabel("local_y (m)", fontsize=8)

    anim = FuncAnimation(fig, draw, frames=len(frames))
    tmp = path.with_name(path.name + ".tmp.gif")
    anim.save(tmp, writer=PillowWriter(fps=max(1, int(round(1 / (overlay["dt_s"] * every))))))
    plt.close(fig)
    tmp.replace(path)
