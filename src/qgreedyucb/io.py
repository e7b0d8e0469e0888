"""Writing files safely: every output is written under a unique temporary name in its own
folder, flushed to disk and renamed into place, so a reader sees the old file or the new one,
never half of one, and two writers never share a temporary file."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import QGreedyUCBError

# What matplotlib's Agg, SVG and PDF backends write without extra packages.
FIGURE_FORMATS = ("png", "svg", "pdf", "jpg", "jpeg", "tif", "tiff", "webp", "eps", "ps")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a unique temporary path beside ``path``; on success it is fsynced and renamed
    over ``path``, on failure removed. The temporary name keeps the suffix, so writers that
    pick a format from it (matplotlib, pandas) still work."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def jsonable(value: Any) -> Any:
    """``value`` as strict JSON takes it: NumPy arrays and scalars as Python lists and
    numbers, tuples as lists, keys as text, and a non-finite number as None (``null``; bare
    ``NaN`` and ``Infinity`` are not JSON and strict parsers refuse them)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):  # NumPy arrays and scalars
        return jsonable(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write strict JSON atomically (indented, keys sorted; non-finite numbers as null)."""
    write_text_atomic(path, json.dumps(jsonable(data), indent=1, sort_keys=True, allow_nan=False))


WRITE_PROBE = ".write-test."  # the name check_writable's probe file starts with


def output_folder(folder: str | os.PathLike[str], name: str = "out") -> Path:
    """``folder`` as an output folder, or one line naming it: an empty path (which would be
    the current folder), a symlink loop, or a name longer than the system allows."""
    text = os.fspath(folder)
    if not str(text).strip():
        raise QGreedyUCBError(f"{name}={text!r}: an empty path; give a folder")
    path = Path(text)
    try:
        path.resolve()
    except RuntimeError:  # Python 3.11's Path.resolve on a loop
        raise QGreedyUCBError(f"{name}={text!r}: a symlink loop; give a folder") from None
    except OSError as exc:
        raise QGreedyUCBError(f"{name}={text!r}: {exc.strerror or exc}") from None
    too_long = [part for part in path.parts if len(os.fsencode(part)) > 255]
    if too_long or len(os.fsencode(str(path.absolute()))) > 4095:
        raise QGreedyUCBError(
            f"{name}={text[:60]!r}...: a file name is too long (at most 255 bytes a name, "
            "4095 a path)"
        )
    return path


def check_writable(folder: str | os.PathLike[str]) -> Path:
    """Create ``folder`` if needed and prove it takes a file, before any work is done.

    Raises:
        QGreedyUCBError: one line naming the folder and the reason (not a folder, read-only,
            no permission, ...).
    """
    path = output_folder(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=WRITE_PROBE, dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise QGreedyUCBError(f"{path}: cannot write there ({exc.strerror or exc})") from None
    return path
