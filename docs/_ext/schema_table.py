"""The ``schema-table`` directive: the fields of a shipped JSON Schema as a table.

    ```{schema-table} estimate
    ```

renders every property of deltabench/schemas/estimate.schema.json, nested ones by their dotted
path (``items[]`` for array elements, ``<key>`` for the values of a free-keyed object), with its
type, whether it is required and its description. The page and the schema cannot drift: the
table is the schema.
"""

from __future__ import annotations

from docutils import nodes
from docutils.parsers.rst import Directive

from deltabench.formats import format_id, schema


def _type(s: dict) -> str:
    if "const" in s:
        return f"const {s['const']!r}"
    if "enum" in s:
        return "one of " + ", ".join(repr(v) for v in s["enum"])
    t = s.get("type")
    if isinstance(t, list):
        return " or ".join(t)
    if t:
        return t
    for key in ("anyOf", "oneOf"):
        if key in s:
            return " or ".join(_type(x) for x in s[key])
    if "$ref" in s:
        return s["$ref"].rsplit("/", 1)[-1]
    return "any"


def _resolve(s: dict, root: dict) -> dict:
    while "$ref" in s and s["$ref"].startswith("#/"):
        target = root
        for part in s["$ref"][2:].split("/"):
            target = target[part]
        s = {**target, **{k: v for k, v in s.items() if k != "$ref"}}
    return s


def rows_of(s: dict, root: dict, prefix: str = "", required: bool = True, depth: int = 0):
    """(path, type, required, description) of every described property, depth first."""
    s = _resolve(s, root)
    if depth > 8:
        return
    req = set(s.get("required", ()))
    for name, sub in s.get("properties", {}).items():
        sub_r = _resolve(sub, root)
        path = f"{prefix}{name}"
        yield path, _type(sub_r), "yes" if (name in req and required) else "no", sub_r.get("description", "")
        yield from _children(sub_r, root, path, depth)
    extra = s.get("additionalProperties")
    if isinstance(extra, dict) and extra:
        extra_r = _resolve(extra, root)
        path = f"{prefix}<key>"
        yield path, _type(extra_r), "no", extra_r.get("description", "")
        yield from _children(extra_r, root, path, depth)


def _children(s: dict, root: dict, path: str, depth: int):
    if "properties" in s or isinstance(s.get("additionalProperties"), dict):
        yield from rows_of(s, root, path + ".", True, depth + 1)
    items = s.get("items")
    if isinstance(items, dict):
        items_r = _resolve(items, root)
        if "properties" in items_r or isinstance(items_r.get("additionalProperties"), dict):
            yield from rows_of(items_r, root, path + "[].", True, depth + 1)
    for key in ("anyOf", "oneOf"):
        for alt in s.get(key, ()):
            alt_r = _resolve(alt, root)
            if "properties" in alt_r:
                yield from rows_of(alt_r, root, path + ".", True, depth + 1)


def _cell(content) -> nodes.entry:
    entry = nodes.entry()
    entry += content if isinstance(content, nodes.Node) else nodes.paragraph(text=str(content))
    return entry


class SchemaTable(Directive):
    required_arguments = 1
    has_content = False

    def run(self):
        name = self.arguments[0]
        try:
            s = schema(name)
        except (KeyError, FileNotFoundError) as exc:
            raise self.error(f"schema-table: {exc}") from None
        rows = list(rows_of(s, s))
        if not rows:
            raise self.error(f"schema-table: the schema of {name!r} describes no property")
        undescribed = [r[0] for r in rows if not r[3]]
        if undescribed:  # the table is the documentation: a field without words is a gap in it
            raise self.error(f"schema-table: {name}: fields without a description: {', '.join(undescribed)}")
        table = nodes.table(classes=["schema-table"])
        group = nodes.tgroup(cols=4)
        table += group
        for width in (28, 16, 8, 48):
            group += nodes.colspec(colwidth=width)
        head = nodes.thead()
        row = nodes.row()
        for title in ("field", "type", "required", "meaning"):
            row += _cell(title)
        head += row
        group += head
        body = nodes.tbody()
        for path, typ, req, desc in rows:
            row = nodes.row()
            para = nodes.paragraph()
            para += nodes.literal(text=path)
            row += _cell(para)
            row += _cell(typ)
            row += _cell(req)
            row += _cell(desc)
            body += row
        group += body
        intro = nodes.paragraph()
        intro += [nodes.Text("Format "), nodes.literal(text=format_id(name)), nodes.Text("; its JSON Schema is "
                  "printed by "), nodes.literal(text=f"deltabench schema {name}"), nodes.Text(". "),
                  nodes.Text(s.get("description", ""))]
        return [intro, table]


def setup(app):
    app.add_directive("schema-table", SchemaTable)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
