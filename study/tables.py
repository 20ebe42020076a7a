"""Render a study's tables from the result files of its own cells: Markdown, CSV and JSON (mean and
spread over seeds), the paired adaptation differences with bootstrap intervals, RMSE-against-
horizon plots, and the protocol every number was made under."""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict
from pathlib import Path

import numpy as np

from gen.output import write_text_atomic
from model import registry
from model.metrics import HORIZONS_S
from study.paired import ROWS as PAIRED_ROWS, WindowErrors, paired_by_seed
from study.runner import REFERENCE_MODEL, THIN_MODELS, THINNED, volume_of

ROWS = [f"{h}s" for h in HORIZONS_S] + ["average", "ade", "fde"]
ROW_TITLES = {**{f"{h}s": str(h) for h in HORIZONS_S}, "average": "Average", "ade": "ADE", "fde": "FDE"}
PARTS = ("target_test", "source_test")
SIZE_TEXT = {"paper": "the paper's", "standard": "the standard preset's (the paper's where a cell's training fits the study budget, docs/models.md)",
             "tiny": "shrunken (tiny)"}
SETTING_ORDER = ("source+target", "source+sim+target", THINNED, "source-only", "target-only")


VAL_TEXT = {"rmse_average": "RMSE Average", "ade": "ADE"}
"""How the tables name :attr:`model.train.TrainConfig.val_metric`."""


def _model_lr_text(ps: dict) -> str:
    """The models trained at their own rate (``Preset.model_lr`` of a run's preset settings)."""
    pairs = ps.get("model_lr") or []
    return "" if not pairs else " (" + ", ".join(f"{m} {lr:g}" for m, lr in pairs) + ")"


def _schedule_text(tc: dict) -> str:
    """The learning-rate schedule and clipping of a run's TrainConfig (as a dict), in words."""
    sch = "constant" if tc.get("schedule", "constant") == "constant" else "cosine schedule from the peak to 0"
    warm = tc.get("warmup_steps", 0)
    clip = tc.get("clip_grad_norm", 0.0)
    return ((f"linear warm-up over {warm} steps, then " if warm else "") + sch
            + (f", gradient norm clipped at {clip:g}" if clip else ""))


def _values(res: dict, part: str) -> dict[str, float]:
    r = res[part]
    return {**r["rmse"], "average": r["rmse_average"], "ade": r["ade"], "fde": r["fde"]}


def table_name(setting: str, labelled: float | None, part: str) -> str:
    lab = "" if labelled is None else f"_lab{labelled:g}"
    return f"{setting}{lab}_{part}"


def tables(results: list) -> dict:
    """{(setting, labelled, part): {model: {row: (mean, std, seeds)}}} from (cell, dir, result)."""
    acc: dict = {}
    for cell, _, r in results:
        for part in PARTS:
            rows = acc.setdefault((cell.setting, cell.labelled, part), {}).setdefault(cell.model, {})
            for row, v in _values(r, part).items():
                rows.setdefault(row, []).append(v)
    return {k: {m: {row: (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v)) for row, v in rows.items()}
                for m, rows in ms.items()} for k, ms in acc.items()}


def _errors(results: list, setting: str, model: str, labelled, part: str = "target_test") -> dict[int, WindowErrors]:
    """seed -> the cell's per-window errors."""
    return {c.seed: WindowErrors.load(d / f"{part}_errors.npz") for c, d, _ in results
            if c.setting == setting and c.model == model and c.labelled == labelled}


def paired_rows(results: list, labelled: list[float]) -> dict:
    """labelled share -> :class:`~study.paired.PairedDifference` of the target-test RMSE of
    GCN-Transformer (DA) minus GCN-Transformer, both trained on source + target."""
    out = {f: paired_by_seed(_errors(results, "source+target", "gcn_transformer_da", f),
                             _errors(results, "source+target", "gcn_transformer", f)) for f in labelled}
    return {f: p for f, p in out.items() if p is not None}


def gap_closed(tabs: dict, labelled: float) -> dict | None:
    """Share of the target gap closed by the adapted model on the target-test Average:
    (ref - adapted) / (ref - target-only), with ref = source-only and ref = both domains without
    adaptation."""
    try:
        to = tabs[("target-only", labelled, "target_test")][REFERENCE_MODEL]["average"][0]
        da = tabs[("source+target", labelled, "target_test")]["gcn_transformer_da"]["average"][0]
        so = tabs[("source-only", None, "target_test")][REFERENCE_MODEL]["average"][0]
        both = tabs[("source+target", labelled, "target_test")][REFERENCE_MODEL]["average"][0]
    except KeyError:
        return None

    def share(ref):  # only where there is a gap: the reference is worse than target-only
        return (ref - da) / (ref - to) if ref - to > 1e-12 else float("nan")

    return {"vs_source_only": share(so), "vs_both_no_da": share(both), "source_only_m": so,
            "both_no_da_m": both, "target_only_m": to, "adapted_m": da}


def batches_text(results: list) -> str:
    """How the data-volume cells with simulated windows made their batches."""
    sb = {r["key"]["train_config"].get("source_batch", 0) for c, _, r in results if (volume_of(c.setting) or 0) > 0}
    if sb and 0 not in sb:
        return ("Every step of a K > 0 cell trains on a batch of labelled target windows, as a K = 0 step does, plus "
                f"{'/'.join(map(str, sorted(sb)))} simulated windows: each K presents the target's windows equally "
                "often, and K sets how many distinct simulated windows come on top.")
    return ("Every step trains on one batch drawn from the target and simulated windows together, the same number of "
            "steps at every K: the target's windows are presented less often as K grows.")


def volume_lines(out: Path, summary: dict, results: list, tabs: dict, js: dict) -> list[str]:
    """The data-volume curve: target-test RMSE at 5 s and Average against the simulated windows
    added to the labelled target windows (a table and ``volume.png``), where the run has it."""
    import matplotlib.pyplot as plt

    pts = {}  # (labelled, model) -> [(k, actual multiple, mean 5 s, std, mean Average, std, seeds)]
    for (setting, lab, part), ms in tabs.items():
        k = volume_of(setting)
        if k is None or part != "target_test":
            continue
        for m, rows in ms.items():
            mult = [r["train_data"].get("sim_multiple", k) for c, _, r in results if c.setting == setting and c.model == m
                    and c.labelled == lab]
            pts.setdefault((lab, m), []).append((k, float(np.mean(mult)), *rows["5s"][:2], *rows["average"][:2], rows["average"][2]))
    if not pts:
        return []
    md = ["## Data-volume curve, target test", "",
          "Trained on the labelled target training windows plus K times as many simulated source-site windows (taken "
          "evenly from the simulated source training runs and any --augment-source runs; 'actual' where the pool holds "
          "fewer), early stopping on the target's validation windows; RMSE in metres, mean ± sample std over seeds. "
          + batches_text(results), "",
          "| labelled | model | K | actual K | RMSE 5 s | Average | seeds |", "|---|---|---|---|---|---|---|"]
    js["volume"] = {}
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for (lab, m), rows in sorted(pts.items(), key=lambda x: (x[0][0], list(registry.REGISTRY).index(x[0][1]))):
        rows.sort()
        js["volume"][f"{lab:g}/{m}"] = [{"K": k, "actual_K": a, "rmse_5s": (r5, s5), "average": (av, sa), "seeds": n}
                                        for k, a, r5, s5, av, sa, n in rows]
        for k, a, r5, s5, av, sa, n in rows:
            md.append(f"| {lab:g} | {registry.REGISTRY[m].title} | {k:g} | {a:.2f} | {r5:.4f} ± {s5:.4f} | {av:.4f} ± {sa:.4f} | {n} |")
        xs = [max(a, 0.3) for _, a, *_ in rows]  # K = 0 drawn at 0.3 on the log axis
        for ax, i in ((axes[0], 2), (axes[1], 4)):
            ax.errorbar(xs, [r[i] for r in rows], yerr=[r[i + 1] for r in rows], marker="o", capsize=3,
                        label=f"{registry.REGISTRY[m].title}, labelled {lab:g}")
    for ax, name in ((axes[0], "RMSE at 5 s (m)"), (axes[1], "Average RMSE (m)")):
        ax.set_xscale("log")
        ax.set_xlabel("simulated windows per labelled target window (0 drawn at 0.3)")
        ax.set_ylabel(name)
        ax.legend(fontsize=7)
    fig.suptitle(f"{summary['study']}: data-volume curve, target test", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "volume.png", dpi=100)
    plt.close(fig)
    return md + ["", "![data-volume curve](volume.png)", ""]


def _fmt(v: float) -> str:
    return f"{v:+.4f}"


SELECTION_TEXT = {
    "both": "on the validation windows of both domains (the target's labelled ones; source-only cells: the source's)",
    "target": "on the target's labelled validation windows alone where the cell has them (else the source's)",
}
"""Which validation windows pick a cell's epoch (:func:`study.runner.real_target`)."""


def diff_text(p, row: str) -> str:
    """A paired difference's mean and 95 % interval on ``row``, metres."""
    return f"{_fmt(p.mean[row])} m [{_fmt(p.low[row])}, {_fmt(p.high[row])}]"


def effects(results: list, labelled: list[float], setting: str, reference: str, models=None) -> dict:
    """(labelled share, model) -> :class:`~study.paired.PairedDifference` of training in
    ``setting`` instead of ``reference``, ``setting`` minus ``reference`` on the target test (same
    seeds, same test windows), per model trained in both (``models``, default all)."""
    models = models or [m for m in registry.REGISTRY if m != "const_vel"]
    out = {(f, m): paired_by_seed(_errors(results, setting, m, f), _errors(results, reference, m, f))
           for f in labelled for m in models}
    return {k: p for k, p in out.items() if p is not None}


def effect_lines(results: list, setting: str, found: dict) -> list[str]:
    """The lines of :func:`effects`' ``found`` differences of ``setting`` (with the thinned
    source's density where ``setting`` is the thinned one)."""
    out = []
    for (f, m), p in found.items():
        info = next((r.get("train_data", {}) for c, _, r in results if c.setting == setting and c.labelled == f), None)
        dens = (f"; the source kept {100 * info['thin_keep']:.1f} % of its vehicles as neighbours: "
                f"{info['source_agents_per_scene']:.2f} vehicles per training scene against the target's "
                f"{info['target_agents_per_scene']:.2f}" if setting == THINNED and info and "thin_keep" in info else "")
        out.append(f"- {registry.REGISTRY[m].title}, labelled {f:g}: 5 s {diff_text(p, '5s')}, Average "
                   f"{diff_text(p, 'average')} ({p.seeds} seeds; per seed "
                   + ", ".join(_fmt(v) for v in p.per_seed_average) + f"), on the Average {p.verdict()}{dens}.")
    return out


def effect_name(setting: str, reference: str) -> str:
    """The key of a setting comparison in ``tables.json``'s ``effects``."""
    return f"{setting} minus {reference}"


EFFECTS = ((THINNED, "source+target", THIN_MODELS,
            "The thinned source: thinned-source+target minus source+target, target test"),
           ("source+sim+target", "source+target", None,
            "The simulated source-site runs: source+sim+target minus source+target, target test"),
           ("source+target", "target-only", None,
            "The source domain: source+target minus target-only, target test"))
"""The paired setting comparisons a run's tables hold where it trained both settings: (setting,
reference, models (None: every model trained in both), heading)."""


def protocol_lines(summary: dict) -> list[str]:
    sp, lk, ps, tc = summary["splits"], summary["leaks"], summary["preset_settings"], summary["train_config"]
    out = ["## Protocol", ""]
    for role in ("source", "target"):
        s = sp[role]
        out.append(f"- **{role.capitalize()}**: {s['label']}, {s['provenance']}. Split: {s['rule']}. "
                   f"Windows (vehicles): training {s['train']['windows']} ({s['train']['vehicles']}), validation "
                   f"{s['val']['windows']} ({s['val']['vehicles']}), test {s['test']['windows']} ({s['test']['vehicles']}); "
                   f"vehicles per test scene, ego included: {s['test']['agents_per_scene']:.2f}.")
    if sp["augment"]["windows"]:
        out.append(f"- **Augmentation**: {sp['augment']['label']}: {sp['augment']['windows']} windows.")
    out.append("- **Leak share** (test windows one of whose predicted (vehicle, frame) positions appears in any "
               "training or validation scene, as ego or neighbour; vehicles keyed by run): "
               + "; ".join(f"{k.replace('_', ' ')} {100 * v['windows']:.1f} % of {v['test_windows']}" for k, v in lk.items())
               + ". **Duplicated windows** (whose whole 5 s future repeats seen positions at the same frames within 1 cm, "
               "whatever the ids or runs): "
               + "; ".join(f"{k.replace('_', ' ')} {100 * v.get('duplicated_windows', 0.0):.1f} %" for k, v in lk.items()) + ".")
    out.append("- **Scored**: every vehicle with a complete 8 s window (3 s history, 5 s future at 5 Hz) at a current "
               f"frame on a {ps['stride_s']:g} s grid is the ego of its own scene; each such window is trained on and "
               "scored once, on the ego; neighbours within 30 m in the same and adjacent lanes are context.")
    out.append("- **Units**: RMSE in metres per horizon (0 = the first predicted frame, 0.2 s ahead; 1-5 s), "
               "Average = mean of the six horizon RMSEs, ADE and FDE in metres; the training loss is the egos' squared "
               "error in m^2 (both axes in metres).")
    out.append(f"- **Training**: every model {'with teacher forcing' if tc['teacher_forcing'] else 'free-running (its own predictions fed back, as scored)'}; "
               f"Adam {tc['lr']:g}{_model_lr_text(ps)} ({_schedule_text(tc)}), batch {tc['batch_size']}, up to {tc['epochs']} epochs of "
               f"{tc['steps_per_epoch']} steps in every setting, the best epoch by the validation "
               f"{VAL_TEXT[tc.get('val_metric', 'ade')]} (patience {tc['patience']}) {SELECTION_TEXT[summary.get('selection', 'both')]}; "
               "regression loss = MSE in m^2 / constant velocity's MSE on "
               "the same training windows, plus the BCE of the domain classifier for the adapted model"
               + (" (class-balanced: each domain's windows weigh half in all)" if tc.get("domain_balance") else "") + ", whose reversal weight "
               f"ramps over the first {min(tc['epochs'], tc['grl_ramp_epochs']) * tc['steps_per_epoch']} steps. Target labels: a share of the "
               "target vehicles is labelled (per vehicle); the futures of the others are masked in every scene."
               + f" Model sizes: {SIZE_TEXT.get(ps['sizes'], ps['sizes'])} (`model.registry.SIZES`)."
               + f" Forward pass in training: {tc['precision']} (losses and metrics in fp32).")
    if "real" in sp["target"]["provenance"] and "simulated" in sp["source"]["provenance"]:
        out.append("- The simulated source is calibrated to the real period's macroscopic fields (speed, flow, density over "
                   "the whole recorded quarter-hour, test block included): aggregate statistics, no trajectory.")
    out.append(f"- **Seeds**: {len(summary['seeds'])} training seeds ({', '.join(map(str, summary['seeds']))}: initialisation, "
               "shuffles and the draw of labelled target vehicles); the scenes are the same for every seed. Tables give the "
               "mean ± sample std (ddof 1) over seeds.")
    out.append("- Absolute values are **not comparable with the paper's Tables I-IV**: their \"0 s\" RMSE of 2-7 m cannot "
               "be a 0.2 s-ahead error (constant velocity gives 0.02-0.08 m there), and their data, splits and scoring differ.")
    return out + [""]


def render(out: Path, summary: dict, results: list) -> dict:
    """Write tables.md, tables.json and a CSV and PNG per table into ``out`` from ``results``
    ((cell, directory, result) of the run's own cells); returns what tables.json holds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tabs = tables(results)
    order = [m for m in registry.REGISTRY if any(m in t for t in tabs.values())]
    md = [f"# study {summary['study']} ({summary['preset']} preset)", ""] + protocol_lines(summary)
    for part in PARTS:
        r0 = next((r[part] for _, _, r in results), None)
        if r0 is not None:
            md.append(f"{part.replace('_', ' ').capitalize()}: {r0['vehicles']} vehicles, {r0['windows']} windows; "
                      "scored positions per horizon: " + ", ".join(f"{h} {n}" for h, n in r0["count"].items()) + ".")
    md.append("")
    js = {"summary": summary, "tables": {}}
    def order_key(k):
        v = volume_of(k[0])
        return (len(SETTING_ORDER) if v is not None else SETTING_ORDER.index(k[0]), v or 0.0,
                -1 if k[1] is None else k[1], PARTS.index(k[2]))

    keys = sorted(tabs, key=order_key)
    for setting, lab, part in keys:
        ms = tabs[(setting, lab, part)]
        name = table_name(setting, lab, part)
        cols = [m for m in order if m in ms]
        dom = summary["splits"]["source" if part == "source_test" else "target"]
        title = (f"{setting}" + ("" if lab is None else f", labelled target share {lab:g}") + f", {part.replace('_', ' ')}"
                 f" ({dom['label']}, {dom['provenance']})")
        md += [f"## {title}", "", "| horizon (s) | " + " | ".join(registry.REGISTRY[m].title for m in cols) + " |",
               "|---|" + "---|" * len(cols)]
        csv = ["horizon," + ",".join(registry.REGISTRY[m].title for m in cols)]
        for row in ROWS:
            vals = [ms[m][row] for m in cols]
            best = int(np.nanargmin([v[0] for v in vals])) if row == "average" and vals else -1
            cells_ = [(f"**{v[0]:.4f}**" if i == best else f"{v[0]:.4f}") + (f" ± {v[1]:.4f}" if v[2] > 1 else "")
                      for i, v in enumerate(vals)]
            md.append(f"| {ROW_TITLES[row]} | " + " | ".join(cells_) + " |")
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
        ax.set_title(f"{summary['study']}: {title}", fontsize=8)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=100)
        plt.close(fig)

    md += volume_lines(out, summary, results, tabs, js)
    paired = paired_rows(results, summary["labelled"])
    if paired:
        labs = sorted(paired)
        first = paired[labs[0]]
        md += ["## The adaptation effect: GCN-Transformer (DA) minus GCN-Transformer, target test", "",
               "Both trained on source + target with the same data, labelled vehicles and seeds; RMSE difference in "
               "metres (negative: adaptation helps), mean over seeds with a 95 % interval of two parts: a bootstrap over "
               f"test vehicles ({first.n_boot} replicates; {first.vehicles} test vehicles, {first.windows} windows) and "
               f"Student's t over the {first.seeds} seeds' differences (docs/studies.md).", "",
               "| horizon (s) | " + " | ".join(f"labelled {f:g}" for f in labs) + " |", "|---|" + "---|" * len(labs)]
        for row in PAIRED_ROWS:
            md.append(f"| {ROW_TITLES[row]} | " + " | ".join(
                f"{_fmt(paired[f].mean[row])} [{_fmt(paired[f].low[row])}, {_fmt(paired[f].high[row])}]" for f in labs) + " |")
        md.append("| Average, per seed | " + " | ".join(", ".join(_fmt(v) for v in paired[f].per_seed_average) for f in labs) + " |")
        md += ["", "On the Average: " + "; ".join(f"labelled {f:g}: adaptation's error {paired[f].verdict()}" for f in labs) + ".", ""]
        js["paired_adaptation"] = {f"{f:g}": asdict(p) for f, p in paired.items()}
    js["effects"] = {}
    for setting, reference, models, heading in EFFECTS:
        found = effects(results, summary["labelled"], setting, reference, models)
        if found:
            js["effects"][effect_name(setting, reference)] = {f"{f:g}/{m}": asdict(p) for (f, m), p in found.items()}
            lines = effect_lines(results, setting, found)
            md += [f"## {heading}", "", "Paired by seed on the same test windows; RMSE difference in metres "
                   "(negative: the first setting is better), 95 % interval as in the adaptation table.", ""] + lines + [""]
    gaps = {f: g for f in summary["labelled"] if (g := gap_closed(tabs, f)) is not None}
    if gaps:
        js["gap_closed"] = {f"{f:g}": g for f, g in gaps.items()}
        for f, g in gaps.items():
            def pct(v):
                return f"{100 * v:.1f} %" if np.isfinite(v) else "none (no gap: the reference is not worse than target-only)"

            md.append(f"Share of the target gap closed by the adapted model, labelled share {f:g} (target-test Average): "
                      f"{pct(g['vs_source_only'])} against source-only (the target labels and the adaptation together), "
                      f"{pct(g['vs_both_no_da'])} against both domains without adaptation (the adaptation alone) "
                      f"(GCN-Transformer on source only {g['source_only_m']:.4f} m, on both "
                      f"{g['both_no_da_m']:.4f} m, on the labelled target only {g['target_only_m']:.4f} m; adapted "
                      f"{g['adapted_m']:.4f} m; share = (reference - adapted) / (reference - target-only); a gap "
                      f"smaller than the seeds' spread makes the share noise).")
        md.append("")
    da = [(c, r) for c, _, r in results if "domain_accuracy_test" in r]
    if da:
        md += ["Domain classifier balanced accuracy (mean of the two domains' recalls; 0.5 = cannot tell them apart) on "
               "the test egos of both domains: "
               + ", ".join(f"{c.setting} labelled {c.labelled:g} seed {c.seed}: {r['domain_accuracy_test']:.3f}" for c, r in da)
               + ". In training, last epoch (binary cross-entropy; ln 2 = 0.693 is a classifier at chance): "
               + ", ".join(f"{c.setting} labelled {c.labelled:g} seed {c.seed}: {r['log'][-1]['train_bce']:.3f}, balanced accuracy "
                           f"{r['log'][-1]['domain_balanced_acc']:.3f}" for c, r in da if r.get("log") and "train_bce" in r["log"][-1])
               + ". A classifier at chance in training as well as in test says the encoder's latent carries no domain "
                 "signal it could find, not that adaptation aligned two separable domains.", ""]
    import torch

    # the machine that ran the study (a re-render elsewhere keeps it)
    hardware = summary.get("hardware") or {"machine": platform.machine(), "cpus": os.cpu_count(),
                                           "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    summary = {**summary, "hardware": hardware, "cells": len(results)}
    train_s = sum(r.get("train_wall_s", 0.0) for _, _, r in results)
    timed = [r["eval_wall_s"] for _, _, r in results if "eval_wall_s" in r]
    summary["cells_train_wall_s"] = train_s
    summary["cells_eval_wall_s"] = float(sum(timed))
    ev = (f", {sum(timed):.0f} s of test evaluation summed over {len(timed)} of them" if timed else "")
    md += [f"Run: {summary['cells']} cells, {train_s:.0f} s of training summed over the cells (over every "
           f"invocation that trained them){ev}, this invocation {summary.get('wall_s', 0):.0f} s wall; "
           f"{summary['hardware']['cpus']} CPUs, CUDA: {summary['hardware']['cuda']}."]
    write_text_atomic(out / "tables.md", "\n".join(md) + "\n")
    js["summary"] = summary
    js["cells"] = [str(Path(d).relative_to(out)) if Path(d).is_relative_to(out) else str(d) for _, d, _ in results]
    write_text_atomic(out / "tables.json", json.dumps(js, indent=2, sort_keys=True) + "\n")
    return js
