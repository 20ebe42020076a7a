"""The prediction overlay of a live run: a self-contained HTML page that plays the run (lanes,
vehicles, each vehicle's predicted 5 s path and, once it has driven it, the path it really took,
with the streaming error figures beside it), and the same view as an animated GIF."""

from __future__ import annotations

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
<div><b>Streaming error (ego vehicles, metres)</b><table id="figs"><tr><th>horizon</th><th>RMSE</th></tr></table>
<p id="ade"></p><p id="summary"></p></div></div>
<script id="data" type="application/json">__DATA__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const frames = D.overlay.frames;
const cv = document.getElementById("view"), ctx = cv.getContext("2d");
const slider = document.getElementById("slider"), btn = document.getElementById("play");
const W = cv.width, H = cv.height, L = D.overlay.section_length_m, lanes = D.overlay.lanes, lw = D.overlay.lane_width_m;
const sx = W / L, sy = (H - 20) / (lanes * lw);
document.getElementById("title").textContent = D.summary.title || "";
slider.max = Math.max(0, frames.length - 1);
const byVehicle = {};
frames.forEach((f, i) => f.vehicles.forEach(v => { (byVehicle[v[0]] = byVehicle[v[0]] || []).push([i, v[1], v[2]]); }));
let i = 0, playing = true;
window.__overlay = { frames: frames.length, shown: 0, errors: 0 };
function X(y) { return y * sx; } function Y(x) { return 10 + x * sy; }
function draw() {
  const f = frames[i]; if (!f) return;
  ctx.fillStyle = "#3a3a3a"; ctx.fillRect(0, 0, W, H);
  ctx.strokeStyle = "#ddd"; ctx.setLineDash([8, 8]);
  for (let k = 0; k <= lanes; k++) { ctx.beginPath(); ctx.moveTo(0, Y(k * lw)); ctx.lineTo(W, Y(k * lw)); ctx.stroke(); }
  ctx.setLineDash([]);
  for (const v of f.vehicles) {
    const taken = (byVehicle[v[0]] || []).filter(p => p[0] >= i && p[0] <= i + 25);
    if (taken.length > 1) { ctx.strokeStyle = "#7fff00"; ctx.beginPath(); taken.forEach((p, k) => k ? ctx.lineTo(X(p[2]), Y(p[1])) : ctx.moveTo(X(p[2]), Y(p[1]))); ctx.stroke(); }
    const path = f.paths[String(v[0])];
    if (path) { ctx.strokeStyle = "#ffd700"; ctx.beginPath(); ctx.moveTo(X(v[2]), Y(v[1])); path.forEach(p => ctx.lineTo(X(p[1]), Y(p[0]))); ctx.stroke(); }
    ctx.fillStyle = v[5] ? "#ff8c00" : "#1e90ff";
    ctx.fillRect(X(v[2] - v[3]), Y(v[1] - v[4] / 2), Math.max(2, v[3] * sx), Math.max(2, v[4] * sy));
  }
  document.getElementById("clock").textContent = "t = " + f.t.toFixed(1) + " s, " + f.vehicles.length + " vehicles";
  const t = document.getElementById("figs");
  t.innerHTML = "<tr><th>horizon</th><th>RMSE</th></tr>" + Object.entries(f.rmse).map(([h, r]) => "<tr><td>" + h + "</td><td>" + (r === null ? "&ndash;" : r.toFixed(2)) + "</td></tr>").join("");
  document.getElementById("ade").textContent = "ADE so far: " + (f.ade === null ? "–" : f.ade.toFixed(2) + " m");
  slider.value = i; window.__overlay.shown++;
}
document.getElementById("summary").textContent = "whole run: ADE " + (D.summary.metrics.ade || 0).toFixed(2) + " m, real-time factor " + D.summary.real_time_factor.toFixed(1);
btn.onclick = () => { playing = !playing; btn.textContent = playing ? "pause" : "play"; };
slider.oninput = () => { i = +slider.value; draw(); };
function tick() { if (playing && frames.length) { i = (i + 1) % frames.length; draw(); } }
draw(); setInterval(tick, 1000 * D.overlay.dt_s);
</script></body></html>
"""


def write_html(overlay: dict, summary: dict, path: Path) -> None:
    data = json.dumps({"overlay": overlay, "summary": summary}, default=lambda o: None, allow_nan=False,
                      separators=(",", ":")).replace("</", "<\\/")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(_HTML.replace("__DATA__", data))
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
