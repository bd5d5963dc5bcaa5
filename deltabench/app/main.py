"""`deltabench` (the console script) and `python -m deltabench`: parse, run the verb, turn
every way it can end into an exit code and at most one line for the user."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .parser import build_parser

INTERRUPTED = 130  # the shell's code for a process ended by SIGINT


def save_traceback(verb: str) -> Path:
    """The full traceback of an unexpected error, for a bug report (the user sees one line)."""
    import tempfile
    import traceback

    fd, path = tempfile.mkstemp(prefix=f"deltabench-{verb}-", suffix=".traceback.txt")
    with os.fdopen(fd, "w") as f:
        traceback.print_exc(file=f)
    return Path(path)


def _failed(verb: str, exc: Exception) -> int:
    """An exception no verb caught: an OS error is the path and the reason, anything else a
    bug, its traceback saved for the report."""
    if isinstance(exc, OSError):  # a full disk, an unwritable file: the path and the reason
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"deltabench {verb}: cannot write or read{where}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    path = save_traceback(verb)
    print(f"deltabench {verb}: unexpected error: {type(exc).__name__}: {exc} (full traceback in {path}; "
          "please report it)", file=sys.stderr)
    return 1


def main(argv=None) -> int:
    from deltabench import interrupt

    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        parser = build_parser()  # imports the kernels its defaults come from: a Ctrl-C can land here
    except KeyboardInterrupt:
        print("deltabench: interrupted", file=sys.stderr)
        return INTERRUPTED
    args = parser.parse_args(argv)
    stopped = f"deltabench {args.verb}: interrupted; files already written are kept"
    with interrupt.handling():
        try:
            code = int(args.func(args) or 0)
            if interrupt.requested():  # pressed, swallowed, and no progress tick came after it
                print(stopped, file=sys.stderr)
                return INTERRUPTED
            return code
        except KeyboardInterrupt:
            print(stopped, file=sys.stderr)
            return INTERRUPTED
        except Exception as exc:  # noqa: BLE001 - no traceback reaches a user
            if interrupt.requested():  # e.g. the SystemError of a Ctrl-C inside a compiled kernel
                print(stopped, file=sys.stderr)
                return INTERRUPTED
            return _failed(args.verb, exc)


def entry() -> None:
    """The console script and ``python -m deltabench``: main(), and after an interrupt an end
    without the interpreter's teardown. A Ctrl-C that lands inside a native library can leave
    it in a state its teardown crashes on (seen once in CI, under load: glibc's "double free"
    abort, exit -6 after the one line), and by then every output is written atomically."""
    code = main()
    if code != INTERRUPTED:
        raise SystemExit(code)
    import multiprocessing

    for child in multiprocessing.active_children():  # a pool's workers would outlive us
        child.terminate()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
