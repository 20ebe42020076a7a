"""``gen-scenes``: run a calibrated SUMO period with libsumo and write trajectories and scenes.

    gen-scenes [--location i80|us101] [--period P | --congestion LEVEL] [--minutes M] [--seed S]
               [--replications R] [--workers W] [--ngsim-txt] [--out DIR]

Writes ``trajectories.parquet`` (the canonical table), ``scenes.npz`` (load with
``gen.load_scenes``), ``meta.json`` and, with ``--ngsim-txt``, ``trajectories.txt`` in NGSIM's raw
format, into ``data/sumo/<location>-<period>-s<seed>/`` by default. A finished run directory with
the same settings is skipped, so an interrupted ``--replications`` run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import multiprocessing as mp
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from gen.output import OutputError, check_writable, read_meta, staged_dir, versions, write_run
from gen.scenes import WindowConfig, extract_scenes
from sumo_scenarios.periods import congestion_settings, resolve_period
from sumo_scenarios.sites import SITES, get_site


@dataclass(frozen=True)
class RunSpec:
    """One simulated run."""

    location: str
    period: str | None
    congestion: float | None
    minutes: float
    seed: int
    out: Path
    ngsim_txt: bool = False
    window: WindowConfig = WindowConfig()
    progress: bool = True
    warmup_s: float | None = None

    def settings(self):
        if self.congestion is not None:
            s = congestion_settings(self.location, self.congestion)
        else:
            s = resolve_period(self.location, self.period)
        return s if self.warmup_s is None else dataclasses.replace(s, warmup_s=self.warmup_s)

    def key(self) -> str:
        from sumo_scenarios.build import NETWORK_VERSION

        blob = json.dumps({"settings": self.settings().to_dict(), "minutes": self.minutes, "seed": self.seed,
                           "site": repr(get_site(self.location)), "network": NETWORK_VERSION,
                           "window": asdict(self.window), "ngsim_txt": self.ngsim_txt, "versions": versions()},
                          sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run_one(spec: RunSpec) -> dict:
    """Simulate, record, window and write one run; returns its meta."""
    from gen.ngsim import write_raw
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario

    settings = spec.settings()
    key = spec.key()
    meta = read_meta(spec.out)
    if meta is not None and meta.get("key") == key:
        print(f"{spec.out}: already complete, skipped", file=sys.stderr)
        return meta
    if spec.out.exists() and any(spec.out.iterdir()) and meta is None:
        raise OutputError(f"--out {spec.out}: exists and is not a gen-scenes run directory")
    site = get_site(spec.location)
    t0 = time.perf_counter()
    with staged_dir(spec.out) as tmp:
        scenario = build_scenario(site, settings, spec.seed, spec.minutes, tmp / "scenario")
        table, stats = record(scenario, progress=spec.progress)
        scenes = extract_scenes(table, spec.window, source="sumo", seed=spec.seed, congestion=settings.congestion)
        meta = {
            "key": key,
            "source": "sumo",
            "simulated": True,
            "location": spec.location,
            "period": settings.period,
            "period_label": settings.label,
            "congestion": settings.congestion,
            "seed": spec.seed,
            "minutes": spec.minutes,
            "warmup_s": settings.warmup_s,
            "step_length_s": 0.1,
            "sumo_config": "scenario/site.sumocfg",
            "settings": settings.to_dict(),
            "window": asdict(spec.window),
            "versions": versions(),
            "counts": {
                "vehicles": int(table["vehicle_id"].nunique()),
                "rows": int(len(table)),
                "scenes": int(len(scenes)),
                "flagged_vehicles": int(table.loc[table["flagged"], "vehicle_id"].nunique()),
                **stats.to_dict(),
            },
            "files": ["trajectories.parquet", "scenes.npz", "meta.json"] + (["trajectories.txt"] if spec.ngsim_txt else []),
        }
        write_run(tmp, table, scenes, meta)
        if spec.ngsim_txt:
            write_raw(table, tmp / "trajectories.txt")
    c = meta["counts"]
    print(
        f"{spec.out}: {c['vehicles']} vehicles, {c['rows']} rows, {c['scenes']} scenes, "
        f"{c['teleports']} teleports, {c['collisions']} collisions ({time.perf_counter() - t0:.1f} s)",
        file=sys.stderr,
    )
    return meta


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gen-scenes", description=__doc__.split("\n\n")[0])
    p.add_argument("--location", default="i80", help=f"site: {', '.join(sorted(SITES))} (default i80)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--period", default=None, help="NGSIM period (e.g. 0500-0515) or alias congested/uncongested (default congested)")
    g.add_argument("--congestion", type=float, default=None, help="congestion level in [0, 1] instead of a recorded period")
    p.add_argument("--minutes", type=float, default=15.0, help="recorded minutes after warm-up (default 15)")
    p.add_argument("--warmup-s", type=float, default=None, help="simulated seconds before recording (default: the period's, 300)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--replications", type=int, default=1, help="independent seeds seed..seed+R-1 (default 1)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes for replications (default 1)")
    p.add_argument("--ngsim-txt", action="store_true", help="also write trajectories.txt in NGSIM's raw 18-column format (feet)")
    p.add_argument("--stride-s", type=float, default=WindowConfig.stride_s, help="seconds between scene current frames (default 8)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default data/sumo/<location>-<period>-s<seed>); with replications, one sub-directory per seed")
    p.add_argument("--no-progress", action="store_true", help="do not show progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        get_site(args.location)
        if args.congestion is not None:
            settings = congestion_settings(args.location, args.congestion)
        else:
            settings = resolve_period(args.location, args.period or "congested")
        if not args.minutes > 0:
            raise ValueError(f"--minutes must be > 0, got {args.minutes}")
        if args.warmup_s is not None and args.warmup_s < 0:
            raise ValueError(f"--warmup-s must be >= 0, got {args.warmup_s}")
        if args.replications < 1:
            raise ValueError(f"--replications must be >= 1, got {args.replications}")
        if args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        window = WindowConfig(stride_s=args.stride_s)
        seeds = list(range(args.seed, args.seed + args.replications))
        name = f"{args.location}-{settings.period}"
        if args.out is None:
            outs = [Path("data/sumo") / f"{name}-s{s}" for s in seeds]
        elif len(seeds) == 1:
            outs = [args.out]
        else:
            outs = [args.out / f"{name}-s{s}" for s in seeds]
        for o in outs:
            check_writable(o)
    except (ValueError, OutputError) as e:
        parser.exit(2, f"gen-scenes: error: {e}\n")
    specs = [
        RunSpec(args.location, None if args.congestion is not None else (args.period or "congested"),
                args.congestion, args.minutes, s, o, args.ngsim_txt, window,
                progress=not args.no_progress and args.workers == 1, warmup_s=args.warmup_s)
        for s, o in zip(seeds, outs)
    ]
    try:
        if args.workers == 1 or len(specs) == 1:
            for spec in specs:
                run_one(spec)
        else:
            ctx = mp.get_context("spawn")  # libsumo holds one simulation per process
            with ctx.Pool(min(args.workers, len(specs))) as pool:
                for _ in pool.imap_unordered(run_one, specs):
                    pass
    except (OutputError, RuntimeError, OSError) as e:
        print(f"gen-scenes: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
