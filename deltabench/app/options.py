"""Options and argument types shared by several verbs (each verb module defines its own)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from deltabench.files import OUT_ROOT

DEFAULT_OUT = OUT_ROOT / "d3s800"  # the main job's: named after the robot it reports on


def _number(kind, zero_allowed: bool):
    """An argparse type: a finite number of ``kind`` above zero (or at it, if allowed)."""
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (np.isfinite(v) and (v >= 0 if zero_allowed else v > 0)):
            raise argparse.ArgumentTypeError(f"{'must not be negative' if zero_allowed else 'must be positive'}, "
                                             f"got {text}")
        return v
    parse.__name__ = f"{'non-negative' if zero_allowed else 'positive'} {kind.__name__}"
    return parse


def positive(kind=float):
    return _number(kind, zero_allowed=False)


def non_negative(kind=float):
    return _number(kind, zero_allowed=True)


def file_stem(text: str) -> str:
    """A name that stays inside --out: no folders, no '..'."""
    if not text or "/" in text or "\\" in text or text in (".", "..") or text.startswith("."):
        raise argparse.ArgumentTypeError(f"{text!r}: a plain file name (no folders, not hidden) is needed")
    return text


def add_out(p, verb: str, default: Path | None = None) -> None:
    default = OUT_ROOT / verb if default is None else default
    p.add_argument("--out", default=str(default), help=f"output folder (default {default})")


def add_description(p, role: str = "description") -> None:
    """--mass-properties FILE or --robot FILE (one of them): the robot the verb works on."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--mass-properties", default=None, metavar="FILE",
                   help=f"{role}: a mass-properties JSON (default the built-in CAD's); a model.json of an "
                        "earlier estimate is one")
    g.add_argument("--robot", default=None, metavar="FILE",
                   help=f"{role}: a robot file (format deltabench.robot/1): any delta robot, with connecting "
                        "rods or without; without bodies, the parts deltabench cad builds for its geometry")


def add_engine(p, what: str = "engine") -> None:
    from deltabench.engines.registry import exact_engine

    default = exact_engine()
    p.add_argument("--engine", default=default, help=f"{what} (default {default})")


def add_data_options(p) -> None:
    p.add_argument("--angle-unit", choices=["rad", "deg"], default="rad",
                   help="unit of the q, qd and qref columns (default rad; qd in unit/s)")
    p.add_argument("--torque-unit", choices=["Nm", "mNm", "kNm"], default="Nm",
                   help="unit of the tau columns (default Nm)")
    p.add_argument("--columns", default="", metavar="NAME=COLUMN,...",
                   help="contract column names found under other names, e.g. q1=enc1,tau1=cmd1")
    p.add_argument("--force", action="store_true",
                   help="go on when a plausibility check fails (each failure is recorded in the outputs)")


def add_prior_options(p) -> None:
    from deltabench.estimation.prior import PriorUncertainty

    d = PriorUncertainty()
    p.add_argument("--prior-mass", type=positive(), default=d.mass,
                   help=f"one-sigma uncertainty of the prior's masses, relative (default {d.mass:g})")
    p.add_argument("--prior-com", type=positive(), default=d.com,
                   help=f"one-sigma uncertainty of the prior's centres of mass, fraction of the body's length "
                        f"(default {d.com:g})")
    p.add_argument("--prior-inertia", type=positive(), default=d.inertia,
                   help=f"one-sigma uncertainty of the prior's inertias, relative (default {d.inertia:g})")


def add_executor_options(p, default: str = "process") -> None:
    """Where many tasks run: --executor, --scheduler ADDRESS (a running dask.distributed
    scheduler), --workers, --scheduler-timeout."""
    p.add_argument("--executor", default=default, choices=["serial", "process", "dask"],
                   help=f"serial (this process), process (a local pool) or dask (in-process) (default {default})")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler address, e.g. tcp://127.0.0.1:8786 (implies dask)")
    p.add_argument("--workers", type=positive(int), default=None, help="workers of the local pool or cluster")
    p.add_argument("--scheduler-timeout", type=positive(), default=None,
                   help="seconds to reach a dask scheduler before giving up (default 10)")
