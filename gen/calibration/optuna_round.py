"""A search round on Optuna: the round's box as a search space, a seeded TPE sampler asked in
batches, and a journal file that is the round's resumable record while it runs.

The space is the box of :func:`gen.calibration.search.search_box` in the parameters' own units
(demand factors times the period's first settings; the bottleneck lanes as whole lanes), less the
parameters held by ``--fix``. The hand-given starts and the site's other fits are enqueued as the
first trials (their keys the space lacks kept as given, the space's keys they lack at the period's
first settings). Trials are asked ``batch`` at a time and each batch runs in parallel on the
executor; trial ``n`` is drawn by a TPE sampler seeded by the round's seed, the period and ``n``
(constant liar over the batch's earlier trials), from the trials of the batches before it. So
the trials depend on the seed, the budget and the batch alone, never on the workers or the
executor, and an interrupted round drawn again from its journal draws the same trials.

The journal (Optuna's ``JournalStorage`` in one file beside the results file, see
:func:`journal_path`) holds the round's identity, every trial asked and every scored trial's record
(a :class:`~gen.calibration.records.Trial`); a rerun of the same command reads it and runs only
what is missing. Once the round is merged into the results file the journal is removed: the
results file is the record of finished rounds.
"""

from __future__ import annotations

import json
import math
import warnings
import zlib
from pathlib import Path
from typing import Callable

import numpy as np

from gen.calibration.records import Trial
from gen.calibration.settings import BATCH, comparable

_ORDER = ("main_vph", "onramp_vph", "bottleneck_lanes", "bottleneck_speed_mps", "tau_s")


def journal_path(out: Path, location: str, period: str) -> Path:
    """The journal of a period's round in progress, beside the results file ``out``."""
    return out.with_name(f"{out.name}.{location}-{period}.journal")


def search_space(base, n_lanes: int, box: dict, fixed: dict) -> dict:
    """Optuna distributions of the round's box (:func:`~gen.calibration.search.search_box`), in the
    parameters' units, less the ``fixed`` ones, in a fixed order."""
    from optuna.distributions import FloatDistribution, IntDistribution

    below = int(box["bottleneck_lanes_below_mainline"][1])
    out = {"main_vph": FloatDistribution(base.main_vph * box["main_vph_factor"][0], base.main_vph * box["main_vph_factor"][1]),
           "onramp_vph": FloatDistribution(base.onramp_vph * box["onramp_vph_factor"][0],
                                           base.onramp_vph * box["onramp_vph_factor"][1]),
           "bottleneck_lanes": IntDistribution(max(2, n_lanes - below), n_lanes),
           "bottleneck_speed_mps": FloatDistribution(*box["bottleneck_speed_mps"]),
           "tau_s": FloatDistribution(*box["tau_s"])}
    out |= {k: FloatDistribution(*v) for k, v in box.items() if k not in out and not k.endswith(("_factor", "_mainline"))}
    return {k: d for k, d in out.items() if k not in fixed}


def _first_value(base, key: str):
    """A parameter's value in the period's first settings (None where SUMO's default applies)."""
    d = base.drivers
    drivers = {"tau_s": d.tau_s[0], "tau_sd": d.tau_s[1], "min_gap_m": d.min_gap_m[0], "lc_speed_gain": d.lc_speed_gain[0],
               "lc_keep_right": d.lc_keep_right, "lc_strategic": d.lc_strategic, "idm_delta": d.idm_delta}
    return drivers[key] if key in drivers else getattr(base, key, None)


def _rounded(params: dict) -> dict:
    """Parameters as the random draws write them: 3 decimals, whole lanes."""
    return {k: int(v) if k == "bottleneck_lanes" else round(float(v), 3) for k, v in params.items()}


def sampler_record(trials: int, batch: int, enqueued: int) -> dict:
    """What a round records of its sampler (:attr:`gen.calibration.records.Round.sampler`)."""
    return {"name": "optuna-tpe", "trials": trials, "batch": batch, "enqueued": enqueued,
            "startup": _startup(trials, batch, enqueued), "multivariate": True, "constant_liar": True}


def _startup(trials: int, batch: int, enqueued: int) -> int:
    """TPE's start-up (complete trials before it models): a third of the round, at least a batch."""
    return max(batch, math.ceil((trials + enqueued) / 3))


def _sampler(seed: int, name: str, number: int, startup: int):
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        state = np.random.SeedSequence([seed, zlib.crc32(name.encode()), number]).generate_state(1)[0]
        return optuna.samplers.TPESampler(seed=int(state), n_startup_trials=startup, multivariate=True,
                                          constant_liar=True)


def run_round(*, journal: Path, name: str, identity: dict, seed: int, space: dict, enqueued: list[dict], base,
              fixed: dict, trials: int, batch: int, score: Callable[..., list[Trial]]) -> list[Trial]:
    """The round's trials in trial-number order: the ``enqueued`` candidates, then ``trials``
    drawn by TPE, ``batch`` at a time, each batch scored by ``score(candidates, on_trial)`` (on the
    executor; ``on_trial(i, trial)`` as each candidate's runs are done, so each scored trial is in
    the journal at once). Resumes from ``journal`` where it holds this round (``identity``); a
    journal of another round is refused."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    identity = json.loads(json.dumps(identity))
    journal.parent.mkdir(parents=True, exist_ok=True)
    study = optuna.create_study(storage=JournalStorage(JournalFileBackend(str(journal))), study_name=name,
                                load_if_exists=True, direction="minimize")
    held = study.user_attrs.get("round")
    if held is None:
        study.set_user_attr("round", identity)
    elif comparable(held) != comparable(identity):  # its command read as settings
        raise ValueError(f"{journal}: holds an interrupted round of another command ({held.get('command')}); "
                         f"rerun that command to finish it, or remove the file to start this one")
    asked = study.get_trials(deepcopy=False)
    for c in enqueued[len(asked):]:  # the first run (or one cut short while enqueueing)
        vals = {k: c[k] if k in c else _first_value(base, k) for k in space}
        study.enqueue_trial({k: v for k, v in vals.items() if v is not None},
                            user_attrs={"extra": {k: v for k, v in c.items() if k not in space}})
    startup = _startup(trials, batch, len(enqueued))
    total = len(enqueued) + trials
    for first in range(0, total, batch):
        numbers = range(first, min(first + batch, total))
        for n in numbers:
            t = {t.number: t for t in study.get_trials(deepcopy=False)}.get(n)
            if t is None or t.state == TrialState.WAITING:
                study.sampler = _sampler(seed, name, n, startup)
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="Fixed parameter .* out of range")
                    got = study.ask(space)
                if got.number != n:
                    raise ValueError(f"{journal}: trial {got.number} asked where {n} was due; the journal is not "
                                     f"this round's (remove it to start the round again)")
        have = {t.number: t for t in study.get_trials(deepcopy=False)}
        records = study.user_attrs
        todo = [n for n in numbers if f"trial:{n}" not in records]
        cands = [_rounded(have[n].params) | have[n].user_attrs.get("extra", {}) | fixed for n in todo]
        # each trial's record as soon as it is scored (before any tell): a cut loses only the runs in flight
        score(cands, lambda i, tr: study.set_user_attr(f"trial:{todo[i]}", tr.to_dict()))
        records = study.user_attrs
        for n in numbers:
            if have[n].state == TrialState.RUNNING:
                obj = records[f"trial:{n}"]["objective"]
                if math.isfinite(obj):
                    study.tell(n, obj)
                else:
                    study.tell(n, state=TrialState.FAIL)
    records = study.user_attrs
    return [Trial.from_dict(records[f"trial:{n}"]) for n in range(total)]
