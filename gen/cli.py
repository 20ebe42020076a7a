"""``gen-scenes``: run a calibrated SUMO period and write trajectories and scenes (the ``sumo``
binary runs it; libsumo steps a replay whose end-speed control is applied from Python).

    gen-scenes [--location i80|us101] [--period P | --congestion LEVEL] [--minutes M] [--seed S]
               [--replications R] [--workers W] [--executor local|ray[:ADDRESS]] [--ngsim-txt] [--out DIR]
               [--overwrite] [--replay --macro DIR [--replay-control track|sign|vehicles]]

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
``-replay-vehicles-`` with those ``--replay-control`` values).

``--workers`` runs replications in parallel processes; ``--executor ray[:ADDRESS]`` runs each as a
Ray task (:mod:`gen.executor`, ``docs/executors.md``); the files are the same bytes either way.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from gen.args import MAX_SIM_S, SEED_MAX, Parser, UsageError, guarded, integer, real, seed
from gen.executor import add_executor_args, executor_from_args, map_units
from gen.memory import configure_memory
from gen.output import clean_stale
from gen.scenes import WindowConfig
from gen.simulate import MAX_REPLICATIONS, RunSpec, preflight, replay_suffix, run_one
from sumo_scenarios.periods import congestion_settings, resolve_period
from sumo_scenarios.replay import CONTROLS
from sumo_scenarios.sites import SITES, get_site

def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="gen-scenes", description=__doc__.split("\n\n")[0])
    p.add_argument("--location", default="i80", help=f"site: {', '.join(sorted(SITES))} (default %(default)s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--period", default=None,
                   help="NGSIM period (e.g. 0500-0515) or alias congested/uncongested (default congested)")
    g.add_argument("--congestion", type=real(), default=None, metavar="LEVEL",
                   help="congestion level in [0, 1] (0 free flow, 1 jam) instead of a recorded period (default: none)")
    p.add_argument("--minutes", type=real(0, MAX_SIM_S / 60, above=True), default=15.0,
                   help="recorded minutes after warm-up, > 0 and at most 1440 (24 h); at least one scene window "
                        "(8 s at the defaults) (default %(default)g)")
    p.add_argument("--warmup-s", type=real(0, MAX_SIM_S), default=None, metavar="SECONDS",
                   help="simulated seconds before recording, 0 to 86400 (default: the period's, 300)")
    p.add_argument("--seed", type=seed, default=0, help=f"first SUMO seed, 0 to {SEED_MAX} (default %(default)s)")
    p.add_argument("--replications", type=integer(1, MAX_REPLICATIONS), default=1, metavar="R",
                   help=f"independent runs with seeds seed..seed+R-1, 1 to {MAX_REPLICATIONS} (default %(default)s)")
    add_executor_args(p, 1, "replications")
    p.add_argument("--ngsim-txt", action="store_true",
                   help="also write trajectories.txt in NGSIM's raw 18-column format, feet (default: off)")
    p.add_argument("--stride-s", type=real(0, above=True), default=WindowConfig.stride_s, metavar="SECONDS",
                   help="seconds between scene current frames, > 0 (default %(default)g)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default data/sumo/<location>-<period>-s<seed>); with replications, "
                        "one sub-directory per seed")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing run directory of other settings, or a gen-ngsim run (default: off, "
                        "refused); a directory holding files the tools did not write is never replaced")
    p.add_argument("--no-progress", action="store_true", help="do not show progress bars (default: shown with one worker)")
    p.add_argument("--replay", action="store_true",
                   help="replay the recorded period: entries per minute upstream and at the ramps, the speed at the "
                        "section's end every 5 s, read from the real fields in --macro (default: off, stationary demand)")
    p.add_argument("--macro", type=Path, default=None, metavar="DIR",
                   help="folder of the real NGSIM_*_Data.txt.gz fields that --replay reads (default: none)")
    p.add_argument("--replay-control", choices=CONTROLS, default=None,
                   help="how --replay imposes the speed at the section's end: track (a sign on the stretch "
                        "downstream that follows the replayed speed by what the vehicles there drive), sign (a "
                        "sign showing the replayed speed, which plain sumo also runs), vehicles (each vehicle "
                        f"there set to it) (default {CONTROLS[0]})")
    return p


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    get_site(args.location)
    if args.replay and args.congestion is not None:
        raise UsageError("argument --replay: replays a recorded period (--period), not a --congestion level")
    if args.replay and args.macro is None:
        raise UsageError("argument --replay: needs --macro DIR, the folder of the real NGSIM_*_Data.txt.gz fields")
    if args.macro is not None and not args.replay:
        raise UsageError("argument --macro: is read only with --replay")
    if args.replay_control is not None and not args.replay:
        raise UsageError("argument --replay-control: is read only with --replay")
    if args.congestion is not None:
        settings = congestion_settings(args.location, args.congestion)
    else:
        settings = resolve_period(args.location, args.period or "congested")
    if args.seed + args.replications - 1 > SEED_MAX:
        raise UsageError(f"argument --replications: seeds {args.seed}..{args.seed + args.replications - 1} "
                         f"pass SUMO's largest seed {SEED_MAX}")
    window = WindowConfig(stride_s=args.stride_s)
    executor = executor_from_args(args, 1)
    bars = not args.no_progress and executor.kind == "local" and executor.workers == 1
    seeds = list(range(args.seed, args.seed + args.replications))
    name = f"{args.location}-{settings.period}" + (replay_suffix(args.replay_control) if args.replay else "")
    if args.out is None:
        outs = [Path("data/sumo") / f"{name}-s{s}" for s in seeds]
    elif len(seeds) == 1:
        outs = [args.out]
    else:
        outs = [args.out / f"{name}-s{s}" for s in seeds]
    specs = [
        RunSpec(args.location, None if args.congestion is not None else (args.period or "congested"),
                args.congestion, args.minutes, s, o, args.ngsim_txt, window,
                progress=bars, warmup_s=args.warmup_s, overwrite=args.overwrite,
                replay=args.macro if args.replay else None, replay_control=args.replay_control)
        for s, o in zip(seeds, outs)
    ]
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
