"""The simulated run: :class:`RunSpec` says what one run is (site, period or congestion level,
minutes, seed, window, output directory) and :func:`run_one` builds the SUMO scenario, records it
(:func:`gen.sumo_run.record`: the ``sumo`` binary, or libsumo where a replay's control is stepped
from Python), cuts its scenes and writes the run directory (``trajectories.parquet``,
``scenes.npz``, ``meta.json``, optionally ``trajectories.txt``). ``gen-scenes`` (:mod:`gen.cli`),
the study runner and calibration call it.

A run is keyed by everything its output depends on (:meth:`RunSpec.key`): a finished run of the
same key is skipped, so interrupted replications resume; :func:`preflight` tells, before anything
is built, whether ``out`` may be written.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from gen.args import MAX_SIM_S, SEED_MAX
from gen.output import (NoDataError, OutputError, check_replaceable, check_writable, is_complete, read_meta, staged_dir,
                        versions, write_run)
from gen.scenes import WindowConfig, extract_scenes
from sumo_scenarios.keys import content_key
from sumo_scenarios.periods import congestion_settings, resolve_period
from sumo_scenarios.sites import get_site


MAX_REPLICATIONS = 10_000
"""Most runs one ``gen-scenes`` call makes (``--replications``): each is a directory of its own."""

ROW_BYTES = 600
"""Peak memory per recorded row (vehicle and 0.1 s frame) while a run records and windows it, bytes:
the recorder's output, the canonical table and the scenes cut from it (measured: about 560, the
peak resident memory of a 6-minute I-80 run less a 1-minute one, over the rows between them)."""

JAM_SPACING_M = 7.0
"""Front-to-front spacing of a standing queue, m: the most vehicles a lane of the section holds."""


def memory_bytes() -> int | None:
    """This machine's physical memory, bytes (None where it cannot be told)."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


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
    overwrite: bool = False
    """Replace an existing run directory of other settings or kind in ``out`` (never one holding
    files the tools did not write). Not part of :meth:`key`."""
    replay: Path | None = None
    """Folder of the real NGSIM fields whose recorded boundaries the run replays
    (:func:`gen.replay.read_replay`); None: stationary demand and the period's bottleneck."""
    replay_control: str | None = None
    """How the replay imposes the speed at the section's end (one of
    :data:`sumo_scenarios.replay.CONTROLS`); None: the :class:`~sumo_scenarios.replay.Replay` default."""
    observation_noise: str | None = None
    """A model of :data:`gen.ngsim.noise.NOISE_MODELS` whose noise is added to the recorded
    positions before they are windowed and written (seeded by the run's seed); None: as simulated."""

    def noise(self):
        """The :class:`gen.ngsim.noise.ObservationNoise` of ``observation_noise`` (None without)."""
        if self.observation_noise is None:
            return None
        from gen.ngsim.noise import NOISE_MODELS

        return NOISE_MODELS[self.observation_noise]

    def settings(self):
        if self.congestion is not None:
            s = congestion_settings(self.location, self.congestion)
        else:
            s = resolve_period(self.location, self.period)
        if self.replay is not None:
            from sumo_scenarios.replay import replay_settings

            s = replay_settings(s, get_site(self.location))
        return s if self.warmup_s is None else dataclasses.replace(s, warmup_s=self.warmup_s)

    def replayed(self):
        """The :class:`sumo_scenarios.replay.Replay` the run replays (None without ``replay``)."""
        if self.replay is None:
            return None
        from gen.replay import read_replay

        r = read_replay(self.replay, self.location, self.settings().period)
        return r if self.replay_control is None else dataclasses.replace(r, control=self.replay_control)

    def key(self) -> str:
        from sumo_scenarios.build import NETWORK_VERSION

        what = {"settings": self.settings().to_dict(), "minutes": self.minutes, "seed": self.seed,
                "site": repr(get_site(self.location)), "network": NETWORK_VERSION,
                "window": asdict(self.window), "ngsim_txt": self.ngsim_txt, "versions": versions()}
        if self.replay is not None:  # the series replayed, not the folder they were read from
            what["replay"] = self.replayed().digest()
        if self.observation_noise is not None:  # only where added, so the runs without keep their keys
            what["observation_noise"] = self.noise().record()
        return content_key(what)

    def validate(self) -> None:
        """``ValueError`` naming the argument where the run cannot be made: unknown site or
        period, a time that is not finite or out of range, a seed SUMO cannot take, a recording
        shorter than one scene window. Costs milliseconds: nothing is built or run."""
        get_site(self.location)
        settings = self.settings()
        if not (math.isfinite(self.minutes) and 0 < self.minutes <= MAX_SIM_S / 60):
            raise ValueError(f"--minutes must be in (0, {MAX_SIM_S / 60:g}] (24 h), got {self.minutes}")
        if not (math.isfinite(settings.warmup_s) and 0 <= settings.warmup_s <= MAX_SIM_S):
            raise ValueError(f"--warmup-s must be in [0, {MAX_SIM_S:g}] s, got {settings.warmup_s}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or not 0 <= self.seed <= SEED_MAX:
            raise ValueError(f"--seed must be a whole number in [0, {SEED_MAX}] (SUMO's 32-bit seed), got {self.seed}")
        if self.observation_noise is not None:
            from gen.ngsim.noise import NOISE_MODELS

            if self.observation_noise not in NOISE_MODELS:
                raise ValueError(f"--observation-noise {self.observation_noise!r}: not one of {', '.join(NOISE_MODELS)}")
        if self.replay is not None:
            self._validate_replay()
        elif self.replay_control is not None:
            raise ValueError("--replay-control: is read only with --replay")
        self._validate_size()
        span_s = self.window.history_s + self.window.future_s
        if self.minutes * 60 < span_s:
            raise ValueError(f"--minutes {self.minutes:g}: {self.minutes * 60:g} s of recording is shorter than one scene "
                             f"window ({self.window.history_s:g} s history + {self.window.future_s:g} s future): "
                             f"no scene could be cut; give at least --minutes {math.ceil(span_s / 60 * 1000) / 1000:g}")

    def recording_bytes(self) -> float:
        """The most memory the run's recording can take: ``--minutes`` times the vehicles the
        section holds when jammed (every lane full at :data:`JAM_SPACING_M`), at 10 Hz, times
        :data:`ROW_BYTES`."""
        site = get_site(self.location)
        lanes = max(len(seg.lanes) for seg in site.segments)
        vehicles = lanes * site.section_length_m / JAM_SPACING_M
        return self.minutes * 600 * vehicles * ROW_BYTES

    def _validate_size(self) -> None:
        mem = memory_bytes()
        need = self.recording_bytes()
        if mem is not None and need > mem:
            most = self.minutes * mem / need
            raise ValueError(f"--minutes {self.minutes:g}: a jammed section recorded that long may take "
                             f"{need / 2**30:.0f} GiB, more than this machine's {mem / 2**30:.0f} GiB; "
                             f"record at most --minutes {math.floor(most):g} per run (use --replications for more)")

    def _validate_replay(self) -> None:
        from gen.traffic.macro import macro_files

        from sumo_scenarios.replay import CONTROLS

        if self.congestion is not None:
            raise ValueError("--replay replays a recorded period (--period); it does not take --congestion")
        if self.replay_control is not None and self.replay_control not in CONTROLS:
            raise ValueError(f"--replay-control {self.replay_control!r}: not one of {', '.join(CONTROLS)}")
        period = self.settings().period
        d = Path(self.replay)
        if not d.is_dir():
            raise ValueError(f"--macro {d}: not a folder")
        missing = [f for f in macro_files(self.location, period)[:3] if not (d / f).is_file()]
        if missing:
            raise ValueError(f"--macro {d}: lacks {', '.join(missing)} ({self.location}:{period})")
        try:
            dur = self.replayed().duration_s
        except (OSError, ValueError) as e:
            raise ValueError(f"--macro {d}: the fields of {self.location}:{period} cannot be read "
                             f"({type(e).__name__}: {e})") from None
        if self.minutes * 60 > dur + 1e-9:
            raise ValueError(f"--minutes {self.minutes:g}: a replay records at most the {dur / 60:g} recorded minutes")

    def request(self) -> dict:
        """What the run's output depends on, as the command gives it (compared with
        :meth:`recorded` to tell a rerun of the same run from another run in the same ``out``)."""
        s = self.settings()
        return {"location": self.location, "period": s.period, "congestion": self.congestion, "minutes": self.minutes,
                "seed": self.seed, "warmup_s": s.warmup_s, "window": asdict(self.window), "ngsim_txt": self.ngsim_txt,
                "replay": self.replay is not None, "replay_control": self.control(),
                "observation_noise": self.observation_noise}

    def control(self) -> str | None:
        """The replay's end-speed control (None without ``replay``)."""
        from sumo_scenarios.replay import CONTROLS

        return None if self.replay is None else (self.replay_control or CONTROLS[0])

    @staticmethod
    def recorded(meta: dict) -> dict:
        """:meth:`request` of the run a ``meta.json`` describes."""
        period = meta.get("period")
        return {"location": meta.get("location"), "period": period,
                "congestion": meta.get("congestion") if str(period).startswith("congestion-") else None,
                "minutes": meta.get("minutes"), "seed": meta.get("seed"), "warmup_s": meta.get("warmup_s"),
                "window": meta.get("window"), "ngsim_txt": "trajectories.txt" in (meta.get("files") or []),
                "replay": bool(meta.get("replay")),
                "replay_control": meta["replay"].get("control") if isinstance(meta.get("replay"), dict) else None,
                "observation_noise": meta["observation_noise"].get("name") if isinstance(meta.get("observation_noise"), dict)
                else None}


def replay_suffix(control: str | None) -> str:
    """The part of a replay's default run directory name after the period: ``-replay``, and the
    control where it is not the default (``-replay-sign``)."""
    from sumo_scenarios.replay import CONTROLS

    return "-replay" + ("" if control in (None, CONTROLS[0]) else f"-{control}")


def preflight(spec: RunSpec, flag: str = "--out") -> dict | None:
    """The meta of the finished identical run in ``spec.out`` (to skip: same key, and complete,
    every recorded file present with its hash, :func:`gen.output.is_complete`), or None when the
    run is to be made; :class:`OutputError` (naming ``flag``) when ``spec.out`` may not be written
    (see :func:`gen.output.check_replaceable`)."""
    try:
        meta = read_meta(spec.out)
    except OutputError:
        meta = None
    if (meta is not None and meta.get("source") == "sumo" and meta.get("key") == spec.key()
            and is_complete(spec.out, meta)):
        return meta
    check_writable(spec.out, flag)
    check_replaceable(spec.out, "sumo", spec.request(), RunSpec.recorded, spec.overwrite, flag)
    return None


def run_one(spec: RunSpec) -> dict:
    """Simulate, record, window and write one run; returns its meta. A finished run of the same
    key in ``spec.out`` is returned as it is; :class:`NoDataError` where the run records no
    vehicle or no complete window (nothing is written)."""
    from gen.ngsim.write import write_raw
    from gen.sumo_run import record
    from sumo_scenarios.build import build_scenario

    spec.validate()
    done = preflight(spec)
    if done is not None:
        print(f"{spec.out}: already complete, skipped", file=sys.stderr)
        return done
    settings = spec.settings()
    key = spec.key()
    site = get_site(spec.location)
    t0 = time.perf_counter()

    def still_replaceable() -> None:  # a user's file may have been put there while the run was made
        check_replaceable(spec.out, "sumo", spec.request(), RunSpec.recorded, spec.overwrite)

    with staged_dir(spec.out, guard=still_replaceable) as tmp:
        replay = spec.replayed()
        scenario = build_scenario(site, settings, spec.seed, spec.minutes, tmp / "scenario", replay)
        table, stats = record(scenario, progress=spec.progress)
        noise = spec.noise()
        if noise is not None and len(table):
            from gen.ngsim.noise import add_noise

            table = add_noise(table, noise, spec.seed)
        if len(table) == 0:
            raise NoDataError(f"{spec.out}: no vehicle entered the section in {spec.minutes:g} min after a "
                              f"{settings.warmup_s:g} s warm-up; nothing written (record longer: --minutes, --warmup-s)")
        scenes = extract_scenes(table, spec.window, source="sumo", seed=spec.seed, congestion=settings.congestion)
        if len(scenes) == 0:
            raise NoDataError(f"{spec.out}: {table['vehicle_id'].nunique()} vehicles but no complete "
                              f"{spec.window.history_s + spec.window.future_s:g} s scene window in {spec.minutes:g} min; "
                              f"nothing written (record longer: --minutes)")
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
            **({"replay": {"macro": str(spec.replay), **replay.to_dict(),
                           **({"sign_shown": stats.sign_shown} if stats.sign_shown else {})}}
               if replay is not None else {}),
            **({"observation_noise": {"name": spec.observation_noise, **noise.record(), "seed": spec.seed,
                                      "added_to": "local_x_m and local_y_m of trajectories.parquet (and so the scenes); "
                                                  "speed, acceleration and headways as simulated"}}
               if noise is not None else {}),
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
        if spec.ngsim_txt:  # before the meta, which records every file
            write_raw(table, tmp / "trajectories.txt")
        write_run(tmp, table, scenes, meta)
    c = meta["counts"]
    print(
        f"{spec.out}: {c['vehicles']} vehicles, {c['rows']} rows, {c['scenes']} scenes, "
        f"{c['teleports']} teleports, {c['collisions']} collisions ({time.perf_counter() - t0:.1f} s)",
        file=sys.stderr,
    )
    return meta
