"""Every file a command reads, opened and checked in one place: a damaged file (truncated, bytes
flipped, the wrong kind) gives :class:`InputError`, one line naming the file and what is wrong,
which the commands print and exit 2 on before writing anything; never a traceback. One reader per
kind: JSON (:func:`read_json`), ``.npz`` (:func:`load_npz`, pickles never), parquet
(:func:`read_parquet`) and whitespace text tables, plain or gzip (:func:`load_text_table`).
Checkpoints are read by :meth:`model.checkpoint.Checkpoint.load` (``weights_only``).
"""

from __future__ import annotations

import json
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

DAMAGE = (OSError, EOFError, ValueError, KeyError, IndexError, TypeError, UnicodeDecodeError, zipfile.BadZipFile,
          zlib.error, OverflowError, NotImplementedError, RuntimeError)
"""What reading a damaged file raises from the libraries underneath (gzip, zipfile, numpy, pyarrow)."""


class InputError(ValueError):
    """A file a command reads is missing, damaged or not of its kind; the message names it."""


def _why(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def _exists(path: Path, what: str) -> None:
    if not path.exists():
        raise InputError(f"{path}: no such file ({what})")
    if not path.is_file():
        raise InputError(f"{path}: not a file ({what})")


def read_json(path: str | Path, what: str = "a JSON file", keys: tuple[str, ...] = ()) -> dict:
    """The JSON object in ``path``; :class:`InputError` naming it where it is unreadable, not an
    object, or lacks one of ``keys``."""
    path = Path(path)
    _exists(path, what)
    try:
        obj = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: unreadable, not {what} ({_why(e)})") from None
    if not isinstance(obj, dict):
        raise InputError(f"{path}: not {what} (a JSON {type(obj).__name__}, not an object)")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise InputError(f"{path}: not {what} (no {', '.join(missing)})")
    return obj


def load_npz(path: str | Path, what: str = "an .npz file", names: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` in ``path``, read in full now (a damaged member is found here,
    not later); :class:`InputError` naming it where it is damaged, holds pickles, or lacks one of
    ``names``."""
    path = Path(path)
    _exists(path, what)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except DAMAGE as e:
        raise InputError(f"{path}: damaged or not {what} ({type(e).__name__}: {_why(e)})") from None
    missing = [n for n in names if n not in arrays]
    if missing:
        raise InputError(f"{path}: not {what} (no {', '.join(missing)})")
    return arrays


def read_parquet(path: str | Path, what: str = "a parquet file", columns: tuple[str, ...] = (),
                 nonempty: bool = True) -> "pd.DataFrame":
    """The table in ``path``; :class:`InputError` naming it where it is damaged, lacks one of
    ``columns`` or (with ``nonempty``) holds no row."""
    import pandas as pd

    path = Path(path)
    _exists(path, what)
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # pyarrow's own errors too (ArrowInvalid is a ValueError, some are not)
        raise InputError(f"{path}: damaged or not {what} ({type(e).__name__}: {_why(e)})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(f"{path}: not {what} (no column {', '.join(missing)})")
    if nonempty and len(df) == 0:
        raise InputError(f"{path}: holds no rows ({what})")
    return df


def load_text_table(path: str | Path, what: str = "a table of numbers") -> np.ndarray:
    """The whitespace-separated numbers of ``path`` (plain or gzip) as a 2-D array, every value
    finite; :class:`InputError` naming it where it is truncated, damaged or not such a table."""
    path = Path(path)
    _exists(path, what)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file: refused below, not warned about
            a = np.loadtxt(path, ndmin=2)
    except DAMAGE as e:
        raise InputError(f"{path}: truncated, damaged or not {what} ({type(e).__name__}: {_why(e)})") from None
    if a.size == 0:
        raise InputError(f"{path}: empty, not {what}")
    if not np.isfinite(a).all():
        raise InputError(f"{path}: holds values that are not finite, not {what}")
    return a
