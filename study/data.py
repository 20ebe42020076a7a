"""The study's data: its source and target domains loaded (simulated runs of ``gen-scenes``, or the
user's NGSIM files through :func:`gen.ngsim.run.read_run`), split leak-free (:mod:`study.splits`),
capped by the preset, the augmentation runs, the leak check, and the content digests that key the
cells (:mod:`study.cells`). Simulated runs and real-data windows are cached under names keyed by
their settings and inputs (:func:`sumo_scenarios.keys.content_key`).

Every vehicle with a complete window is the ego of its own scene; losses and scores are on egos,
so each (vehicle, window) is trained and scored once, with its neighbours as context.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from gen.ngsim.run import NgsimRequest, NoPeriodRowsError, read_run
from gen.scenes import Scenes, WindowConfig, load_scenes
from study.catalogue import (AUGMENT_SEED, NOISE_MODEL, PRESETS, PROTOCOL_VERSION, SIM_SEEDS, SIMULATED, STUDIES, TEST_FRACTION, Domain,
                             Preset, StudyConfig)
from study.splits import (DomainSplit, duplicate_share, leak_share, seen_positions, seen_vehicle_frames, time_blocks,
                          vehicle_keys)
from sumo_scenarios.keys import bytes_key, content_key, files_key


@dataclass
class StudyData:
    """The study's split domains and where they came from."""

    source: DomainSplit
    target: DomainSplit
    augment: Scenes | None
    """Simulated augmentation scenes (training only), or None."""
    augment_label: str = ""
    leaks: dict = field(default_factory=dict)
    """Test set -> :func:`study.splits.leak_share` against every training and validation scene."""
    noisy_source: Scenes | None = None
    """The simulated source's training run observed with NGSIM's tracking noise (``--noisy-source``), or None."""

    def thin_keep(self) -> float:
        """The share of source vehicles kept as neighbours in thinned-source+target: the target
        training scenes' mean neighbours per scene over the source's (at most 1)."""
        def neighbours(sc: Scenes) -> float:
            return float((sc.agent_id[:, 1:] > 0).sum(1).mean()) if len(sc) else 0.0

        src = neighbours(self.source.train)
        return 1.0 if src <= 0 else min(1.0, neighbours(self.target.train) / src)


def scenes_digest(sc: Scenes | None) -> str:
    """Content key of scenes (what a cell's result depends on)."""
    return bytes_key(_scenes_bytes(sc))


def _scenes_bytes(sc: Scenes | None):
    if sc is not None:
        for f in sorted(fields(sc), key=lambda f: f.name):
            v = np.asarray(getattr(sc, f.name))
            yield f.name.encode()
            yield np.ascontiguousarray(v.astype("U24") if v.dtype.kind == "U" else v).tobytes()
        yield f"{sc.history}/{sc.dt_s}".encode()


def file_digest(path: Path) -> str:
    """Content key of a file's bytes."""
    return files_key([path])


def data_digests(data: StudyData) -> dict:
    """The digests of the study's scenes a cell's key holds (:func:`study.cells.cell_key`)."""
    return {"source": [scenes_digest(x) for x in (data.source.train, data.source.val, data.source.test)],
            "target": [scenes_digest(x) for x in (data.target.train, data.target.val, data.target.test)],
            "augment": scenes_digest(data.augment),
            **({"noisy_source": scenes_digest(data.noisy_source)} if data.noisy_source is not None else {})}


def _simulated(domain: Domain, preset: Preset, seed: int, cache: Path, congestion: float | None = None,
               noise: str | None = None) -> Scenes:
    """Scenes of one simulated run (cached under a name keyed by its settings), its positions
    observed with the named noise model where ``noise`` is given."""
    from gen.simulate import RunSpec, run_one

    minutes = preset.minutes if congestion is None else preset.augment_minutes
    tag = (f"c{congestion:.2f}" if congestion is not None else "p") + (f"-{noise}" if noise else "")
    key = content_key({"minutes": minutes, "warmup_s": preset.warmup_s, "stride_s": preset.stride_s})
    spec = RunSpec(domain.location, None if congestion is not None else domain.period, congestion, minutes, seed,
                   cache / f"sumo-{domain.key()}-{tag}-s{seed}-{key}", window=WindowConfig(stride_s=preset.stride_s),
                   progress=False, warmup_s=preset.warmup_s, observation_noise=noise)
    run_one(spec)
    return load_scenes(spec.out)


def real_scenes(domain: Domain, paths: list[Path], preset: Preset, cache: Path) -> Scenes:
    """Scenes of a real period from the user's NGSIM files (cached by the files' contents)."""
    key = content_key({"files": [file_digest(p) for p in paths], "d": asdict(domain), "s": preset.stride_s,
                       "window": asdict(WindowConfig(stride_s=preset.stride_s)), "protocol": PROTOCOL_VERSION})
    f = cache / f"ngsim-{domain.key()}-{key}.npz"
    if f.exists():
        return Scenes.load(f)
    try:
        sc = read_run(NgsimRequest(tuple(paths), domain.location, domain.period,
                                   window=WindowConfig(stride_s=preset.stride_s))).scenes
    except NoPeriodRowsError:
        raise ValueError(f"--ngsim files hold no rows of {domain.location} {domain.period}") from None
    if len(sc) == 0:
        raise ValueError(f"--ngsim files hold no complete 8 s window of {domain.location} {domain.period}")
    f.parent.mkdir(parents=True, exist_ok=True)
    sc.save(f)
    return sc


def real_split(role: str, domain: Domain, sc: Scenes, preset: Preset) -> DomainSplit:
    tr, va, te = time_blocks(sc, TEST_FRACTION[role], preset.val_fraction)
    rule = (f"real: contiguous time blocks of the period, the last {TEST_FRACTION[role]:.0%} of its time for testing, "
            f"the last {preset.val_fraction:.0%} of the rest for validation, one 8 s window of guard between blocks")
    return DomainSplit(role, domain.label, "ngsim (real)", rule, sc.subset(tr), sc.subset(va), sc.subset(te))


def preset_text(domain: Domain) -> str:
    """The installed preset a simulated domain's runs are made with, as its fitted parameters
    (``sumo_scenarios/presets.json``; "none" where the period has no preset)."""
    from sumo_scenarios.periods import read_presets

    params = read_presets().get((domain.location, domain.period), {})
    return ", ".join(f"{k} {v:g}" for k, v in sorted(params.items())) or "none"


def fit_text(domain: Domain) -> str:
    """How the installed preset of a simulated domain was fitted, from the installed round log
    (:data:`gen.calibration.install.ROUNDS_FILE`): its last round's objective terms and, where its
    behaviour target measures part of the real rows, which ("" where the log holds no round)."""
    from gen.calibration.install import installed_scoring

    try:
        how = installed_scoring(domain.location, domain.period)
    except (OSError, ValueError, KeyError):
        return ""
    if not how:
        return ""
    text = f"fitted with the terms {', '.join(how['terms'] or ['(not recorded)'])}"
    if how.get("behaviour_rows"):
        text += f" against the real behaviour rows of {how['behaviour_rows']}"
    return text


def _sim_split(role: str, domain: Domain, preset: Preset, cache: Path) -> DomainSplit:
    a, b, c = SIM_SEEDS[role]
    fit = fit_text(domain)
    rule = (f"simulated: independent SUMO runs, seed {a} for training, {b} for validation, "
            f"{', '.join(map(str, c))} for testing, of the period's preset ({preset_text(domain)}"
            + (f"; {fit}" if fit else "") + ")")
    test = Scenes.concat([_simulated(domain, preset, s, cache) for s in c])
    return DomainSplit(role, domain.label, SIMULATED, rule, _simulated(domain, preset, a, cache),
                       _simulated(domain, preset, b, cache), test)


def _even_index(n: int, most: int) -> np.ndarray:
    """The indices of at most ``most`` (> 0) of ``n`` items, evenly spaced over their order."""
    return np.arange(n) if n <= most else np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))


def evenly(sc: Scenes, most: int) -> Scenes:
    """At most ``most`` of ``sc``'s windows, evenly spaced over its order (0 = all)."""
    if most <= 0 or len(sc) <= most:
        return sc
    return sc.subset(_even_index(len(sc), most))


def evenly_of(parts: list[Scenes], most: int) -> Scenes:
    """``evenly(Scenes.concat(parts), most)``, without building the whole concatenation: at most
    ``most`` windows (0: none) evenly spaced over the parts' windows in order."""
    n = sum(len(p) for p in parts)
    idx = np.zeros(0, np.int64) if most <= 0 else _even_index(n, most)
    starts = np.cumsum([0] + [len(p) for p in parts])
    return Scenes.concat([p.subset(idx[(idx >= a) & (idx < b)] - a) for p, a, b in zip(parts, starts[:-1], starts[1:])])


def cap(split: DomainSplit, preset: Preset) -> DomainSplit:
    """``split`` with the preset's caps on validation and test windows."""
    return replace(split, val=evenly(split.val, preset.val_windows), test=evenly(split.test, preset.test_windows))


def load_domains(cfg: StudyConfig) -> StudyData:
    """The study's source and target domains split leak-free, the augmentation, and the leak check."""
    preset = PRESETS[cfg.preset]
    if cfg.study == "sim-to-real" and not cfg.ngsim:
        raise ValueError("study sim-to-real needs --ngsim PATH (the real US-101 files or the metric subset)")
    cache = cfg.cache or cfg.out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    src_d, tgt_d = STUDIES[cfg.study]
    if cfg.study == "sim-to-real":
        src = _sim_split("source", src_d, preset, cache)
        tgt = real_split("target", tgt_d, real_scenes(tgt_d, cfg.ngsim, preset, cache), preset)
    elif cfg.ngsim:
        src = real_split("source", src_d, real_scenes(src_d, cfg.ngsim, preset, cache), preset)
        tgt = real_split("target", tgt_d, real_scenes(tgt_d, cfg.ngsim, preset, cache), preset)
    else:
        src, tgt = _sim_split("source", src_d, preset, cache), _sim_split("target", tgt_d, preset, cache)
    aug, aug_label = None, ""
    if cfg.augment_levels:
        aug = Scenes.concat([_simulated(src_d, preset, AUGMENT_SEED + i, cache, lv) for i, lv in enumerate(cfg.augment_levels)])
        aug_label = (f"sumo (simulated), {src_d.location} at congestion levels {cfg.augment_levels}, "
                     f"seeds {AUGMENT_SEED}..{AUGMENT_SEED + len(cfg.augment_levels) - 1} (training only, every future labelled)")
        if tgt_d.location == src_d.location:
            from sumo_scenarios.periods import resolve_period

            lv = resolve_period(tgt_d.location, tgt_d.period).congestion
            near = [x for x in cfg.augment_levels if x >= lv - 0.15]
            if near:
                aug_label += (f"; the target period sits at congestion {lv:.2f} of the same site, so levels {near} simulate "
                              "target-like traffic: this setting trains on labelled simulated target-domain data whatever "
                              "--labelled-target says")
    noisy = None
    if cfg.noisy_source:
        if src.provenance != SIMULATED:
            raise ValueError("--noisy-source observes the simulated source with NGSIM's noise: its source must be simulated")
        noisy = _simulated(src_d, preset, SIM_SEEDS["source"][0], cache, noise=NOISE_MODEL)
    src, tgt = cap(src, preset), cap(tgt, preset)
    for d in (src, tgt):
        for part in ("train", "val", "test"):
            if len(getattr(d, part)) == 0:
                raise ValueError(f"the {d.role} domain ({d.label}, {d.provenance}) has no {part} scenes: "
                                 "give longer recordings or more simulated minutes")
    seen = [src.train, src.val, tgt.train, tgt.val, aug, noisy]
    leaks = {}
    positions, vehicles = seen_positions(seen), seen_vehicle_frames(seen)  # once for both test sets
    for name, test in (("source_test", src.test), ("target_test", tgt.test)):
        leaks[name] = {**leak_share(test, seen_vehicles=vehicles), "duplicated_windows": duplicate_share(test, seen_keys=positions)}
        if leaks[name]["windows"] > 0 or leaks[name]["duplicated_windows"] > 0:
            raise RuntimeError(f"the {name} split leaks: {leaks[name]['windows']:.1%} of its windows are seen in training or "
                               f"validation, {leaks[name]['duplicated_windows']:.1%} duplicate a seen trajectory")
    return StudyData(src, tgt, aug, aug_label, leaks, noisy)


def split_summary(s: DomainSplit) -> dict:
    """A split's label, provenance, rule and windows, vehicles and vehicles per scene of each part."""
    def part(sc: Scenes) -> dict:
        n = len(sc)
        return {"windows": n, "vehicles": int(len(np.unique(vehicle_keys(sc)))) if n else 0,
                "agents_per_scene": sc.vehicles_per_scene()}

    return {"label": s.label, "provenance": s.provenance, "rule": s.rule,
            "train": part(s.train), "val": part(s.val), "test": part(s.test)}


def splits_summary(data: StudyData) -> dict:
    """What a run's summary says of its splits (:func:`split_summary` of each, and the augmentation)."""
    return {"source": split_summary(data.source), "target": split_summary(data.target),
            "augment": {"label": data.augment_label, "windows": 0 if data.augment is None else len(data.augment)}}
