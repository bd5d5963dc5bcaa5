"""Ctrl-C that always ends a verb.

Python's default SIGINT handler raises KeyboardInterrupt in whichever bytecode runs next. Under
the compiled (numba) kernels that can be inside the glue that boxes a kernel's result, where it
surfaces as a SystemError ("returned a result with an exception set"), or is cleared and lost:
one in ten interrupts of `deltabench simulate --engine reference` were, measured. So the handler
also records the request, and: every progress tick raises KeyboardInterrupt once one is pending
(a lost interrupt still ends the run at the next tick), the except-blocks that keep a failed
stage, engine or task going re-raise it instead of recording a failure, and main() reports any
error that follows a request as the interruption it is.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_requested = threading.Event()


def request() -> None:
    """Record a request to stop, as the SIGINT handler does before it raises."""
    _requested.set()


def _handler(signum, frame):
    request()
    raise KeyboardInterrupt


def _unraisable_hook(previous):
    """A Ctrl-C whose KeyboardInterrupt lands in a finalizer (llvmlite's, while numba compiles
    a kernel on a cold cache) cannot propagate, and Python prints it with a traceback: it is
    the recorded request, which ends the verb at the next tick, so it is not printed. Every
    other unraisable exception goes to the previous hook."""
    def hook(unraisable):
        if _requested.is_set() and isinstance(unraisable.exc_value, KeyboardInterrupt):
            return
        previous(unraisable)
    return hook


@contextmanager
def handling():
    """Install the handler for the duration of a verb (main thread only; restored after, so
    a caller that embeds main() keeps its own). A process started with SIGINT ignored (a
    background job, nohup) keeps ignoring it, as Python itself does."""
    _requested.clear()
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, None):  # None: not Python's to restore
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable_hook(previous_hook)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook
        _requested.clear()


def requested() -> bool:
    return _requested.is_set()


def check() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed and its exception did not get through."""
    if _requested.is_set():
        raise KeyboardInterrupt


def reraise_if_requested(exc: BaseException) -> None:
    """In an except-block that would record ``exc`` as a failure: an exception raised because
    of Ctrl-C is the interruption, not a failure."""
    if _requested.is_set():
        raise KeyboardInterrupt from exc


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ctrl-C ignored while a worker is started: a spawned child inherits the ignored signal
    and Python keeps it ignored, so a Ctrl-C during its start-up (imports, unpickling) is not
    a traceback of the child's; the main process reports the interruption."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
