"""Calibration: fitting each recorded period's traffic settings to the real macroscopic fields.

A wing of ``gen`` beside the simulation: it reads the real NGSIM fields (:mod:`gen.traffic.macro`), runs
SUMO through :mod:`gen.sumo_run`, and its one product is the presets file that
:mod:`sumo_scenarios.periods` reads (:data:`sumo_scenarios.periods.PRESETS_FILE`, the fitted
parameters of each period and nothing else). One job per module:

- :mod:`~gen.calibration.objective`: the objective terms and how a round is scored;
- :mod:`~gen.calibration.runs`: one candidate run and scored (on one or several seeds);
- :mod:`~gen.calibration.search`: the search box, the seeded random draws and the refinement
  (``--search random``);
- :mod:`~gen.calibration.optuna_round`: the default search, on Optuna (TPE asked in batches, a
  journal file per round in progress);
- :mod:`~gen.calibration.records`: the results file: typed :class:`Trial` and :class:`Round`,
  merging a round into a period's entry, the parameters an entry makes the preset;
- :mod:`~gen.calibration.stages`: the three stages on an executor (:mod:`gen.executor`; search,
  ``validate``, ``drivers``), each writing the results file after every period;
- :mod:`~gen.calibration.install`: checking a results file and installing it as the presets
  (beside its round log, ``gen/calibration/rounds.json``);
- :mod:`~gen.calibration.settings`: the config of each ``calibrate`` verb, its parser, and a
  round's identity read from its recorded command;
- :mod:`~gen.calibration.cli`: the ``calibrate`` command (parse, validate, call);
- :mod:`~gen.calibration.report` and :mod:`~gen.calibration.report_cli`: ``calibration-report``,
  simulated against real traffic per period.
"""

from gen.calibration.records import Round, Trial

__all__ = ["Round", "Trial"]
