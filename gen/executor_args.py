"""The ``--executor`` and ``--workers`` options of the commands whose units run on an executor
(``gen-scenes --replications``, ``calibrate``, ``study``): parsed into a
:class:`gen.executor.ExecutorSpec`, the one thing :mod:`gen.executor` takes. Where the units run
never enters what they compute, so a round's identity leaves these options out
(:func:`without_executor`)."""

from __future__ import annotations

import argparse

from gen.args import integer
from gen.executor import KINDS, RAY_EXTRA, ExecutorSpec, ray_installed

_positive = integer(1)


def executor_arg(text: str) -> ExecutorSpec:
    """An argparse type: ``local``, ``ray`` or ``ray:ADDRESS`` (workers are set by ``--workers``).
    ``ray`` without Ray installed is refused here, before any work, naming the extra to install."""
    kind, sep, address = text.partition(":")
    if kind not in KINDS or (kind == "local" and sep) or (sep and not address.strip()):
        raise argparse.ArgumentTypeError(f"{text!r}: choose local, ray or ray:ADDRESS (e.g. ray:10.0.0.5:6379)")
    if kind == "ray" and not ray_installed():
        raise argparse.ArgumentTypeError(f"{text}: Ray is not installed; install the extra: {RAY_EXTRA}")
    return ExecutorSpec(kind, address.strip() or None)


def add_executor_args(parser: argparse.ArgumentParser, local_workers: int, what: str) -> None:
    """``--executor`` and ``--workers`` on a command whose units are ``what``; ``--workers``
    defaults to ``local_workers`` on the local executor (read with :func:`executor_from_args`)."""
    parser.add_argument("--executor", type=executor_arg, default=ExecutorSpec(), metavar="local|ray[:ADDRESS]",
                        help=f"where the {what} run: local processes, a Ray instance started for the run (ray), or a "
                             f"running Ray cluster (ray:ADDRESS); Ray needs {RAY_EXTRA} (default local)")
    parser.add_argument("--workers", type=_positive, default=None, metavar="N",
                        help=f"{what} at once: local processes, or Ray tasks in flight (default {local_workers} locally; "
                             f"on Ray as many as the cluster's CPUs hold)")


EXECUTOR_FLAGS = ("--executor", "--workers")
"""The options of :func:`add_executor_args`: where the units run, never what they compute."""


def without_executor(command: str) -> str:
    """``command`` (a command line joined with spaces) less its :data:`EXECUTOR_FLAGS` and their
    values: what a round's identity compares, so a rerun on other workers resumes it."""
    toks, out, skip = command.split(" "), [], False
    for t in toks:
        if skip:
            skip = False
            continue
        flag = t.split("=", 1)[0]
        if flag in EXECUTOR_FLAGS:
            skip = "=" not in t
            continue
        out.append(t)
    return " ".join(out)


def executor_from_args(ns: argparse.Namespace, local_workers: int) -> ExecutorSpec:
    """The :class:`ExecutorSpec` of :func:`add_executor_args`'s options."""
    ex: ExecutorSpec = ns.executor
    return ex.with_workers(ns.workers if ns.workers is not None else (local_workers if ex.kind == "local" else None))

