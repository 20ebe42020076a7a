"""The calibration report's behaviour section: how hard the simulated traffic is to predict,
against the real, for every period with real trajectories.

For each period of :data:`gen.calibration.objective.BEHAVIOUR_TARGETS` whose real file is given
(the I-80 pairs, the US-101 subset), the behaviour figures (:mod:`gen.traffic.behaviour`) of the
simulated runs (mean of the seeds, [min-max] over them) beside the real, on the target's lanes,
with the ratio; and one PNG per period of the constant-velocity RMSE against horizon, both axes.
Both sides are selected and smoothed as the period's target says
(:func:`gen.calibration.objective.measured_rows`): car following as the pairs hold it on I-80,
positions smoothed over 1 s on US-101 (the subset's tracking noise is not behaviour).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gen.calibration.install import installed_scoring
from gen.calibration.objective import (BEHAVIOUR_TARGETS, behaviour_material, behaviour_rows, measure, real_behaviour,
                                       scored_figures)
from gen.traffic.behaviour import FIGURES, HORIZONS_S, figure


def installed_figures(location: str, period: str, rounds_file: Path | None = None) -> tuple[str, ...]:
    """The behaviour figures the installed preset of a period was scored on: its target's, plus the
    lateral error where the preset's last round scored the term ``lateral``."""
    terms = installed_scoring(location, period, rounds_file).get("terms") or []
    return scored_figures(BEHAVIOUR_TARGETS[(location, period)], "lateral" in terms)


def rows_note(location: str, period: str, rounds_file: Path | None = None) -> str:
    """A sentence where the installed preset's behaviour term measured other real rows than the
    period's target now measures (:func:`gen.calibration.objective.behaviour_rows`), else ""."""
    how = installed_scoring(location, period, rounds_file)
    if "behaviour" not in (how.get("terms") or []):
        return ""
    want, had = behaviour_rows(BEHAVIOUR_TARGETS[(location, period)]), how.get("behaviour_rows")
    return "" if had == want else (f" The installed preset was fitted against the real rows of {had or 'all'}, not these "
                                   f"({want or 'all'}): the comparison is not the one it was scored on.")


def behaviour_section(todo: list[tuple[str, str]], paths: dict[tuple[str, str], list[str]], pairs: Path | None,
                      subset: Path | None, out: Path) -> list[str]:
    """Markdown lines of the behaviour section over the periods of ``todo`` that have real
    trajectories given (none: no lines); ``paths`` are each period's simulated trajectories
    files, one per seed; a PNG per period into ``out``."""
    lines: list[str] = []
    for loc, per in todo:
        material = behaviour_material(loc, per, pairs, subset)
        if material is None:
            continue
        target = BEHAVIOUR_TARGETS[(loc, per)]
        real = real_behaviour(str(material), loc, per).behaviour
        sims = [measure(pd.read_parquet(p), target) for p in paths[(loc, per)]]
        what = ("car following (one leader in one lane for 30 s or more, time headway under 5 s) on both sides, "
                "the real from the car-following pairs (smoothed by their publisher)" if target.following else
                f"the real subset's rows of {', '.join(target.real_periods)}"
                + (f" in {behaviour_rows(target)}" if behaviour_rows(target) else "")
                + f", positions on both sides smoothed over {target.smooth_s:g} s")
        lines += ["", f"Behaviour, {loc} {per}, lanes {', '.join(map(str, target.lanes))}: SUMO (mean of the seeds, "
                  f"[min-max]) against {what}; {real.vehicles} real and {np.mean([s.vehicles for s in sims]):.0f} "
                  f"simulated vehicles, {real.windows} and {np.mean([s.windows for s in sims]):.0f} windows "
                  "(3 s + 5 s, a current frame every 2 s). Scored in the objective: "
                  + ", ".join(f"`{f}`" for f in installed_figures(loc, per)) + "." + rows_note(loc, per), "",
                  "| figure | SUMO | real | SUMO / real |", "|---|---|---|---|"]
        for name, words in FIGURES:
            vals = [figure(s, name) for s in sims]
            m, r = float(np.mean(vals)), figure(real, name)
            rng = f" [{min(vals):.3f}-{max(vals):.3f}]" if len(vals) > 1 else ""
            ratio = f"{m / r:.2f}" if np.isfinite(r) and r != 0 and np.isfinite(m) else "-"
            lines.append(f"| {words} | {m:.3f}{rng} | {r:.3f} | {ratio} |")
        plot_behaviour(loc, per, sims, real, out)
    return lines


def plot_behaviour(location: str, period: str, sims: list, real, out: Path) -> None:
    """``LOC-PERIOD-behaviour.png``: constant-velocity RMSE against horizon, longitudinal and
    lateral, each simulated seed beside the real."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gen.calibration.report import _savefig

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, attr, title in ((axes[0], "cv_lon_rmse_m", "longitudinal"), (axes[1], "cv_lat_rmse_m", "lateral")):
        for i, s in enumerate(sims):
            ax.plot(HORIZONS_S, getattr(s, attr), color="tab:blue", alpha=0.6, label="SUMO" if i == 0 else None)
        ax.plot(HORIZONS_S, getattr(real, attr), color="black", lw=2, label="real")
        ax.set_xlabel("horizon, s")
        ax.set_ylabel("constant-velocity RMSE, m")
        ax.set_title(f"{location} {period}: {title}")
        ax.legend()
    fig.tight_layout()
    _savefig(fig, out / f"{location}-{period}-behaviour.png")
    plt.close(fig)
