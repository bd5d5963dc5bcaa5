"""numba's ``cache=True`` recompiles a function when its own file changes, not when a module
it calls into does: a kernel cached before an edit of layout.py or vec3.py would go on running
the old code. Each group of compiled modules is therefore stamped with a hash of all of its
sources, and a changed stamp clears the group's cached machine code before the modules load."""

from __future__ import annotations

import hashlib
from pathlib import Path


def refresh(folder: Path, group: str, modules, sources) -> None:
    """Clear ``folder``/__pycache__'s numba files of ``modules`` unless ``sources`` hash to
    the stamp of ``group`` written the last time."""
    try:
        digest = hashlib.sha256(b"".join(Path(p).read_bytes() for p in sources)).hexdigest()
        cache = Path(folder) / "__pycache__"
        stamp = cache / f"deltabench-{group}.numba-stamp"
        if stamp.is_file() and stamp.read_text() == digest:
            return
        for m in modules:
            for f in list(cache.glob(f"{m}.*.nbi")) + list(cache.glob(f"{m}.*.nbc")):
                f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # an unwritable install: numba then compiles in memory, as it does there anyway
