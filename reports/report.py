"""Reports: one structured content, rendered as self-contained HTML, Markdown and JSON.

A report holds only numbers from the results it is given (computed in that run) and says
which machine and which package versions produced them.
"""

from __future__ import annotations

import base64
import html
import os
import platform
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from deltabench.engines.registry import libraries
from deltabench.files import atomic_write_json, atomic_write_text

PACKAGES = ("deltabench", "numpy", "scipy", "numba", "statsmodels", "matplotlib", *libraries(),
            "cadquery", "trimesh", "dask", "distributed")


def _source_commit() -> str | None:
    """The git commit the installed package runs from (with '+changes' if the tree differs)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return head.stdout.strip() + ("+changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def provenance() -> dict:
    versions: dict[str, str | None] = {}
    for p in PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            versions[p] = None
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "python": platform.python_version(),
            "platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(), "versions": versions,
            "source_commit": _source_commit()}


@dataclass
class Table:
    headers: list
    rows: list
    caption: str = ""


@dataclass
class Section:
    title: str
    text: list = field(default_factory=list)  # paragraphs (plain text)
    tables: list = field(default_factory=list)
    figures: list = field(default_factory=list)  # paths
    status: str = "ok"  # ok | failed


def _fmt(x) -> str:
    if isinstance(x, float):
        if x == 0:
            return "0"
        a = abs(x)
        return f"{x:.3e}" if (a < 1e-3 or a >= 1e5) else f"{x:.6g}"
    return str(x)


def to_markdown(title: str, sections: list[Section], prov: dict, base: Path) -> str:
    out = [f"# {title}", "", f"Produced {prov['date']} on {prov['cpu']} ({prov['cores']} cores), "
           f"Python {prov['python']}; " + ", ".join(f"{k} {v}" for k, v in prov["versions"].items() if v)
           + (f"; source commit {prov['source_commit']}" if prov.get("source_commit") else ""), ""]
    for s in sections:
        mark = {"ok": "", "failed": " (FAILED)"}[s.status]
        out += [f"## {s.title}{mark}", ""]
        for p in s.text:
            out += [p, ""]
        for t in s.tables:
            if t.caption:
                out += [f"*{t.caption}*", ""]
            out.append("| " + " | ".join(map(str, t.headers)) + " |")
            out.append("|" + "---|" * len(t.headers))
            for r in t.rows:
                out.append("| " + " | ".join(_fmt(x) for x in r) + " |")
            out.append("")
        for f in s.figures:
            rel = os.path.relpath(f, base)
            out += [f"![{Path(f).stem}]({rel})", ""]
    return "\n".join(out)


def to_html(title: str, sections: list[Section], prov: dict, base: Path | None = None,
            pending: frozenset = frozenset(), failed: dict | None = None) -> str:
    """A self-contained page: figures embedded, except those still being drawn (``pending``),
    linked relative to ``base``, where they will appear, and those that could not be drawn
    (``failed``: path -> error, or no file), said so in their place."""
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0 1em}td,th{border:1px solid #bbb;padding:3px 8px;"
             "font-size:13px;text-align:right}th{background:#eee}td:first-child{text-align:left}"
             "img{max-width:100%;border:1px solid #ddd;margin:0.3em 0}.failed{color:#b00}"
             "caption{caption-side:top;font-style:italic;text-align:left}</style></head><body>",
             f"<h1>{e(title)}</h1>",
             f"<p>Produced {e(prov['date'])} on {e(str(prov['cpu']))} ({prov['cores']} cores), Python "
             f"{e(prov['python'])}; " + e(", ".join(f"{k} {v}" for k, v in prov["versions"].items() if v))
             + (f"; source commit {e(prov['source_commit'])}" if prov.get("source_commit") else "") + "</p>"]
    for s in sections:
        mark = {"ok": "", "failed": " (FAILED)"}[s.status]
        parts.append(f"<h2 class='{s.status}'>{e(s.title)}{mark}</h2>")
        for p in s.text:
            parts.append(f"<p>{e(p)}</p>")
        for t in s.tables:
            parts.append("<table>" + (f"<caption>{e(t.caption)}</caption>" if t.caption else ""))
            parts.append("<tr>" + "".join(f"<th>{e(str(h))}</th>" for h in t.headers) + "</tr>")
            for r in t.rows:
                parts.append("<tr>" + "".join(f"<td>{e(_fmt(x))}</td>" for x in r) + "</tr>")
            parts.append("</table>")
        for f in s.figures:
            f = Path(f)
            if f in pending:
                src = os.path.relpath(f, base) if base is not None else str(f)
            elif f not in (failed or {}) and f.is_file():
                src = "data:image/png;base64," + base64.b64encode(f.read_bytes()).decode()
            else:
                why = (failed or {}).get(f, "no such file")
                parts.append(f"<p class='failed'>Figure {e(f.stem)} was not drawn: {e(why)}</p>")
                continue
            parts.append(f"<figure><img alt='{e(f.stem)}' src='{e(src)}'/>"
                         f"<figcaption>{e(f.stem)}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(out, title: str, sections: list[Section], results: dict,
                 pending: frozenset = frozenset(), failed: dict | None = None,
                 fragments: dict[str, str] | None = None) -> dict:
    """results.json, summary.md and index.html; figures in ``pending`` are still being drawn
    and are linked from the page instead of embedded, those in ``failed`` (path -> error)
    are said to have failed; ``fragments``: results' values already as JSON text."""
    out = Path(out)
    prov = provenance()
    results = {**results, "provenance": prov,
               "stages": {s.title: s.status for s in sections}}
    return {
        "results": atomic_write_json(out / "results.json", results, "results", fragments),
        "summary": atomic_write_text(out / "summary.md", to_markdown(title, sections, prov, out)),
        "index": atomic_write_text(out / "index.html", to_html(title, sections, prov, out, pending, failed)),
    }
