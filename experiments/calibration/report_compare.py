"""Two calibration-report pages (calibration.md) side by side: section figures and waves per
period, and I-80 4:00-4:15's spacing medians per speed bin, each column named by its label.

    python experiments/calibration/report_compare.py A.md B.md [LABEL_A LABEL_B]
"""
from __future__ import annotations

import re
import sys


def parse(path: str):
    """(waves, I-80 4:00 spacing medians, section %, real waves) of one report page."""
    t = open(path).read().split("\n")
    waves, spacing, section = {}, {}, {}
    for l in t:
        m = re.match(r"\| (i80|us101) (\d{4}-\d{4}) \| (-?[\d.]+) km/h, ([\d.]+) \(seeds", l)
        if m: waves[f"{m[1]} {m[2]}"] = (float(m[3]), float(m[4]))
        m = re.match(r"\| (\d+-\d+) \| \d+ / \d+ \| [-\d.]+ / [\d.]+ \| [^|]+ \| ([-\d.]+) / ([\d.]+)", l)
        if m and m[2] != "-": spacing[m[1]] = (float(m[2]), float(m[3]))
        m = re.match(r"\| (i80|us101) (\d{4}-\d{4}) \| [\d.]+ / [\d.]+ \(([-+]\d+) %\)[^|]*\| [\d.]+ / [\d.]+ \(([-+]\d+) %\)[^|]*\| [\d.]+ / [\d.]+ \(([-+]\d+) %\)", l)
        if m: section[f"{m[1]} {m[2]}"] = (m[3], m[4], m[5])
    real = {}
    for l in t:
        m = re.match(r"\| (i80|us101) (\d{4}-\d{4}) \| .* \| (-?[\d.]+) km/h, ([\d.]+) \|$", l)
        if m: real[f"{m[1]} {m[2]}"] = (float(m[3]), float(m[4]))
    return waves, spacing, section, real


def main(before: str, after: str, la: str = "A", lb: str = "B") -> None:
    b, a = parse(before), parse(after)
    print(f"| period | section speed / flow / density %, {la} | {lb} | wave speed km/h, peak correlation, {la} | {lb} | real |")
    print("|---|---|---|---|---|---|")
    for p in b[0]:
        print(f"| {p} | {' / '.join(b[2].get(p, ('?',)*3))} | {' / '.join(a[2].get(p, ('?',)*3))} | {b[0][p][0]:.1f}, {b[0][p][1]:.2f} | "
              + (f"{a[0][p][0]:.1f}, {a[0][p][1]:.2f}" if p in a[0] else "-") + f" | {b[3][p][0]:.1f}, {b[3][p][1]:.2f} |")
    print()
    print(f"| I-80 4:00-4:15, lanes 1-3, speed bin (m/s) | spacing p50 SUMO / real (m), {la} | {lb} |")
    print("|---|---|---|")
    for k in b[1]:
        fa = a[1].get(k)
        print(f"| {k} | {b[1][k][0]:.1f} / {b[1][k][1]:.1f} ({100*(b[1][k][0]/b[1][k][1]-1):+.0f} %) | " + (f"{fa[0]:.1f} / {fa[1]:.1f} ({100*(fa[0]/fa[1]-1):+.0f} %)" if fa else "-") + " |")


if __name__ == "__main__":
    main(*sys.argv[1:5])
