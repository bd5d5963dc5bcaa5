"""Atomic file output: a reader never sees a half-written result."""

from __future__ import annotations

import io
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

import numpy as np

from .formats import stamped, validate

# Where every verb and benchmark writes unless given --out: one folder of the current directory,
# outside the package (the main job's old default, reports/d3s800, was a folder of
# deltabench.reports in a clone), a sub-folder per verb or benchmark.
OUT_ROOT = Path("deltabench-out")
# Set (the test suite sets it, for every process it starts): each JSON is validated against its
# format's schema before it is written, so a writer that leaves its documented format fails the
# test that ran it instead of a user's reader. Off for users: a run's results are not lost to a
# gap in a schema.
CHECK_FORMATS = "DELTABENCH_CHECK_FORMATS"


@contextmanager
def _replacing(path: Path, mode: str) -> Iterator:
    """A file opened in ``mode`` on a hidden temporary beside ``path``, which replaces ``path``
    when the block ends and is removed if it raises: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
    try:
        with (os.fdopen(fd, "wb") if mode == "wb" else os.fdopen(fd, "w", encoding="utf-8", newline="\n")) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path, data: bytes) -> Path:
    path = Path(path)
    with _replacing(path, "wb") as f:
        f.write(data)
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextmanager
def atomic_stream(path) -> Iterator[TextIO]:
    """A text file written line by line that appears at ``path`` only whole (a long conversion
    that fails or is interrupted leaves nothing half-written)."""
    with _replacing(Path(path), "w") as f:
        yield f


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def canonical_json(obj) -> str:
    """The JSON text atomic_write_json would write, keys sorted: compares results exactly."""
    return json.dumps(obj, sort_keys=True, default=_jsonable, allow_nan=False)


def json_text(obj) -> str:
    """The JSON text atomic_write_json writes (indented: json's pure-Python encoder, the slow
    part of rewriting a long run's results, hence atomic_write_json's ``fragments``)."""
    return json.dumps(obj, indent=2, default=_jsonable, allow_nan=False)


def atomic_write_json(path, obj: dict, fmt: str, fragments: dict[str, str] | None = None) -> Path:
    """``obj`` written with its format key first: ``fmt`` names the format (deltabench.formats),
    so no JSON leaves the project without saying what it is. ``fragments``: json_text of some
    of a dict's values, already made (a long run rewrites its results after every stage; a
    finished stage's do not change). The file is the same."""
    obj = stamped(obj, fmt)
    if not fragments:
        text = json_text(obj) + "\n"
    else:
        if not isinstance(obj, dict) or not obj or not all(isinstance(k, str) for k in obj):
            raise TypeError("fragments are values of a non-empty dict with string keys")
        items = (f"  {json.dumps(k)}: " + (fragments[k] if k in fragments else json_text(v)).replace("\n", "\n  ")
                 for k, v in obj.items())  # a JSON string holds no raw newline: only the layout's are indented
        text = "{\n" + ",\n".join(items) + "\n}\n"
    if os.environ.get(CHECK_FORMATS):
        validate(json.loads(text), fmt, f"{path} (as written)")
    return atomic_write_text(path, text)


def atomic_savez(path, **arrays) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())
