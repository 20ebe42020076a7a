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
from study.curves import plot_curves
from study.paired import BLOCK_S, ROWS as PAIRED_ROWS, ErrorSums, WindowErrors, paired_by_seed
from study.catalogue import NOISY, THIN_MODELS, THINNED, volume_of
from study.cells import CellResult

ROWS = [f"{h}s" for h in HORIZONS_S] + ["average", "ade", "fde"]
ROW_TITLES = {**{f"{h}s": str(h) for h in HORIZONS_S}, "average": "Average", "ade": "ADE", "fde": "FDE"}
PARTS = ("target_test", "source_test")
SIZE_TEXT = {"paper": "the paper's", "standard": "the standard preset's (the paper's where a cell's training fits the study budget, docs/models.md)",
             "tiny": "shrunken (tiny)"}
SETTING_ORDER = ("source+target", "source+sim+target", THINNED, NOISY, "source-only", "target-only")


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


def _values(r: dict) -> dict[str, float]:
    """A test set's metrics as the tables' rows."""
    return {**r["rmse"], "average": r["rmse_average"], "ade": r["ade"], "fde": r["fde"]}


def table_name(setting: str, labelled: float | None, part: str) -> str:
    lab = "" if labelled is None else f"_lab{labelled:g}"
    return f"{setting}{lab}_{part}"


def tables(results: list[CellResult]) -> dict:
    """{(setting, labelled, part): {model: {row: (mean, std, seeds)}}} from the cells' results."""
    acc: dict = {}
    for r in results:
        cell = r.cell
        for part in PARTS:
            rows = acc.setdefault((cell.setting, cell.labelled, part), {}).setdefault(cell.model, {})
            for row, v in _values(r.part(part)).items():
                rows.setdefault(row, []).append(v)
    return {k: {m: {row: (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v)) for row, v in rows.items()}
                for m, rows in ms.items()} for k, ms in acc.items()}


def _errors(results: list[CellResult], setting: str, model: str, labelled, part: str = "target_test") -> dict[int, ErrorSums]:
    """seed -> the cell's test errors as :class:`~study.paired.ErrorSums` (the results store's
    form, read from it or made from the per-window errors: the same numbers either way)."""
    return {r.cell.seed: cell_sums(Path(r.dir), part) for r in results
            if r.cell.setting == setting and r.cell.model == model and r.cell.labelled == labelled}


def cell_sums(d: Path, part: str) -> ErrorSums:
    """A cell's ``part`` errors as :class:`~study.paired.ErrorSums`: its ``<part>_sums.npz``, else
    made from its ``<part>_errors.npz``."""
    f = d / f"{part}_sums.npz"
    return ErrorSums.load(f) if f.is_file() else ErrorSums.of(WindowErrors.load(d / f"{part}_errors.npz"))


def paired_rows(results: list[CellResult], labelled: list[float]) -> dict:
    """labelled share -> :class:`~study.paired.PairedDifference` of the target-test RMSE of
    GCN-Transformer (DA) minus GCN-Transformer, both trained on source + target."""
    out = {f: paired_by_seed(_errors(results, "source+target", "gcn_transformer_da", f),
                             _errors(results, "source+target", "gcn_transformer", f)) for f in labelled}
    return {f: p for f, p in out.items() if p is not None}


def _curve_rows(r: CellResult) -> list[dict]:
    """A result's log as :func:`study.curves.read_curve` rows (the step of each evaluation)."""
    return [{**e, "step": e.get("step", e.get("epoch", 0) * e.get("steps", 0))} for e in r.log]


def _mean_sd(v: list[float]) -> str:
    v = [x for x in v if x == x]
    if not v:
        return "-"
    return f"{np.mean(v):.3f}" + (f" ± {np.std(v, ddof=1):.3f}" if len(v) > 1 else "")


def domain_lines(results: list[CellResult], js: dict) -> list[str]:
    """The domain signal per (setting, labelled share, model): the probe's AUC and balanced
    accuracy on the test egos (:mod:`study.probe`, every model with a latent) and, for the adapted
    model, its own classifier on the test egos and in training (last epoch), its training BCE beside
    the prior's entropy (the floor without domain signal)."""
    groups: dict = {}
    for r in results:
        c = r.cell
        if r.domain_probe is not None or r.domain_accuracy_test is not None:
            groups.setdefault((c.setting, c.labelled, c.model), []).append(r)
    if not groups:
        return []
    order = list(registry.REGISTRY)
    keys = sorted(groups, key=lambda k: (SETTING_ORDER.index(k[0]) if k[0] in SETTING_ORDER else len(SETTING_ORDER),
                                         -1 if k[1] is None else k[1], order.index(k[2])))
    md = ["## Domain signal in the latent, test egos of both domains", "",
          "Probe: a fresh logistic classifier on the frozen ego latent of the trained model, fitted on the validation "
          "windows of both domains, scored on the test windows (AUC 0.5: the latent tells the domains apart no better "
          "than chance; 1: it separates them). For the adapted model also its own classifier (balanced accuracy and AUC "
          "on the test egos; balanced accuracy in training, last epoch) and its last epoch's training BCE beside the "
          "prior's entropy, the BCE of a classifier that knows only the domains' shares (ln 2 = 0.693 only where the "
          "loss is class-balanced or the shares are equal). A classifier at chance while the probe separates the "
          "domains means the adversarial game oscillates, not that the latent is domain-invariant. Mean ± sample std "
          "over seeds.", "",
          "| setting | labelled | model | probe AUC | probe bal. acc. | classifier bal. acc. | classifier AUC | "
          "training bal. acc. | training BCE | prior entropy | seeds |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    js["domain"] = {}
    for k in keys:
        rs = groups[k]
        probe = [r.domain_probe for r in rs if r.domain_probe is not None]
        last = [r.log[-1] for r in rs if r.log and "train_bce" in r.log[-1]]
        row = {"probe_auc": [p["auc"] for p in probe], "probe_balanced_accuracy": [p["balanced_accuracy"] for p in probe],
               "classifier_balanced_accuracy": [r.domain_accuracy_test for r in rs if r.domain_accuracy_test is not None],
               "classifier_auc": [r.domain_auc_test for r in rs if r.domain_auc_test is not None],
               "train_balanced_accuracy": [e["domain_balanced_acc"] for e in last],
               "train_bce": [e["train_bce"] for e in last], "prior_entropy": [e["prior_entropy"] for e in last if "prior_entropy" in e]}
        lab = "-" if k[1] is None else f"{k[1]:g}"
        md.append(f"| {k[0]} | {lab} | {registry.REGISTRY[k[2]].title} | " + " | ".join(_mean_sd(v) for v in row.values())
                  + f" | {len(rs)} |")
        js["domain"][f"{k[0]}/{lab}/{k[2]}"] = row
    return md + [""]


def headline_lines(results: list[CellResult], js: dict) -> list[str]:
    """Per setting and labelled share, the model picked on validation (the lowest mean over seeds
    of each cell's best validation figure; every model of a setting is validated on the same
    windows) with its target-test Average, and the test-best model named beside it."""
    acc: dict = {}
    for r in results:
        c = r.cell
        if not r.log:
            continue
        best = min(e.get("val_rmse_average_m", float("nan")) for e in r.log)
        acc.setdefault((c.setting, c.labelled), {}).setdefault(c.model, []).append((best, r.target_test["rmse_average"]))
    out, js["headline"] = [], {}
    for (setting, lab), ms in sorted(acc.items(), key=lambda x: (SETTING_ORDER.index(x[0][0]) if x[0][0] in SETTING_ORDER
                                                                  else len(SETTING_ORDER), -1 if x[0][1] is None else x[0][1])):
        if len(ms) < 2:
            continue
        val = {m: float(np.nanmean([v for v, _ in xs])) for m, xs in ms.items()}
        test = {m: float(np.mean([t for _, t in xs])) for m, xs in ms.items()}
        pick = min(val, key=lambda m: (not np.isfinite(val[m]), val[m]))
        tbest = min(test, key=test.get)
        lab_t = "" if lab is None else f", labelled {lab:g}"
        T = registry.REGISTRY
        out.append(f"- {setting}{lab_t}: picked on validation: **{T[pick].title}**, target-test Average {test[pick]:.4f} m "
                   f"(validation {val[pick]:.4f} m); the test-best, {T[tbest].title}, {test[tbest]:.4f} m"
                   + (" (the same)" if tbest == pick else " (named for reference; chosen by a test figure it is no headline)") + ".")
        js["headline"][f"{setting}/{'-' if lab is None else f'{lab:g}'}"] = {"validation_pick": pick, "test_best": tbest,
                                                                             "pick_test_m": test[pick], "best_test_m": test[tbest]}
    return (["## Headline models, picked on validation", ""] + out + [""]) if out else []


def comparisons(js: dict) -> int:
    """The number of paired differences with intervals a page shows (:func:`render`)."""
    n = sum(len(PAIRED_ROWS) for _ in js.get("paired_adaptation", {}))
    return n + sum(len(v) for v in js.get("effects", {}).values()) + len(js.get("unlabelled_target", {}))


def batches_text(results: list[CellResult]) -> str:
    """How the data-volume cells with simulated windows made their batches."""
    sb = {r.key["train_config"].get("source_batch", 0) for r in results if (volume_of(r.cell.setting) or 0) > 0}
    if sb and 0 not in sb:
        return ("Every step of a K > 0 cell trains on a batch of labelled target windows, as a K = 0 step does, plus "
                f"{'/'.join(map(str, sorted(sb)))} simulated windows: each K presents the target's windows equally "
                "often, and K sets how many distinct simulated windows come on top.")
    return ("Every step trains on one batch drawn from the target and simulated windows together, the same number of "
            "steps at every K: the target's windows are presented less often as K grows.")


def volume_lines(out: Path, summary: dict, results: list[CellResult], tabs: dict, js: dict) -> list[str]:
    """The data-volume curve: target-test RMSE at 5 s and Average against the simulated windows
    added to the labelled target windows (a table and ``volume.png``), where the run has it."""
    import matplotlib.pyplot as plt

    pts = {}  # (labelled, model) -> [(k, actual multiple, mean 5 s, std, mean Average, std, seeds)]
    for (setting, lab, part), ms in tabs.items():
        k = volume_of(setting)
        if k is None or part != "target_test":
            continue
        for m, rows in ms.items():
            mult = [r.train_data.get("sim_multiple", k) for r in results if r.cell.setting == setting and r.cell.model == m
                    and r.cell.labelled == lab]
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


def _stop_text(tc: dict) -> str:
    """The stopping rule of a run's TrainConfig (as a dict), in words."""
    if tc.get("stop", "patience") == "plateau":
        return (f"trained until the best of the last {100 * tc.get('plateau_share', 0.2):g} % of the evaluations is not "
                f"{100 * tc.get('plateau_tol', 0.01):g} % below the best before them, after at least {tc.get('min_epochs', 0)} "
                f"evaluations; {tc['epochs'] * tc['steps_per_epoch']} steps a safety cap")
    return f"patience {tc['patience']}"


def _reversal_text(tc: dict) -> str:
    """The reversal schedule of a run's TrainConfig (as a dict), in words."""
    ramp = tc.get("grl_ramp_steps", 0) or tc["epochs"] * tc["steps_per_epoch"]
    if tc.get("stop", "patience") == "plateau":  # the run's length is not known in advance
        over = ("p held at 1 after that step" if tc.get("grl_ramp_steps", 0) else
                "over the step cap, so a cell stopped earlier ends at a lower weight")
        how = f"Ganin and Lempitsky's schedule, {over}"
    else:
        how = "Ganin and Lempitsky's schedule over the run"
    return (f"whose gradient reversal weighs {tc.get('grl_max', 1.0):g} x (2 / (1 + exp(-{tc.get('grl_gamma', 10.0):g} p)) - 1) "
            f"with p = step / {ramp} ({how}), the classifier's gradient clipped apart from the predictor's")


SELECTION_TEXT = {
    "both": "on the validation windows of both domains (the target's labelled ones; source-only cells: the source's)",
    "target": "on the target's labelled validation windows alone where the cell has them (else the source's: "
              "source-only cells and labelled share 0)",
}
"""Which validation windows pick a cell's epoch (:data:`study.catalogue.SELECTION`; ``both`` is the
rule of results made before it)."""


def bootstrap_text(p) -> str:
    """What a paired difference's bootstrap resampled, in words."""
    what = {"run": (f"a bootstrap clustered by run and then vehicle ({p.runs} independent test run"
                    f"{'s' if p.runs != 1 else ''}, {p.vehicles} vehicles"
                    + ("; with one run, run-to-run variability is not in the interval" if p.runs == 1 else "") + ")"),
            "time": (f"a bootstrap of contiguous {BLOCK_S:g} s time blocks ({p.units} blocks, {p.vehicles} vehicles)"),
            "vehicle": f"a bootstrap over test vehicles ({p.vehicles} vehicles)"}[getattr(p, "cluster", "vehicle")]
    return what[:-1] + f"; {p.n_boot} replicates, {p.windows} windows)"


def diff_text(p, row: str) -> str:
    """A paired difference's mean and 95 % interval on ``row``, metres."""
    return f"{_fmt(p.mean[row])} m [{_fmt(p.low[row])}, {_fmt(p.high[row])}]"


def effects(results: list[CellResult], labelled: list[float], setting: str, reference: str, models=None) -> dict:
    """(labelled share, model) -> :class:`~study.paired.PairedDifference` of training in
    ``setting`` instead of ``reference``, ``setting`` minus ``reference`` on the target test (same
    seeds, same test windows), per model trained in both (``models``, default all)."""
    models = models or [m for m in registry.REGISTRY if m != "const_vel"]
    out = {(f, m): paired_by_seed(_errors(results, setting, m, f), _errors(results, reference, m, f))
           for f in labelled for m in models}
    return {k: p for k, p in out.items() if p is not None}


def effect_lines(results: list[CellResult], setting: str, found: dict) -> list[str]:
    """The lines of :func:`effects`' ``found`` differences of ``setting`` (with the thinned
    source's density where ``setting`` is the thinned one)."""
    out = []
    for (f, m), p in found.items():
        info = next((r.train_data or {} for r in results if r.cell.setting == setting and r.cell.labelled == f), None)
        dens = (f"; the source kept {100 * info['thin_keep']:.1f} % of its vehicles as neighbours: "
                f"{info['source_agents_per_scene']:.2f} vehicles per training scene against the target's "
                f"{info['target_agents_per_scene']:.2f}" if setting == THINNED and info and "thin_keep" in info else "")
        out.append(diff_line(f"{registry.REGISTRY[m].title}, labelled {f:g}", p, dens))
    return out


def diff_line(title: str, p, tail: str = "") -> str:
    """One paired difference as a page's bullet: 5 s and Average with intervals, the per-seed
    Averages and the verdict on the Average, then ``tail``."""
    return (f"- {title}: 5 s {diff_text(p, '5s')}, Average {diff_text(p, 'average')} ({p.seeds} seeds; per seed "
            + ", ".join(_fmt(v) for v in p.per_seed_average) + f"), on the Average {p.verdict()}{tail}.")


def effect_name(setting: str, reference: str) -> str:
    """The key of a setting comparison in ``tables.json``'s ``effects``."""
    return f"{setting} minus {reference}"


EFFECTS = ((THINNED, "source+target", THIN_MODELS,
            "The thinned source: thinned-source+target minus source+target, target test"),
           (NOISY, "source+target", THIN_MODELS,
            "The observed source: noisy-source+target minus source+target, target test"),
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
               f"{tc['steps_per_epoch']} steps in every setting (an evaluation after each), the best epoch by the validation "
               f"{VAL_TEXT[tc.get('val_metric', 'ade')]} ({_stop_text(tc)}) {SELECTION_TEXT[summary.get('selection', 'both')]}; "
               "regression loss = MSE in m^2 / constant velocity's MSE on "
               "the same training windows, plus the BCE of the domain classifier for the adapted model"
               + (" (class-balanced: each domain's windows weigh half in all)" if tc.get("domain_balance") else "")
               + f" weighted {tc.get('domain_weight', 1.0):g}, " + _reversal_text(tc) + ". The selection rule and the "
               "domain loss's weighting are the same in every study whatever the target's provenance. Target labels: a share of the "
               "target vehicles is labelled (per vehicle); the futures of the others are masked in every scene."
               + f" Model sizes: {SIZE_TEXT.get(ps['sizes'], ps['sizes'])} (`model.registry.SIZES`)."
               + f" Forward pass in training: {tc['precision']} (losses and metrics in fp32).")
    if summary.get("noisy_source"):
        noise = summary.get("observation_noise") or {}
        fitted = noise.get("fitted_on")
        out.append(f"- **{NOISY}**: the source's training run made again with observation noise added to its positions "
                   "(`gen-scenes --observation-noise ngsim`: " + ", ".join(f"{k} {v}" for k, v in noise.items() if k != "fitted_on")
                   + (f"; fitted to {fitted}" if fitted else "") + "), the same SUMO traffic (the same seed): the same egos "
                   "and windows, their positions observed with the noise (a neighbour near 30 m may enter or leave a scene). "
                   "Where no target window is labelled, its epoch is picked on the clean source validation, as source+target's.")
    if "real" in sp["target"]["provenance"] and "simulated" in sp["source"]["provenance"]:
        rule = sp["source"]["rule"]
        behaviour = "awareness" in rule  # the preset's drivers fitted with behaviour terms
        marker = "against the real behaviour rows of "  # study.data.fit_text: the rows its behaviour term measured
        rows = rule.split(marker, 1)[1].rstrip(")") if marker in rule else ""
        held_out = rows.startswith("the first")  # ... the real rows before the test block only
        figures = ("its drivers to behaviour figures of the period's real trajectories (constant-velocity errors, "
                   "speed changes, lane changes, lateral deviation; docs/behaviour.md)")
        out.append("- The simulated source is calibrated to the real period's macroscopic fields (speed, flow, density over "
                   "the whole recorded quarter-hour, test block included)"
                   + (f" and {figures} measured on the real rows of {rows}, which end before the first frame of any "
                      "real test window: aggregate statistics, and no test-block row took part in the behaviour terms "
                      "that fitted the source's drivers (docs/behaviour.md names the settings not fitted by them)."
                      if held_out else
                      f" and {figures} over all of its vehicles, the test block's included: aggregate statistics, no "
                      "trajectory trained on, but the test vehicles' statistics took part in fitting the source."
                      if behaviour else ": aggregate statistics, no trajectory."))
    out.append(f"- **Seeds**: {len(summary['seeds'])} training seeds ({', '.join(map(str, summary['seeds']))}: initialisation, "
               "shuffles and the draw of labelled target vehicles); the scenes are the same for every seed. Tables give the "
               "mean ± sample std (ddof 1) over seeds.")
    out.append("- Absolute values are **not comparable with the paper's Tables I-IV**: their \"0 s\" RMSE of 2-7 m cannot "
               "be a 0.2 s-ahead error (constant velocity gives 0.02-0.08 m there), and their data, splits and scoring differ.")
    return out + [""]


def test_set_lines(results: list[CellResult]) -> list[str]:
    """Each test set's vehicles, windows and scored positions per horizon (the same in every cell)."""
    md = []
    for part in PARTS:
        r0 = next((r.part(part) for r in results), None)
        if r0 is not None:
            md.append(f"{part.replace('_', ' ').capitalize()}: {r0['vehicles']} vehicles, {r0['windows']} windows; "
                      "scored positions per horizon: " + ", ".join(f"{h} {n}" for h, n in r0["count"].items()) + ".")
    return md + [""]


def _table_order(k: tuple) -> tuple:
    """The order of the tables: the settings' order, then the data-volume K, labelled share and part."""
    v = volume_of(k[0])
    return (len(SETTING_ORDER) if v is not None else SETTING_ORDER.index(k[0]), v or 0.0,
            -1 if k[1] is None else k[1], PARTS.index(k[2]))


def _table_png(path: Path, title: str, ms: dict, cols: list[str]) -> None:
    """RMSE against horizon of each model of one table."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for m in cols:
        ax.plot(list(HORIZONS_S), [ms[m][f"{h}s"][0] for h in HORIZONS_S], marker="o", label=registry.REGISTRY[m].title)
    ax.set_xlabel("prediction horizon (s)")
    ax.set_ylabel("RMSE (m)")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def setting_table(out: Path, summary: dict, key: tuple, ms: dict, order: list[str], js: dict) -> list[str]:
    """One table (a setting, labelled share and test set: a column per model, a row per horizon):
    its Markdown lines; its CSV and PNG written into ``out``, its numbers into ``js``."""
    setting, lab, part = key
    name = table_name(setting, lab, part)
    cols = [m for m in order if m in ms]
    dom = summary["splits"]["source" if part == "source_test" else "target"]
    title = (f"{setting}" + ("" if lab is None else f", labelled target share {lab:g}") + f", {part.replace('_', ' ')}"
             f" ({dom['label']}, {dom['provenance']})")
    md = [f"## {title}", "", "| horizon (s) | " + " | ".join(registry.REGISTRY[m].title for m in cols) + " |",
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
    _table_png(out / f"{name}.png", f"{summary['study']}: {title}", ms, cols)
    return md


def adaptation_lines(results: list[CellResult], labelled: list[float], js: dict) -> list[str]:
    """The paired adaptation table (:func:`paired_rows`), one column per labelled share."""
    paired = paired_rows(results, labelled)
    if not paired:
        return []
    labs = sorted(paired)
    first = paired[labs[0]]
    md = ["## The adaptation effect: GCN-Transformer (DA) minus GCN-Transformer, target test", "",
          "Both trained on source + target with the same data, labelled vehicles and seeds; RMSE difference in "
          "metres (negative: adaptation helps), mean over seeds with a 95 % interval of two parts: "
          + bootstrap_text(first) + f" and Student's t over the {first.seeds} seeds' differences (docs/studies.md).", "",
          "| horizon (s) | " + " | ".join(f"labelled {f:g}" for f in labs) + " |", "|---|" + "---|" * len(labs)]
    for row in PAIRED_ROWS:
        md.append(f"| {ROW_TITLES[row]} | " + " | ".join(
            f"{_fmt(paired[f].mean[row])} [{_fmt(paired[f].low[row])}, {_fmt(paired[f].high[row])}]" for f in labs) + " |")
    md.append("| Average, per seed | " + " | ".join(", ".join(_fmt(v) for v in paired[f].per_seed_average) for f in labs) + " |")
    md += ["", "On the Average: " + "; ".join(f"labelled {f:g}: adaptation's error {paired[f].verdict()}" for f in labs) + ".", ""]
    js["paired_adaptation"] = {f"{f:g}": asdict(p) for f, p in paired.items()}
    return md


UNLABELLED = (("gcn_transformer_da", "The adapted GCN-Transformer, source+target labelled 0, minus the source-only GCN-Transformer"),
              ("gcn_transformer", "The GCN-Transformer without adaptation, source+target labelled 0, minus the source-only GCN-Transformer"))
"""The comparisons of :func:`unlabelled_lines`: (model at labelled 0, what it measures)."""


def unlabelled_lines(summary: dict, results: list[CellResult], js: dict) -> list[str]:
    """Where a run trained labelled share 0 and the source-only GCN-Transformer: each model at
    labelled 0 against the source-only one (same seeds, so the same initial shared weights, the
    same selection on source validation, the same test windows). At labelled 0 the target's
    windows carry no label, yet they are training windows of both models: batches are drawn from
    all of them, so the regression (a mean over the batch's labelled windows) sees fewer labelled
    windows per step than source-only's, and the input and output normaliser is fitted on them
    too. The second line measures what that costs the model without adaptation; the first is the
    adapted model against not using the target at all, net of the same cost (line 1 minus line 2
    is the adaptation table's labelled-0 column)."""
    ref = _errors(results, "source-only", "gcn_transformer", None)
    found = {m: paired_by_seed(_errors(results, "source+target", m, 0.0), ref) for m, _ in UNLABELLED} if ref else {}
    found = {m: p for m, p in found.items() if p is not None}
    if not found:
        return []
    js["unlabelled_target"] = {m: asdict(p) for m, p in found.items()}
    info = next((r.train_data for r in results if r.cell.setting == "source+target" and r.cell.labelled == 0.0
                 and r.train_data and r.train_data.get("target_windows")), None)
    n_src = (summary.get("splits") or {}).get("source", {}).get("train", {}).get("windows")
    batch = (summary.get("train_config") or {}).get("batch_size")
    share = ""
    if info and n_src and batch:
        t = info["target_windows"] / (info["target_windows"] + n_src)
        share = (f" ({info['target_windows']:,} of {info['target_windows'] + n_src:,} training windows, {100 * t:.0f} %: "
                 f"in expectation {batch * (1 - t):.0f} labelled windows in each batch of {batch})")
    md = ["## The unlabelled target against no target: labelled 0 minus source-only, target test", "",
          "Paired by seed on the same test windows; RMSE difference in metres (negative: training beside the unlabelled "
          "target is better), 95 % interval as in the adaptation table. At labelled 0 the target's windows" + share
          + " take their share of the batches of both models and of the fit of their normaliser, and enter only the adapted "
          "model's domain loss; the adapted model's line is net of what that costs the model without adaptation "
          "(the first line minus the second is the adaptation table's labelled-0 column).", ""]
    md += [diff_line(what, found[m]) for m, what in UNLABELLED if m in found]
    return md + [""]


def setting_effect_lines(results: list[CellResult], labelled: list[float], js: dict) -> list[str]:
    """The paired setting comparisons of :data:`EFFECTS` the run trained both settings of."""
    md = []
    js["effects"] = {}
    for setting, reference, models, heading in EFFECTS:
        found = effects(results, labelled, setting, reference, models)
        if found:
            js["effects"][effect_name(setting, reference)] = {f"{f:g}/{m}": asdict(p) for (f, m), p in found.items()}
            lines = effect_lines(results, setting, found)
            md += [f"## {heading}", "", "Paired by seed on the same test windows; RMSE difference in metres "
                   "(negative: the first setting is better), 95 % interval as in the adaptation table.", ""] + lines + [""]
    return md


def comparison_lines(js: dict) -> list[str]:
    """How many paired differences the page gives, and the multiplicity warning."""
    n_cmp = comparisons(js)
    if not n_cmp:
        return []
    js["comparisons"] = n_cmp
    extra = " and of each labelled-0 comparison" if js.get("unlabelled_target") else ""
    return [f"Comparisons: this page gives {n_cmp} paired differences (horizon rows x labelled shares of the "
            f"adaptation table, plus the Average of each setting comparison{extra}), each with its own 95 % interval and no "
            "correction for multiplicity: about one in twenty may exclude 0 by chance.", ""]


def run_lines(summary: dict, results: list[CellResult]) -> tuple[dict, list[str]]:
    """The run's summary with its hardware, cell count and summed walls, and the line saying them."""
    import torch

    # the machine that ran the study (a re-render elsewhere keeps it)
    hardware = summary.get("hardware") or {"machine": platform.machine(), "cpus": os.cpu_count(),
                                           "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    summary = {**summary, "hardware": hardware, "cells": len(results)}
    train_s = sum(r.train_wall_s if r.train_wall_s is not None else 0.0 for r in results)
    timed = [r.eval_wall_s for r in results if r.eval_wall_s is not None]
    summary["cells_train_wall_s"] = train_s
    summary["cells_eval_wall_s"] = float(sum(timed))
    ev = (f", {sum(timed):.0f} s of test evaluation summed over {len(timed)} of them" if timed else "")
    return summary, [f"Run: {summary['cells']} cells, {train_s:.0f} s of training summed over the cells (over every "
                     f"invocation that trained them){ev}, this invocation {summary.get('wall_s', 0):.0f} s wall; "
                     f"{summary['hardware']['cpus']} CPUs, CUDA: {summary['hardware']['cuda']}."]


def render(out: Path, summary: dict, results: list[CellResult]) -> dict:
    """Write tables.md, tables.json and a CSV and PNG per table into ``out`` from ``results`` (the
    run's own cells); returns what tables.json holds."""
    import matplotlib

    matplotlib.use("Agg")

    tabs = tables(results)
    order = [m for m in registry.REGISTRY if any(m in t for t in tabs.values())]
    md = [f"# study {summary['study']} ({summary['preset']} preset)", ""] + protocol_lines(summary)
    md += test_set_lines(results)
    js = {"summary": summary, "tables": {}}
    for key in sorted(tabs, key=_table_order):
        md += setting_table(out, summary, key, tabs[key], order, js)
    md += volume_lines(out, summary, results, tabs, js)
    md += adaptation_lines(results, summary["labelled"], js)
    md += unlabelled_lines(summary, results, js)
    md += setting_effect_lines(results, summary["labelled"], js)
    md += domain_lines(results, js)
    md += headline_lines(results, js)
    md += comparison_lines(js)
    curves = {f"{r.cell.model} {r.cell.setting} lab {r.cell.labelled} s{r.cell.seed}": _curve_rows(r) for r in results if r.log}
    if curves:
        plot_curves(out / "curves.png", curves, f"{summary['study']}: validation Average per cell")
    summary, run = run_lines(summary, results)
    md += run
    write_text_atomic(out / "tables.md", "\n".join(md) + "\n")
    js["summary"] = summary
    js["cells"] = [str(Path(r.dir).relative_to(out)) if Path(r.dir).is_relative_to(out) else str(r.dir) for r in results]
    write_text_atomic(out / "tables.json", json.dumps(js, indent=2, sort_keys=True) + "\n")
    return js
