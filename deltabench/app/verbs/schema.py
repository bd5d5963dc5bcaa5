"""`deltabench schema`: the JSON Schema of a file format the project reads or writes."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_parser(sub) -> None:
    from deltabench.formats import ALIASES, FORMATS

    names = sorted(FORMATS) + sorted(ALIASES)
    s = sub.add_parser("schema", help="print the JSON Schema of a file format",
                       description="Print the JSON Schema (draft 2020-12) of a format deltabench reads or "
                                   "writes; without a name, list the formats with their versions. "
                                   f"Aliases: {', '.join(f'{a} = {n}' for a, n in ALIASES.items())}.")
    s.add_argument("name", nargs="?", metavar="NAME", choices=names, help=f"one of {', '.join(names)}")
    s.add_argument("--out", default=None, help="also write NAME.schema.json into this folder")
    s.set_defaults(func=run)


def run(args) -> int:
    from deltabench.files import atomic_write_text
    from deltabench.formats import FORMATS, canonical, format_id, schema

    from ..inputs import out_dir

    if args.name is None:
        for name in sorted(FORMATS):
            print(f"{format_id(name):34s} {schema(name).get('title', '')}")
        return 0
    name = canonical(args.name)
    text = json.dumps(schema(name), indent=2) + "\n"
    sys.stdout.write(text)
    if args.out:
        path = atomic_write_text(Path(out_dir(args.out)) / f"{name}.schema.json", text)
        print(f"wrote {path}", file=sys.stderr)
    return 0
