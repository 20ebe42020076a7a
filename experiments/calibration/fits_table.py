"""The validated fit of every period of a behaviour-round results file as the table of
docs/behaviour.md: its validation seeds, section figures against the real per seed, teleports and collisions,
and the behaviour figures as the targets measure them (the real figure in brackets).

    python experiments/calibration/fits_table.py experiments/calibration/behaviour-15min.json
"""

from __future__ import annotations

import json
import sys


def pct(sim: float, real: float) -> str:
    return f"{100 * (sim / real - 1):+.0f}"


def row(period: str, v: dict) -> str:
    best = v["best"]
    runs = sorted(best["runs"], key=lambda r: r["seed"])
    section = "; ".join(" / ".join(pct(r["sim"][k], r["real"][k]) for k in ("speed_kmh", "flow_vph", "density_vpkm"))
                        for r in runs) + ("" if best["within"] else f" (not within {v['within_pct']:g} %)")
    tele = "/".join(str(r["teleports"]) for r in runs) + " (collisions " + "/".join(str(r["collisions"]) for r in runs) + ")"
    cells = [period.replace(":", " "), ", ".join(str(r["seed"]) for r in runs), section, tele]
    beh = [r.get("behaviour") for r in runs]
    if not all(beh):
        return "| " + " | ".join(cells + ["no real trajectories", "", "", "", ""]) + " |"
    real = beh[0]["real"]

    def fig(f, fmt="{:.2f}"):
        return " / ".join(fmt.format(f(b["sim"])) for b in beh) + f" ({fmt.format(f(real))})"

    cells += [fig(lambda s: s["cv_lon_rmse_m"][-1]), fig(lambda s: s["cv_lat_rmse_m"][-1]),
              " / ".join(f"{b['sim']['dv_1s_sd_mps']:.2f}, {b['sim']['dv_5s_sd_mps']:.2f}" for b in beh)
              + f" ({real['dv_1s_sd_mps']:.2f}, {real['dv_5s_sd_mps']:.2f})",
              fig(lambda s: s["lane_changes_per_vkm"]), fig(lambda s: s["lateral_dev_sd_m"])]
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str]) -> int:
    d = json.load(open(argv[0]))
    lines = []
    for period, e in sorted(d["periods"].items()):
        v = e.get("validation")
        if v is None:
            lines.append(f"| {period.replace(':', ' ')} | not validated | | | | | | | |")
            continue
        lines.append(row(period, v))
    head = ("| period | validation seeds | speed / flow / density vs real, % per seed | teleports | CV RMSE 5 s lon, m (real) | lat, m (real) | 1 s, 5 s speed-change spread, m/s (real) | "
            "lane changes per veh-km (real) | lateral deviation, m (real) |")
    rows = sorted({(e["validation"].get("scored_with") or {}).get("behaviour_rows", "all")
                   for e in d["periods"].values() if e.get("validation") and (e["validation"].get("scored_with") or {}).get("behaviour_sha256")})
    print("\n".join([head, "|---|---|---|---|---|---|---|---|---|", *lines]))
    if rows:
        print(f"\nThe real figures in brackets: each target's real rows of {' / '.join(rows)} (the validations' scoring).")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
