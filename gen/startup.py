"""A Ctrl-C while a command starts: the console scripts import the command's module (numpy,
pandas, torch: seconds) before its ``main`` and its own handling (:func:`gen.args.guarded`) run,
so an interrupt there would print a traceback. :func:`quiet_start` (called first thing by the
``gen`` and ``study`` packages) makes it one line and exit status 130, for the project's console
scripts only; any other program importing the packages keeps its own handling."""

from __future__ import annotations

import os
import sys

COMMANDS = frozenset({"gen-scenes", "gen-ngsim", "study", "calibrate", "calibration-report"})
"""The console scripts of ``pyproject.toml``."""


def quiet_start() -> None:
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if prog not in COMMANDS or getattr(sys.excepthook, "_trajadapt", False):
        return
    before = sys.excepthook

    def hook(kind, value, tb):
        if issubclass(kind, KeyboardInterrupt):
            print(f"{prog}: interrupted while starting; nothing was written", file=sys.stderr)
            sys.stderr.flush()
            os._exit(130)
        before(kind, value, tb)

    hook._trajadapt = True
    sys.excepthook = hook
