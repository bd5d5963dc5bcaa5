"""The file formats the project reads and writes: their names, major versions and JSON Schemas.

Every JSON file deltabench writes starts with ``"format": "deltabench.<name>/<major>"``; its
schema ships in ``deltabench/schemas/<name>.schema.json`` (``deltabench schema NAME`` prints
it, the documentation renders its fields). A reader checks the format key before anything
else, so a file of another kind or of a major version this release does not know is refused
with a message that names both, and then validates the file against the schema, so a missing
field or a wrong type is refused with the field's dotted path.
"""

from __future__ import annotations

import json
import re
from functools import cache
from importlib import resources

# name -> the one major version this release reads and writes. A change that a reader of the
# old version would misread raises the major; adding optional fields does not.
FORMATS: dict[str, int] = {
    "measurement": 1,      # the JSON sidecar of a measurement CSV
    "robot": 1,            # a robot file: geometry, rods, optional bodies
    "mass_properties": 1,  # cad/mass_properties.json, --mass-properties, an estimate's model.json
    "estimate": 1,
    "diagnosis": 1,
    "validation": 1,
    "campaign": 1,
    "campaign_task": 1,    # one cached task of a campaign (its cache/ folder)
    "results": 1,          # the main job's results.json
    "trajectory": 1,       # what accompanies a simulated trajectory's .npz
    "virtual_truth": 1,    # the hidden truth of a virtual experiment (stem.truth.json)
    "bench": 1,
    "convergence": 1,
    "excitation": 1,       # excitation.json of `deltabench excite`
    "export": 1,           # export.json of `deltabench export`: the model file and its check
    "urdf_closures": 1,    # STEM.closures.json of an exported URDF: placements, loop closures, settings
    "fleet": 1,            # fleet.json of `deltabench monitor`: per robot, its changes over time
    "fleet_log": 1,        # one cached log of a monitored fleet (its cache/ folder)
    "fleet_truth": 1,      # fleet_truth.json of `deltabench virtual-fleet`: what each robot hides
}
ALIASES = {"model": "mass_properties", "sidecar": "measurement"}  # names a user may look for
_ID = re.compile(r"^deltabench\.([a-z_]+)/(\d+)$")


class FormatError(ValueError):
    """A file that is not of the expected format or version, or breaks its schema."""


def canonical(name: str) -> str:
    name = ALIASES.get(name, name)
    if name not in FORMATS:
        raise KeyError(f"unknown format {name!r}; known: {', '.join(sorted(FORMATS))}")
    return name


def format_id(name: str) -> str:
    """``deltabench.<name>/<major>``: the value of the format key of a file of this kind."""
    name = canonical(name)
    return f"deltabench.{name}/{FORMATS[name]}"


@cache
def _schema_text(name: str) -> str:
    return (resources.files("deltabench") / "schemas" / f"{name}.schema.json").read_text(encoding="utf-8")


def schema(name: str) -> dict:
    """The JSON Schema (draft 2020-12) of a format, a fresh copy."""
    return json.loads(_schema_text(canonical(name)))


@cache
def _validator(name: str):
    from jsonschema import Draft202012Validator

    s = schema(name)
    Draft202012Validator.check_schema(s)
    return Draft202012Validator(s)


def stamped(obj: dict, name: str) -> dict:
    """``obj`` with its format key first (replacing one it had)."""
    return {"format": format_id(name), **{k: v for k, v in obj.items() if k != "format"}}


def kind(obj) -> str | None:
    """The deltabench format a document names (``estimate``, ...), or None."""
    fmt = obj.get("format") if isinstance(obj, dict) else None
    m = _ID.match(fmt) if isinstance(fmt, str) else None
    return m.group(1) if m else None


def check_format(obj, name: str, where: str, required: bool = True) -> None:
    """Refuse a document of another kind or of a major version this release does not read.
    ``required=False``: a document without the key passes (sidecars, whose keys are all
    optional, and files written before the key existed)."""
    name = canonical(name)
    if not isinstance(obj, dict):
        raise FormatError(f"{where}: top level: must be a JSON object, got {type(obj).__name__}")
    fmt = obj.get("format")
    if fmt is None:
        if required:
            raise FormatError(f"{where}: field 'format' missing: expected {format_id(name)!r}")
        return
    m = _ID.match(fmt) if isinstance(fmt, str) else None
    if m is None:
        raise FormatError(f"{where}: field 'format': {fmt!r} is not a deltabench format "
                          f"(expected {format_id(name)!r})")
    kind, major = m.group(1), int(m.group(2))
    if kind != name:
        raise FormatError(f"{where}: field 'format': this is a deltabench.{kind} file, not a "
                          f"deltabench.{name} file")
    if major != FORMATS[name]:
        raise FormatError(f"{where}: field 'format': version {major} of deltabench.{name} is not "
                          f"known to this release, which reads version {FORMATS[name]} ({format_id(name)})")


def problems(obj, name: str, skip: frozenset = frozenset()) -> list[str]:
    """Every schema violation of ``obj``, one line each, naming the field's dotted path
    (violations of the keywords in ``skip`` left out)."""
    errors = (e for e in _validator(canonical(name)).iter_errors(obj) if e.validator not in skip)
    return [_describe(e) for e in sorted(errors, key=lambda e: list(map(str, e.absolute_path)))]


# What a reader of an output format lets pass that the write check refuses: a later minor
# version may add fields, and engines, effects or methods this release does not know.
LATER_MINOR = frozenset({"additionalProperties", "enum"})


def validate(obj, name: str, where: str, required: bool = True, strict: bool = True) -> dict:
    """check_format, then the schema: the first violation is refused as a FormatError.
    ``required=False``: a document without the format key was written before files named their
    format (or by hand); it is left to its reader's own field checks, not held to the schema.
    ``strict=False`` (readers of outputs): fields and values a later minor version may add
    pass; what this version needs must still be there with its type."""
    check_format(obj, name, where, required)
    if not required and isinstance(obj, dict) and "format" not in obj:
        return obj
    found = problems(obj, name, skip=frozenset() if strict else LATER_MINOR)
    if found:
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        raise FormatError(f"{where}: {found[0]}{more}")
    return obj


def _describe(err) -> str:
    path = ".".join(str(p) for p in err.absolute_path)
    if err.validator == "required":
        # one error per missing field, its name the message's first quoted word
        named = re.match(r"^'([^']+)' is a required property", err.message)
        missing = named.group(1) if named else next((k for k in err.validator_value if k not in err.instance), None)
        field = f"{path}.{missing}" if path else str(missing)
        return f"field '{field}' missing"
    if err.validator == "not" and isinstance(err.validator_value, dict) and "required" in err.validator_value:
        # "must not have": the schema says why in the description beside it
        why = err.schema.get("description", "")
        return f"field '{path}.{err.validator_value['required'][0]}' must not be given" + (f" ({why})" if why else "")
    if err.validator == "additionalProperties":
        extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
        field = f"{path}.{extra[0]}" if path and extra else (extra[0] if extra else path)
        return f"field '{field}' is not a field of this format"
    where = f"field '{path}'" if path else "top level"
    got = json.dumps(err.instance)[:60]
    bound = err.validator_value
    if err.validator == "type":
        want = bound if isinstance(bound, str) else " or ".join(bound)
        return f"{where}: must be of type {want}, got {got}"
    words = {"exclusiveMinimum": "must be positive" if bound == 0 else f"must be greater than {bound}",
             "minimum": "must not be negative" if bound == 0 else f"must be at least {bound}",
             "maximum": f"must be at most {bound}", "exclusiveMaximum": f"must be less than {bound}",
             "enum": f"must be one of {', '.join(map(json.dumps, bound))}" if isinstance(bound, list) else "",
             "const": f"must be {json.dumps(bound)}", "minItems": f"must have at least {bound} items",
             "maxItems": f"must have at most {bound} items"}.get(err.validator)
    return f"{where} {words}, got {got}" if words else f"{where}: {err.message}"
