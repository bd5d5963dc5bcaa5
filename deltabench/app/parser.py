"""The `deltabench` command line. Every verb that produces results takes --out DIR."""

from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    """The parser of every verb (verbs.VERBS, in their order), each adding its own sub-parser."""
    from deltabench import __version__

    from .verbs import VERBS

    p = argparse.ArgumentParser(prog="deltabench", description=__doc__ or "deltabench")
    p.add_argument("--version", action="version", version=f"deltabench {__version__}")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb in VERBS:
        verb.add_parser(sub)
    return p
