"""One-off screens and comparisons, outside the product: scripts run from the repository root as
``python -m experiments.NAME`` (they import the installed packages, never the other way round).
What each measured, with its command, is in ``experiments/README.md``."""
