"""``study results RUN... --out docs/results.md``: the results page, written from finished study
runs, never by hand: each run's tables and figures are rendered afresh from its cells (their
results and per-window errors; the run's own files are left as they are).

For each run it states the command that reproduces it, its wall time and hardware, then its
tables; above them, the page checks the goals as measured:

- the best learned model against constant velocity at 5 s on the target test set
  (``source+target``, the largest labelled share);
- what simulated source data does to the target RMSE, as paired differences with bootstrap
  intervals (:func:`study.paired.paired_difference`): GCN-Transformer trained on source + target
  against the same model on the labelled target alone, the same models with the simulated
  source-site runs added against without them, and on a data-volume run the largest K against
  K = 0, per model;
- the adaptation effect (the run's own paired table).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from gen.inputs import InputError, read_json
from gen.output import claim, forget_stale, note, write_text_atomic
from model import registry
from model.train import VAL_METRICS
from study.paired import PairedDifference, paired_by_seed
from study.catalogue import volume_of
from study.cells import CellResult
from study.tables import _errors, diff_text, effect_name, render


def _load(run: Path) -> tuple[dict, list[CellResult]]:
    f = run / "tables.json"
    if not f.is_file():
        raise ValueError(f"{run}: no tables.json (not a finished study run)")
    js = read_json(f, "a study run's tables.json", ("summary",))
    if "cells" not in js:
        raise ValueError(f"{f}: lists no cells (rendered by an older version: rerun the study command to re-render)")
    if not isinstance(js["cells"], list) or not all(isinstance(c, str) for c in js["cells"]):
        raise InputError(f"{f}: its cells are not a list of cell directories")
    cells = []
    for rel in js["cells"]:
        d = run / rel
        r = read_json(d / "result.json", "a study cell's result.json", ("cell",))
        try:
            cells.append(CellResult.from_dict(r, d))
        except TypeError as e:
            raise InputError(f"{d / 'result.json'}: not a study cell's result ({e})") from None
    return js, cells


def rendered(run: Path, into: Path) -> tuple[dict, list[CellResult]]:
    """``run``'s tables rendered afresh from its cells into ``into`` (the run's own files are
    left as they are): its ``tables.json`` content and cells."""
    js, cells = _load(run)
    into.mkdir(parents=True, exist_ok=True)
    return json.loads(json.dumps(render(into, js["summary"], cells))), cells  # as tables.json reads back


def command(summary: dict, run: Path) -> str:
    """The study command that reproduces ``run`` (from its recorded settings)."""
    parts = [f"study {summary['study']} --preset {summary['preset']}", f"--models {','.join(summary['models'])}",
             f"--seeds {','.join(map(str, summary['seeds']))}", f"--labelled-target {','.join(f'{x:g}' for x in summary['labelled'])}"]
    if summary.get("ngsim"):
        parts.append("--ngsim " + " ".join(summary["ngsim"]))
    if summary.get("augment_levels"):
        parts.append("--augment-source sumo:" + ",".join(f"{x:g}" for x in summary["augment_levels"]))
    if summary.get("volume"):
        parts.append("--volume " + ",".join(f"{x:g}" for x in summary["volume"]))
    if summary.get("teacher_forcing"):
        parts.append("--teacher-forcing")
    if summary.get("thin_source"):
        parts.append("--thin-source")
    if summary.get("noisy_source"):
        parts.append("--noisy-source")
    return " ".join(parts + [f"--out {run}"])


def _pd_text(p, row: str) -> str:
    return f"{diff_text(p, row)} ({p.verdict(row)})"


def _under(v: float, cv: float, what: str = "constant velocity") -> str:
    g = 100 * (1 - v / cv)
    return f"{abs(g):.1f} % {'under' if g >= 0 else 'over'} {what}"


def _val_figures(cells, setting: str, labelled: float) -> dict[str, float]:
    """Each trained model's validation figure in ``setting``: the kept (best) epoch's validation
    figure, the one that picked it, averaged over seeds."""
    out: dict[str, list[float]] = {}
    for r in cells:
        c = r.cell
        if c.setting == setting and c.labelled == labelled and r.log:
            metric = (r.key or {}).get("train_config", {}).get("val_metric", "rmse_average")
            col = VAL_METRICS[metric]
            out.setdefault(c.model, []).append(float(np.nanmin([e[col] for e in r.log])))
    return {m: sum(v) / len(v) for m, v in out.items()}


def goal_lines(name: str, js: dict, cells) -> list[str]:
    summary, tabs = js["summary"], js["tables"]
    real = "real" in summary["splits"]["target"]["provenance"]
    out = []
    lab = max(summary["labelled"])
    t = tabs.get(f"source+target_lab{lab:g}_target_test")
    if t and "const_vel" in t:
        cv = t["const_vel"]["5s"]["mean"]
        learned = {m: v["5s"]["mean"] for m, v in t.items() if m != "const_vel"}
        val = _val_figures(cells, "source+target", lab)
        if learned and all(m in val for m in learned):
            best = min(learned, key=lambda m: val[m])  # chosen on validation, never on the test set
            top = min(learned, key=learned.get)
            gain = 100 * (1 - learned[best] / cv)  # per cent under constant velocity
            goal = 5 if real else 25
            da = (f"; the adapted GCN-Transformer {learned['gcn_transformer_da']:.3f} m, "
                  f"{_under(learned['gcn_transformer_da'], cv)}" if "gcn_transformer_da" in learned and best != "gcn_transformer_da" else "")
            other = (f"; the lowest test figure is {registry.REGISTRY[top].title}'s, {learned[top]:.3f} m "
                     f"({_under(learned[top], cv)})" if top != best else "")
            out.append(f"- **{name}** ({summary['splits']['target']['provenance']} target): the learned model with the "
                       f"lowest validation error ({val[best]:.3f} m, mean over seeds of the kept epochs' validation "
                       f"figure), {registry.REGISTRY[best].title}, at 5 s on the target test {learned[best]:.3f} m "
                       f"against constant velocity {cv:.3f} m: {_under(learned[best], cv, 'it')} "
                       f"({'meets' if gain >= goal else 'misses'} the goal of {goal} % under){da}{other}.")
    eff = js.get("effects", {})

    def effect(setting: str, reference: str, model: str):
        v = eff.get(effect_name(setting, reference), {}).get(f"{lab:g}/{model}")
        return None if v is None else PairedDifference(**v)

    p = effect("source+target", "target-only", "gcn_transformer")
    if p is not None:
        out.append(f"- **{name}**: GCN-Transformer on source ({summary['splits']['source']['provenance']}) + target "
                   f"minus on the labelled target alone, target test: 5 s {_pd_text(p, '5s')}, Average "
                   f"{_pd_text(p, 'average')} ({p.seeds} seeds, {p.vehicles} test vehicles).")
    for m in ("gcn_transformer", "gcn_transformer_da"):
        p = effect("source+sim+target", "source+target", m)
        if p is not None:
            out.append(f"- **{name}**: {registry.REGISTRY[m].title} with the simulated source-site runs added "
                       f"(source+sim+target minus source+target), target test: 5 s {_pd_text(p, '5s')}, Average "
                       f"{_pd_text(p, 'average')} ({p.seeds} seeds).")
    ks = sorted({k for r in cells if (k := volume_of(r.cell.setting)) is not None})
    if len(ks) > 1:
        for m in sorted({r.cell.model for r in cells if volume_of(r.cell.setting) is not None}):
            for f in sorted({r.cell.labelled for r in cells if volume_of(r.cell.setting) is not None}):
                hi = _errors(cells, f"target+{ks[-1]:g}x-sim", m, f)
                lo = _errors(cells, f"target+{ks[0]:g}x-sim", m, f)
                p = paired_by_seed(hi, lo)
                if p is not None:
                    out.append(f"- **{name}**: {registry.REGISTRY[m].title}, labelled {f:g}, K = {ks[-1]:g} minus K = "
                               f"{ks[0]:g} simulated windows per labelled target window, target test: 5 s "
                               f"{_pd_text(p, '5s')}, Average {_pd_text(p, 'average')}.")
    pa = js.get("paired_adaptation", {})
    for f, v in sorted(pa.items()):
        p = PairedDifference(**v)
        out.append(f"- **{name}**: adaptation (GCN-Transformer (DA) minus GCN-Transformer, labelled {f}), target-test "
                   f"Average {_pd_text(p, 'average')}.")
    return out


def kept_parts(page: str, names: set[str]) -> tuple[list[str], list[str], list[str]]:
    """From a results page this module wrote: the run names, goal lines and run sections of the
    runs it holds that are not in ``names`` (each as the page has it)."""
    lines = page.splitlines()
    sections: dict[str, list[str]] = {}
    goals: list[str] = []
    current = None
    for line in lines:
        if line.startswith("## "):
            current = line[3:].strip()
            if current != "Goals, as measured":
                sections[current] = [line]
            continue
        if current == "Goals, as measured":
            run = line[4:].split("**", 1)[0] if line.startswith("- **") else None
            if run and run not in names:
                goals.append(line)
        elif current in sections:
            sections[current].append(line)
    kept = [n for n in sections if n not in names]
    return kept, goals, [x for n in kept for x in sections[n]]


TOOL = "study results"


def labels(runs: list[Path]) -> list[str]:
    """Each run's name on the page (its section, goal lines and figure folder): its folder's name,
    or where two runs share one, its path (``A/run`` and ``B/run`` stay apart)."""
    names = [run.name for run in runs]
    if len(set(names)) == len(names):
        return names
    full = [str(run.absolute()) for run in runs]
    if len(set(full)) < len(full):
        dup = next(r for r in runs if full.count(str(r.absolute())) > 1)
        raise ValueError(f"{dup}: given twice")
    return [str(run).strip("/").replace("/", "-") if names.count(run.name) > 1 else run.name for run in runs]


def write_results(runs: list[Path], out: Path, keep: bool = False) -> Path:
    """Write the results page ``out`` (and its figures under ``<out stem>/``) from ``runs``; with
    ``keep``, the goal lines and sections of the other runs ``out`` holds stay as they are. An
    existing page (and figure) is replaced only where the tool recorded writing it
    (:func:`gen.output.claim`): one of a user's is refused before anything is read."""
    claim([out], "--out", TOOL)
    out.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".results-", dir=out.parent))
    try:
        return _write(runs, out, keep, scratch)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _write(runs: list[Path], out: Path, keep: bool, scratch: Path) -> Path:
    names = labels(runs)
    loaded = [(run, name, *rendered(run, scratch / str(i))) for i, (run, name) in enumerate(zip(runs, names))]
    fig_dir = out.parent / out.stem
    figures = {name: sorted(p.name for p in (scratch / str(i)).glob("*.png")) for i, name in enumerate(names)}
    claim([fig_dir / name / f for name, fs in figures.items() for f in fs], "--out", TOOL)
    names = set(names)
    kept, kept_goals, kept_sections = (kept_parts(out.read_text(), names) if keep and out.is_file() else ([], [], []))
    md = ["# Results", "",
          f"Written by `study results {' '.join(str(r) for r in runs)} --out {out}{' --keep' if keep else ''}` from those "
          "runs' cells (their results and per-window errors; tables and figures rendered afresh from them); every number "
          "below comes from them."
          + (f" The sections of {', '.join(kept)} are kept as `study results` wrote them from those runs (`--keep`)."
             if kept else "")
          + " Simulated data is marked `sumo (simulated)`, real data `ngsim (real)`.", "", "## Goals, as measured", ""]
    md += kept_goals
    for run, name, js, cells in loaded:
        md += goal_lines(name, js, cells)
    md.append("")
    md += kept_sections
    for i, (run, name, js, cells) in enumerate(loaded):
        s = js["summary"]
        hw = s.get("hardware", {})
        md += [f"## {name}", "", f"Command: `{command(s, run)}`", "",
               f"Wall: {s.get('cells_train_wall_s', 0):.0f} s of training summed over {s.get('cells', len(cells))} cells, "
               f"the last invocation {s.get('wall_s', 0):.0f} s; hardware: {hw.get('cpus')} CPUs ({hw.get('machine')}), "
               f"CUDA: {hw.get('cuda')}.", ""]
        dest = fig_dir / name
        dest.mkdir(parents=True, exist_ok=True)
        for png in figures[name]:
            shutil.copyfile(scratch / str(i) / png, dest / png)
        note([dest / png for png in figures[name]], TOOL)
        forget_stale(dest, figures[name], ("*.png",), TOOL)  # the figures of the run's earlier settings
        body = (scratch / str(i) / "tables.md").read_text().splitlines()
        for line in body[1:]:  # the run's own title is the section heading above
            if line.startswith("#"):
                line = "#" + line
            md.append(line.replace("](volume.png)", f"]({out.stem}/{name}/volume.png)"))
        figs = [f for f in figures[name] if f.endswith("target_test.png")]
        if figs:
            md += ["", "RMSE against horizon, target test:", ""] + [f"![{f}]({out.stem}/{name}/{f})" for f in figs]
        md.append("")
    write_text_atomic(out, "\n".join(md) + "\n")
    note([out], TOOL)
    return out
