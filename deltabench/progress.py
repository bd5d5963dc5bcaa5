"""Progress display for long operations (rich), quiet when output is not a terminal."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as _RichProgress

from deltabench import interrupt


class Progress:
    def __init__(self, console: Console | None = None):
        self.console = console or Console(stderr=True)

    def note(self, text: str) -> None:
        self.console.print(f"[bold]deltabench[/bold] {text}")

    @contextmanager
    def task(self, label: str):
        """Yields a callback taking the fraction done; prints the wall time at the end. Each
        call is also where a pending Ctrl-C ends the operation (see ``interrupt``)."""
        t0 = time.perf_counter()
        if self.console.is_terminal:
            with _RichProgress(TextColumn("{task.description}"), BarColumn(),
                               TextColumn("{task.percentage:>5.1f}%"), TimeElapsedColumn(),
                               console=self.console, transient=True) as bar:
                tid = bar.add_task(label, total=1.0)

                def tick(f):
                    interrupt.check()
                    bar.update(tid, completed=f)

                yield tick
        else:
            last = [-1]

            def cb(f):
                interrupt.check()
                step = int(f * 10)
                if step > last[0]:
                    last[0] = step
                    print(f"  {label}: {100 * f:3.0f}%", file=sys.stderr, flush=True)

            yield cb
        self.console.print(f"  {label}: done in {time.perf_counter() - t0:.2f} s")
