"""``gen-scenes``: run a calibrated SUMO period and write trajectories and scenes (the ``sumo``
binary runs it; libsumo steps a replay whose end-speed control is applied from Python).

    gen-scenes [--location i80|us101] [--period P | --congestion LEVEL] [--minutes M] [--seed S]
               [--replications R] [--workers W] [--executor local|ray[:ADDRESS]] [--ngsim-txt] [--out DIR]
               [--overwrite] [--replay --macro DIR [--replay-control track|sign|vehicles]]
               [--observation-noise ngsim]

Writes ``trajectories.parquet`` (the canonical table), ``scenes.npz`` (load with
``gen.load_scenes``), ``meta.json`` and, with ``--ngsim-txt``, ``trajectories.txt`` in NGSIM's raw
format, into ``data/sumo/<location>-<period>-s<seed>/`` by default. A finished run directory with
the same settings is skipped, so an interrupted ``--replications`` run resumes where it stopped;
one of the same settings made by other versions is replaced. Any other existing directory is
left alone with an error (``--overwrite`` replaces a run of other settings, or a ``gen-ngsim``
run); a directory holding files the tools did not write is never replaced. Every argument is
checked before the simulation starts; a run that records no vehicle or no complete scene window
writes nothing and exits 2. ``--replay --macro DIR`` drives the period's boundaries with its
recorded quarter-hour read from the real fields in DIR (:mod:`gen.replay`), into
``data/sumo/<location>-<period>-replay-s<seed>/`` by default (``-replay-sign-``,
``-replay-vehicles-`` with those ``--replay-control`` values). ``--observation-noise ngsim`` adds
NGSIM's measured tracking noise to the recorded positions before they are windowed and written
(:mod:`gen.ngsim.noise`; recorded in ``meta.json``, part of the run's key), into
``data/sumo/<location>-<period>-noise-ngsim-s<seed>/`` by default.

``--workers`` runs replications in parallel processes; ``--executor ray[:ADDRESS]`` runs each as a
Ray task (:mod:`gen.executor`, ``docs/executors.md``); the files are the same bytes either way.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

from gen.args import (MAX_SIM_S, SEED_MAX, Opt, Parser, UsageError, add_config_args, config_from_args, guarded, integer,
                      real, seed)
from gen.executor import map_units
from gen.executor_args import add_executor_args, executor_from_args
from gen.memory import configure_memory
from gen.ngsim.noise import NOISE_MODELS
from gen.output import clean_stale
from gen.scenes import WindowConfig
from gen.simulate import MAX_REPLICATIONS, RunSpec, preflight, replay_suffix, run_one
from sumo_scenarios.periods import congestion_settings, resolve_period
from sumo_scenarios.replay import CONTROLS
from sumo_scenarios.sites import get_site


@dataclass(frozen=True)
class ScenesConfig:
    """The options of ``gen-scenes`` (besides ``--executor`` and ``--workers``)."""

    location: str = "i80"
    """Site: i80 or us101."""
    period: str | None = None
    """NGSIM period (e.g. 0500-0515) or alias congested/uncongested."""
    congestion: float | None = None
    """Congestion level in [0, 1] (0 free flow, 1 jam) instead of a recorded period."""
    minutes: float = 15.0
    """Recorded minutes after warm-up, > 0 and at most 1440 (24 h); at least one scene window (8 s
    at the defaults)."""
    warmup_s: float | None = None
    """Simulated seconds before recording, 0 to 86400."""
    seed: int = 0
    """First SUMO seed, 0 to 2147483647."""
    replications: int = 1
    """Independent runs with seeds seed..seed+R-1, 1 to 10000 (gen.simulate.MAX_REPLICATIONS)."""
    ngsim_txt: bool = False
    """Also write trajectories.txt in NGSIM's raw 18-column format, feet."""
    observation_noise: str | None = None
    """Add measured observation noise to the recorded positions: ngsim (NGSIM's video-tracking
    noise, gen.ngsim.noise; recorded in meta.json; default: positions as simulated)."""
    stride_s: float = WindowConfig.stride_s
    """Seconds between scene current frames, > 0."""
    out: Path | None = None
    """Output directory; with replications, one sub-directory per seed."""
    overwrite: bool = False
    """Replace an existing run directory of other settings, or a gen-ngsim run (default: refused); a
    directory holding files the tools did not write is never replaced."""
    no_progress: bool = False
    """Do not show progress bars (display only; shown by default with one worker)."""
    replay: bool = False
    """Replay the recorded period: entries per minute upstream and at the ramps, the speed at the
    section's end every 5 s, read from the real fields in --macro (default: stationary demand)."""
    macro: Path | None = None
    """Folder of the real NGSIM_*_Data.txt.gz fields that --replay reads."""
    replay_control: str | None = None
    """How --replay imposes the speed at the section's end: track (a sign on the stretch downstream
    that follows the replayed speed by what the vehicles there drive), sign (a sign showing the
    replayed speed, which plain sumo also runs), vehicles (each vehicle there set to it)."""


OPTIONS = {
    "period": Opt(group="period", show_default="congested"),
    "congestion": Opt(type=real(), group="period", extra={"metavar": "LEVEL"}, show_default="none"),
    "minutes": Opt(type=real(0, MAX_SIM_S / 60, above=True)),
    "warmup_s": Opt(type=real(0, MAX_SIM_S), extra={"metavar": "SECONDS"}, show_default="the period's, 300"),
    "seed": Opt(type=seed),
    "replications": Opt(type=integer(1, MAX_REPLICATIONS), extra={"metavar": "R"}),
    "stride_s": Opt(type=real(0, above=True), extra={"metavar": "SECONDS"}),
    "out": Opt(type=Path, extra={"metavar": "DIR"}, show_default="data/sumo/<location>-<period>-s<seed>"),
    "macro": Opt(type=Path, extra={"metavar": "DIR"}, show_default="none"),
    "replay_control": Opt(extra={"choices": CONTROLS}, show_default=CONTROLS[0]),
    "observation_noise": Opt(extra={"choices": sorted(NOISE_MODELS)}, show_default="none"),
}
"""How :class:`ScenesConfig`'s fields are parsed; names, defaults and help come from it."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="gen-scenes", description=__doc__.split("\n\n")[0])
    add_config_args(p, ScenesConfig, OPTIONS)
    add_executor_args(p, 1, "replications")
    return p


def _check(c: ScenesConfig) -> None:
    """The options that only go together, and the seeds in SUMO's range."""
    get_site(c.location)
    if c.replay and c.congestion is not None:
        raise UsageError("argument --replay: replays a recorded period (--period), not a --congestion level")
    if c.replay and c.macro is None:
        raise UsageError("argument --replay: needs --macro DIR, the folder of the real NGSIM_*_Data.txt.gz fields")
    if c.macro is not None and not c.replay:
        raise UsageError("argument --macro: is read only with --replay")
    if c.replay_control is not None and not c.replay:
        raise UsageError("argument --replay-control: is read only with --replay")


def run_specs(c: ScenesConfig, progress: bool) -> tuple[list[RunSpec], list[Path]]:
    """One :class:`RunSpec` per replication and its output directory."""
    if c.congestion is not None:
        settings = congestion_settings(c.location, c.congestion)
    else:
        settings = resolve_period(c.location, c.period or "congested")
    if c.seed + c.replications - 1 > SEED_MAX:
        raise UsageError(f"argument --replications: seeds {c.seed}..{c.seed + c.replications - 1} "
                         f"pass SUMO's largest seed {SEED_MAX}")
    window = WindowConfig(stride_s=c.stride_s)
    seeds = list(range(c.seed, c.seed + c.replications))
    name = (f"{c.location}-{settings.period}" + (replay_suffix(c.replay_control) if c.replay else "")
            + (f"-noise-{c.observation_noise}" if c.observation_noise else ""))
    if c.out is None:
        outs = [Path("data/sumo") / f"{name}-s{s}" for s in seeds]
    elif len(seeds) == 1:
        outs = [c.out]
    else:
        outs = [c.out / f"{name}-s{s}" for s in seeds]
    specs = [
        RunSpec(c.location, None if c.congestion is not None else (c.period or "congested"),
                c.congestion, c.minutes, s, o, c.ngsim_txt, window,
                progress=progress, warmup_s=c.warmup_s, overwrite=c.overwrite,
                replay=c.macro if c.replay else None, replay_control=c.replay_control,
                observation_noise=c.observation_noise)
        for s, o in zip(seeds, outs)
    ]
    return specs, outs


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    c = config_from_args(ScenesConfig, args)
    _check(c)
    executor = executor_from_args(args, 1)
    bars = not c.no_progress and executor.kind == "local" and executor.workers == 1
    specs, outs = run_specs(c, bars)
    for spec in specs:  # every run checked before the first starts
        spec.validate()
        preflight(spec)
    if executor.kind == "local" and (executor.workers == 1 or len(specs) == 1):
        for spec in specs:
            run_one(spec)
        return 0
    if executor.kind == "ray":  # the tasks write in place, under the same absolute paths on every node
        specs = [dataclasses.replace(s, out=s.out.absolute(), replay=s.replay and Path(s.replay).absolute())
                 for s in specs]
    try:  # one process or task per seed (libsumo, where a control is stepped, holds one simulation per process)
        map_units(executor, run_one, specs, outputs=specs[0].out.parent)
    except BaseException:
        for o in outs:  # the stopped workers' temporary directories
            clean_stale(o)
        raise
    return 0


def main(argv: list[str] | None = None) -> int:
    configure_memory()
    return guarded("gen-scenes", lambda: _main(argv), (RuntimeError,))


if __name__ == "__main__":
    raise SystemExit(main())
