"""Render the paper's tables from the per-cell result files alone: Markdown, CSV and JSON (mean
and spread over seeds), RMSE-against-horizon plots, and a run summary."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import numpy as np

from model import registry
from model.metrics import HORIZONS_S

ROWS = [f"{h}s" for h in HORIZONS_S] + ["average", "ade", "fde"]
ROW_TITLES = {**{f"{h}s": str(h) for h in HORIZONS_S}, "average": "Average", "ade": "ADE", "fde": "FDE"}


def _values(res: dict, part: str) -> dict[str, float]:
    r = res[part]
    return {**r["rmse"], "average": r["rmse_average"], "ade": r["ade"], "fde": r["fde"]}


def collect(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*/*/seed*/result.json"))]


def tables(results: list[dict]) -> dict:
    """{(setting, part): {model: {row: (mean, std, n)}}}"""
    acc: dict = {}
    for r in results:
        for part in ("source_test", "target_test"):
            cell = acc.setdefault((r["setting"], part), {}).setdefault(r["model"], {})
            for row, v in _values(r, part).items():
                cell.setdefault(row, []).append(v)
    return {k: {m: {row: (float(np.mean(v)), float(np.std(v)), len(v)) for row, v in rows.items()} for m, rows in ms.items()}
            for k, ms in acc.items()}


def gap_closed(tabs: dict) -> dict | None:
    """(source-only - adapted) / (source-only - target-only) on the target test Average."""
    try:
        so = tabs[("source-only", "target_test")]["gcn_transformer"]["average"][0]
        to = tabs[("target-only", "target_test")]["gcn_transformer"]["average"][0]
        da = tabs[("real-source", "target_test")]["gcn_transformer_da"]["average"][0]
    except KeyError:
        return None
    share = (so - da) / (so - to) if abs(so - to) > 1e-12 else float("nan")
    return {"share": share, "source_only_m": so, "target_only_m": to, "adapted_m": da}


def render(out: Path, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = collect(out)
    tabs = tables(results)
    order = [m for m in registry.REGISTRY if any(m in t for t in tabs.values())]
    prov = summary.get("provenance", {})
    md = [f"# study {summary['study']} ({summary['preset']} preset)", "",
          f"Source: {prov.get('source')}; target: {prov.get('target')}."
          + (f" Augmentation: {prov['augment']}." if "augment" in prov else ""),
          "RMSE in metres per prediction horizon (0 = first predicted frame, 0.2 s), mean over seeds "
          "(± std); Average = mean of the six horizon RMSEs; ADE/FDE in metres. Computed by this code.", ""]
    js = {"summary": summary, "tables": {}}
    for (setting, part), ms in sorted(tabs.items()):
        name = f"{setting}_{part}"
        cols = [m for m in order if m in ms]
        md += [f"## {setting}, {part.replace('_', ' ')}", "",
               "| horizon (s) | " + " | ".join(registry.REGISTRY[m].title for m in cols) + " |",
               "|---|" + "---|" * len(cols)]
        csv = ["horizon," + ",".join(registry.REGISTRY[m].title for m in cols)]
        for row in ROWS:
            vals = [ms[m][row] for m in cols]
            best = int(np.nanargmin([v[0] for v in vals])) if row in ("average",) and vals else -1
            cells = [(f"**{v[0]:.4f}**" if i == best else f"{v[0]:.4f}") + (f" ± {v[1]:.4f}" if v[2] > 1 else "")
                     for i, v in enumerate(vals)]
            md.append(f"| {ROW_TITLES[row]} | " + " | ".join(cells) + " |")
            csv.append(ROW_TITLES[row] + "," + ",".join(f"{v[0]:.6f}" for v in vals))
        md.append("")
        (out / f"{name}.csv").write_text("\n".join(csv) + "\n")
        js["tables"][name] = {m: {row: {"mean": ms[m][row][0], "std": ms[m][row][1], "seeds": ms[m][row][2]} for row in ROWS}
                              for m in cols}
        fig, ax = plt.subplots(figsize=(6, 4))
        for m in cols:
            ax.plot(list(HORIZONS_S), [ms[m][f"{h}s"][0] for h in HORIZONS_S], marker="o", label=registry.REGISTRY[m].title)
        ax.set_xlabel("prediction horizon (s)")
        ax.set_ylabel("RMSE (m)")
        ax.set_title(f"{summary['study']}: {setting}, {part.replace('_', ' ')}", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=100)
        plt.close(fig)
    gap = gap_closed(tabs)
    if gap is not None:
        js["gap_closed"] = gap
        md += [f"Share of the target gap closed by adaptation: {100 * gap['share']:.1f} % "
               f"(target Average: {registry.REGISTRY['gcn_transformer'].title} trained on source only "
               f"{gap['source_only_m']:.4f} m, on target only {gap['target_only_m']:.4f} m; "
               f"{registry.REGISTRY['gcn_transformer_da'].title} on both {gap['adapted_m']:.4f} m; "
               f"share = (source-only - adapted) / (source-only - target-only)).", ""]
    da = [r for r in results if "domain_accuracy_test" in r]
    if da:
        md += ["Domain classifier accuracy on held-out source and target scenes: "
               + ", ".join(f"{r['setting']} seed {r['seed']}: {r['domain_accuracy_test']:.3f}" for r in da), ""]
    import torch

    summary = {**summary, "hardware": {"machine": platform.machine(), "cpus": os.cpu_count(),
                                       "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None},
               "cells": len(results)}
    md += [f"Run: {summary['cells']} cells, {summary.get('wall_s', 0):.0f} s wall, {summary['hardware']['cpus']} CPUs, "
           f"CUDA: {summary['hardware']['cuda']}. Data counts: {summary.get('counts')}."]
    (out / "tables.md").write_text("\n".join(md) + "\n")
    js["summary"] = summary
    (out / "tables.json").write_text(json.dumps(js, indent=2, sort_keys=True) + "\n")
