"""Making a results file the presets: checked whole, then written as the plain presets file the
sites read (:data:`sumo_scenarios.periods.PRESETS_FILE`, each period's fitted parameters) beside
its round log (:data:`ROUNDS_FILE`, the results file itself, which ``--from-presets`` starts from).
Nothing else writes either file.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from gen.calibration.records import dumps, entry_rounds, fitted_params, read_results
from gen.calibration.search import PARAMS
from sumo_scenarios.periods import FIRST_SETTINGS, PRESETS_FILE, with_params

ROUNDS_FILE = Path(__file__).with_name("rounds.json")
"""The round log of the installed presets: the results file ``calibrate install`` installed."""


def installed_scoring(location: str, period: str, rounds_file: Path | None = None) -> dict:
    """The scoring (:meth:`gen.calibration.records.Round.effective_scoring`) of the last round of
    a period in the installed round log (``rounds_file``, default :data:`ROUNDS_FILE`); empty where
    it holds none."""
    entry = json.loads(Path(rounds_file or ROUNDS_FILE).read_text())["periods"].get(f"{location}:{period}")
    rounds = entry_rounds(entry) if entry else []
    return rounds[-1].effective_scoring() if rounds else {}


def check_results(result: dict, path: Path) -> None:
    """``ValueError`` unless every entry of a results file makes a preset: a known period, a
    best trial, rounds, and fitted parameters of :data:`~gen.calibration.search.PARAMS` with
    finite values that :func:`sumo_scenarios.periods.with_params` applies."""
    if not result["periods"]:
        raise ValueError(f"{path}: holds no fitted period")
    for key, entry in result["periods"].items():
        loc, _, per = key.partition(":")
        if (loc, per) not in FIRST_SETTINGS:
            raise ValueError(f"{path}: {key!r} is not a recorded period LOCATION:PERIOD")
        try:
            if not isinstance(entry.get("rounds"), list):
                raise ValueError("no rounds")
            params = fitted_params(entry)
            bad = [k for k in params if k not in PARAMS]
            if bad:
                raise ValueError(f"unknown parameter(s) {bad}")
            nonfinite = [k for k, v in params.items() if not (isinstance(v, (int, float)) and math.isfinite(v))]
            if nonfinite:
                raise ValueError(f"parameter(s) {nonfinite} are not finite numbers")
            s = with_params(FIRST_SETTINGS[(loc, per)], params)
            if not (s.main_vph > 0 and s.onramp_vph >= 0 and s.bottleneck_lanes >= 1 and s.bottleneck_speed_mps > 0
                    and s.drivers.tau_s[0] > 0):
                raise ValueError(f"parameters out of range: {params}")
        except (AttributeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: entry {key!r} does not make a preset ({e})") from None


def presets_of(result: dict) -> dict[str, dict]:
    """The presets a results file makes: ``{"LOC:PERIOD": fitted parameters}``
    (:func:`gen.calibration.records.fitted_params` of each entry)."""
    return {key: fitted_params(entry) for key, entry in sorted(result["periods"].items())}


def install(path: Path, presets: Path | None = None, rounds: Path | None = None,
            name: str = "calibrate install") -> int:
    """Check a results file (:func:`check_results`) and install it: its presets over ``presets``
    (default :data:`sumo_scenarios.periods.PRESETS_FILE`) and the file itself over ``rounds``
    (default :data:`ROUNDS_FILE`), each whole or not at all. A file lacking a period the presets
    fit is refused; ``name`` is how the errors name the command."""
    presets = PRESETS_FILE if presets is None else presets
    rounds = ROUNDS_FILE if rounds is None else rounds
    result = read_results(path, name)
    check_results(result, path)
    if presets.exists():
        try:
            installed = json.loads(presets.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"presets {presets}: not readable ({e})") from None
        missing = sorted(set(installed) - set(result["periods"]))
        if missing:
            raise ValueError(f"{name} {path}: lacks fits of {', '.join(missing)} that the presets have; "
                             f"start a calibration from the presets with --from-presets")
    texts = {rounds: dumps(result), presets: dumps(presets_of(result))}
    tmps = {p: p.with_name(p.name + ".tmp") for p in texts}
    try:
        for p, text in texts.items():
            p.parent.mkdir(parents=True, exist_ok=True)
            tmps[p].write_text(text)
        for p in texts:  # both written before either replaces its file
            tmps[p].replace(p)
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
    print(f"calibrate: installed {path} as the presets ({presets}, round log {rounds}): "
          f"{', '.join(sorted(result['periods']))}", file=sys.stderr)
    return 0
