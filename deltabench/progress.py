"""Progress display for long operations (rich), quiet when output is not a terminal."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as _RichProgress

from deltabench import interrupt

DETAIL_EVERY_S = 10.0  # without a terminal, what is being done is printed at most this often


class Progress:
    def __init__(self, console: Console | None = None):
        self.console = console or Console(stderr=True)

    def note(self, text: str) -> None:
        self.console.print(f"[bold]deltabench[/bold] {text}")

    @contextmanager
    def task(self, label: str):
        """Yields a callback taking the fraction done (and, optionally, what is being done: "3
        of 60 segments"); prints the wall time at the end. Each call is also where a pending
        Ctrl-C ends the operation (see ``interrupt``)."""
        t0 = time.perf_counter()
        if self.console.is_terminal:
            with _RichProgress(TextColumn("{task.description}"), BarColumn(),
                               TextColumn("{task.percentage:>5.1f}%"), TimeElapsedColumn(),
                               console=self.console, transient=True) as bar:
                tid = bar.add_task(label, total=1.0)

                def tick(f, detail=None):
                    interrupt.check()
                    bar.update(tid, completed=f, description=label if detail is None else f"{label}: {detail}")

                yield tick
        else:
            last = [-1, 0.0]

            def cb(f, detail=None):
                interrupt.check()
                step = int(f * 10)
                now = time.perf_counter()
                if step > last[0] or (detail is not None and now - last[1] > DETAIL_EVERY_S):
                    last[0], last[1] = max(step, last[0]), now
                    more = "" if detail is None else f" ({detail})"
                    print(f"  {label}: {100 * f:3.0f}%{more}", file=sys.stderr, flush=True)

            yield cb
        self.console.print(f"  {label}: done in {time.perf_counter() - t0:.2f} s")
