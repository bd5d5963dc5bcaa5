"""numba's ``cache=True`` recompiles a function when its own file changes, not when a module
it calls into does: a kernel cached before an edit of layout.py or vec3.py would go on running
the old code. Each group of compiled modules is therefore stamped with a hash of all of its
sources, and a changed stamp clears the group's cached machine code before the modules load."""

from __future__ import annotations

import hashlib
from pathlib import Path


def _warm_marker(folder: Path, group: str) -> Path:
    return Path(folder) / "__pycache__" / f"deltabench-{group}.numba-warm"


def refresh(folder: Path, group: str, modules, sources) -> None:
    """Clear ``folder``/__pycache__'s numba files of ``modules`` (and the group's warm marker)
    unless ``sources`` hash to the stamp of ``group`` written the last time."""
    try:
        digest = hashlib.sha256(b"".join(Path(p).read_bytes() for p in sources)).hexdigest()
        cache = Path(folder) / "__pycache__"
        stamp = cache / f"deltabench-{group}.numba-stamp"
        if stamp.is_file() and stamp.read_text() == digest:
            return
        _warm_marker(folder, group).unlink(missing_ok=True)
        for m in modules:
            for f in list(cache.glob(f"{m}.*.nbi")) + list(cache.glob(f"{m}.*.nbc")):
                f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # an unwritable install: numba then compiles in memory, as it does there anyway


def mark_warm(folder: Path, group: str) -> None:
    """Record that a complete warm-up of the group's engine has put all of its machine code in
    the cache (refresh removes the record with the code it clears)."""
    try:
        _warm_marker(folder, group).write_text("")
    except OSError:
        pass  # as in refresh


def is_warm(folder: Path, group: str) -> bool:
    """Whether the group's machine code is on disk (mark_warm since the last clearing)."""
    return _warm_marker(folder, group).is_file()
