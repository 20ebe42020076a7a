"""Command-line plumbing of the ``gen`` commands: a parser whose errors are one line, argument
types that check range and finiteness before any work starts, and the top-level handler that turns
expected errors into ``COMMAND: error: ...`` (exit 2) and Ctrl-C into one line (exit 130).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
from pathlib import Path
from typing import Callable

SEED_MAX = 2**31 - 1
"""SUMO reads ``--seed`` as a signed 32-bit integer."""

MAX_SIM_S = 24 * 3600.0
"""Longest simulated span a command accepts, s (recording or warm-up): 24 h. Beyond it a run
takes days (a 15 min period takes about a minute), so a larger value is taken for a typo."""


class UsageError(ValueError):
    """A bad command line; the message names the argument."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors raise :class:`UsageError` (one line, exit 2 from
    :func:`guarded`) instead of printing the usage and exiting; ``--help`` still exits 0."""

    def error(self, message: str):
        raise UsageError(message)


def real(lo: float | None = None, hi: float | None = None, *, above: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[lo, hi]`` (``above``: ``lo`` itself excluded)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if lo is not None and (v <= lo if above else v < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if above else '>='} {lo:g}, got {text}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi:g}, got {text}")
        return v

    parse.__name__ = "number"
    return parse


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: a whole number in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if lo is not None and v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got {v}")
        return v

    parse.__name__ = "integer"
    return parse


seed = integer(0, SEED_MAX)
"""An argparse type: a SUMO seed, 0 to 2**31 - 1."""


def seed_list(text: str) -> list[int]:
    """An argparse type: comma-separated SUMO seeds, none repeated (``0,1,2``)."""
    try:
        out = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not comma-separated integers: {text!r}") from None
    bad = [s for s in out if not 0 <= s <= SEED_MAX]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: seeds must be in [0, {SEED_MAX}], got {bad[0]}")
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text!r}: a seed is repeated")
    return out


def recorded_periods(text: str) -> list[tuple[str, str]]:
    """An argparse type: comma-separated ``location:period`` of the recorded NGSIM periods
    (``i80:0400-0415,us101:0750-0805``), each once."""
    from gen.traffic.macro import REAL_FILES

    out = []
    for item in text.split(","):
        loc, sep, per = item.strip().partition(":")
        if not sep or (loc, per) not in REAL_FILES:
            known = ", ".join(f"{a}:{b}" for a, b in REAL_FILES)
            raise argparse.ArgumentTypeError(f"{item!r} is not a recorded period LOCATION:PERIOD; choose from {known}")
        if (loc, per) in out:
            raise argparse.ArgumentTypeError(f"{item!r} is given twice")
        out.append((loc, per))
    return out


def metric_subset(text: str) -> Path:
    """A real NGSIM metric subset file (``--subset``), read once to check it."""
    from gen.ngsim.read import read_metric_subset

    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a file")
    try:
        read_metric_subset(path)
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise argparse.ArgumentTypeError(f"{text}: not a metric NGSIM subset ({type(e).__name__}: {e})") from None
    return path


def quiet_worker() -> None:
    """Initializer of pool workers: Ctrl-C is left to the parent, which stops the pool (and
    removes what the workers left), so the workers print no tracebacks."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is (:func:`guarded`)."""


def _terminated(*_) -> None:
    raise _Terminated


def guarded(prog: str, body: Callable[[], int], errors: tuple[type[BaseException], ...] = ()) -> int:
    """``body()``'s exit code; :class:`UsageError`, ``ValueError``, ``OSError`` and ``errors``
    print ``PROG: error: MESSAGE`` (one line, no traceback) and give 2, Ctrl-C gives 130. The
    commands write under temporary names renamed when complete, so an interrupt leaves nothing
    half-written. SIGTERM (``kill``, a scheduler ending the job) unwinds like Ctrl-C and gives 143,
    so the command's worker processes are stopped with it instead of running on."""
    import threading

    main = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGTERM, _terminated) if main else None
    try:
        return body()
    except _Terminated:
        print(f"{prog}: terminated; nothing half-written was left", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing half-written was left", file=sys.stderr)
        return 130
    except (ValueError, OSError, *errors) as e:
        print(f"{prog}: error: {' '.join(str(e).splitlines())}", file=sys.stderr)
        return 2
    finally:
        if main and before is not None:
            signal.signal(signal.SIGTERM, before)


# ---------------------------------------------------------------- CLIs built from config dataclasses


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass and of the dataclasses it extends (read from
    their source), whitespace folded; a subclass's docstring of a field wins."""
    import ast
    import inspect
    import textwrap

    out = {}
    for c in reversed([c for c in cls.__mro__ if dataclasses.is_dataclass(c)]):
        body = ast.parse(textwrap.dedent(inspect.getsource(c))).body[0].body
        for a, b in zip(body, body[1:]):
            if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                    and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
                out[a.target.id] = " ".join(b.value.value.replace("``", "").split())
    return out


_UNSET = object()


@dataclasses.dataclass(frozen=True)
class Opt:
    """How one config field appears on a command line; everything else (name, default, help) comes
    from the field itself."""

    flag: str | None = None
    """The option's name (default ``--field-name``); ``""`` for a positional argument."""
    type: Callable[[str], object] | None = None
    """Parser of the option's text (default: by the field's annotation)."""
    extra: dict = dataclasses.field(default_factory=dict)
    """More ``add_argument`` keywords (``nargs``, ``choices``, ``metavar``)."""
    show_default: str | None = None
    """The default as written in the help, where the value itself would read badly."""
    default: object = _UNSET
    """A default for the option where the field has none (the caller fills it in)."""
    group: str | None = None
    """Options of the same group name are mutually exclusive (at most one given)."""


def add_config_args(parser: argparse.ArgumentParser, cls, opts: dict[str, Opt] | None = None,
                    skip: tuple[str, ...] = ()) -> None:
    """One option per field of dataclass ``cls``: ``--field-name``, the field's default, its
    docstring (with the default) as the help; a bool field that defaults to True becomes
    ``--no-field-name``, one that defaults to False ``--field-name``. ``opts`` overrides the flag,
    the parser or adds keywords for some fields; ``skip`` leaves fields out."""
    opts = opts or {}
    docs = field_docs(cls)
    groups: dict[str, argparse._MutuallyExclusiveGroup] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        o = opts.get(f.name, Opt())
        if o.group is not None and o.group not in groups:
            groups[o.group] = parser.add_mutually_exclusive_group()
        parser_ = groups[o.group] if o.group is not None else parser
        doc = docs.get(f.name, "").rstrip(".")
        if o.default is not _UNSET:
            default, required = o.default, False
        elif f.default is not dataclasses.MISSING:
            default, required = f.default, False
        elif f.default_factory is not dataclasses.MISSING:
            default, required = f.default_factory(), False
        else:
            default, required = None, True
        shown = o.show_default if o.show_default is not None else (
            ",".join(map(str, default)) if isinstance(default, (list, tuple)) else
            f"{default:g}" if isinstance(default, float) else default)
        if f.type in (bool, "bool"):
            flag = o.flag or ("--no-" if default else "--") + f.name.replace("_", "-")
            help_ = f"do not: {doc[:1].lower()}{doc[1:]}" if default else doc
            parser_.add_argument(flag, dest=f.name, action="store_false" if default else "store_true",
                                 help=help_.replace("%", "%%"))
            continue
        name = o.flag if o.flag is not None else "--" + f.name.replace("_", "-")
        help_ = doc + ("" if required else f" (default {shown})")
        kw = dict(type=o.type, help=help_.replace("%", "%%"), **o.extra)
        if name == "":
            parser_.add_argument(f.name, **kw)
        else:
            parser_.add_argument(name, dest=f.name, default=default, required=required, **kw)


def config_from_args(cls, ns: argparse.Namespace, **given):
    """An instance of dataclass ``cls`` from the parsed options of :func:`add_config_args` (and
    ``given`` values for skipped fields)."""
    kw = {f.name: getattr(ns, f.name) for f in dataclasses.fields(cls) if hasattr(ns, f.name)}
    return cls(**{**kw, **given})
