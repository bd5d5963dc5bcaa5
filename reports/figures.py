"""Saving a matplotlib figure: the one place outside the drawing code that touches matplotlib's
output, written atomically like every other result (deltabench.files)."""

from __future__ import annotations

import io
from pathlib import Path

from deltabench.files import atomic_write_bytes


def pyplot():
    """matplotlib.pyplot on the Agg backend (headless: the verbs and the figure workers draw to
    files only), imported when a figure is first drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def atomic_savefig(fig, path, **kw) -> Path:
    """``fig`` rendered in memory, then written at once: a reader never sees half a PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **kw)
    return atomic_write_bytes(path, buf.getvalue())
