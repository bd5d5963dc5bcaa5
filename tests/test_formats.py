"""The file formats: shipped schemas, the format key of every JSON written, readers refusing
other kinds and unknown versions with the field's name, the documented examples accepted.

The schemas are checked against real outputs everywhere in the suite: conftest sets
deltabench.files.CHECK_FORMATS, so every JSON a test makes a verb write is validated before
it is written (test_the_write_check_is_on below proves it is on and can fail).
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from deltabench import formats
from deltabench.app.main import main
from deltabench.engines.model.description import RobotDescription, default_mass_properties_file
from deltabench.engines.model.geometry import D3S800
from deltabench.engines.model.robot_file import read_robot_file
from deltabench.files import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS / "_ext"))
from schema_table import rows_of  # noqa: E402 - the docs' own directive: what the pages render


@pytest.mark.parametrize("name", sorted(formats.FORMATS))
def test_every_format_has_a_valid_schema_that_describes_every_field(name):
    s = formats.schema(name)
    Draft202012Validator.check_schema(s)
    assert s["$id"].endswith(f"/{name}/{formats.FORMATS[name]}")
    assert s["properties"]["format"]["const"] == formats.format_id(name)
    rows = list(rows_of(s, s))
    assert rows and all(desc for _, _, _, desc in rows), [p for p, _, _, d in rows if not d]


def test_every_engine_enum_lists_the_registrys_engines():
    """The schemas' engine fields name exactly the registry's engines (a new engine's outputs
    would otherwise be refused by their own write check)."""
    from deltabench.engines.registry import available, exact_engine

    found = []

    def walk(node, where):
        if isinstance(node, dict):
            for k, v in node.items():
                if k == "enum" and exact_engine() in v:
                    found.append((where, v))
                walk(v, f"{where}.{k}")
        elif isinstance(node, list):
            for v in node:
                walk(v, where)

    for name in formats.FORMATS:
        walk(formats.schema(name), name)
    assert found and all(sorted(v) == sorted(available()) for _, v in found), found


def test_the_write_check_is_on_and_refuses_a_document_that_leaves_its_format(tmp_path):
    from deltabench.files import CHECK_FORMATS

    assert CHECK_FORMATS in __import__("os").environ
    with pytest.raises(formats.FormatError, match="field 'bodies' missing"):
        atomic_write_json(tmp_path / "m.json", {"name": "x"}, "mass_properties")
    assert not (tmp_path / "m.json").exists()


def _real_mass_properties() -> dict:
    return json.loads(default_mass_properties_file().read_text())


def _run(argv, capsys):
    """main's exit code and stderr; an input refused before the verb starts leaves as the
    SystemExit whose message the interpreter prints (exit 1), as for a user."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            raise
        print(exc.code, file=sys.stderr)
        code = 1
    return code, capsys.readouterr().err


def _robot(**changes) -> dict:
    return {"format": formats.format_id("robot"), "name": "my-d3s800", "geometry": D3S800.to_dict(), **changes}


BROKEN = [  # (option, the real file it starts from, the break, what the refusal must name)
    ("--mass-properties", _real_mass_properties, lambda d: d["bodies"]["arm"].pop("mass"), "bodies.arm.mass"),
    ("--mass-properties", _real_mass_properties, lambda d: d["bodies"]["platform"].update(mass="heavy"),
     "bodies.platform.mass"),
    ("--mass-properties", _real_mass_properties, lambda d: d.update(format="deltabench.mass_properties/2"),
     "version 2"),
    ("--mass-properties", _real_mass_properties, lambda d: d.update(format="deltabench.estimate/1"),
     "deltabench.estimate file"),
    ("--robot", _robot, lambda d: d["geometry"].pop(next(iter(d["geometry"]))), "geometry."),
    ("--robot", _robot, lambda d: d.update(rods="yes"), "rods"),
    ("--robot", _robot, lambda d: d.update(wheels=3), "wheels"),
    ("--robot", _robot, lambda d: d.update(format="deltabench.robot/9"), "version 9"),
]


@pytest.mark.parametrize("option, make, edit, field", BROKEN)
def test_a_broken_input_file_is_refused_with_its_field(tmp_path, capsys, option, make, edit, field):
    data = make()
    edit(data)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    code, err = _run(["info", option, bad], capsys)
    assert code == 1 and str(bad) in err and field in err and "Traceback" not in err


def test_a_robot_file_with_a_non_finite_length_names_the_field(tmp_path):
    data = _robot()
    key = next(k for k, v in data["geometry"].items() if isinstance(v, float))
    text = json.dumps(data).replace(json.dumps(data["geometry"][key]), "NaN", 1)
    bad = tmp_path / "robot.json"
    bad.write_text(text)
    with pytest.raises(ValueError, match=rf"geometry\.{key}"):
        read_robot_file(bad)


def test_a_robot_file_with_bodies_gives_those_bodies(tmp_path):
    bodies = _real_mass_properties()["bodies"]
    bodies["platform"] = {**bodies["platform"], "mass": bodies["platform"]["mass"] + 0.5}
    path = tmp_path / "robot.json"
    path.write_text(json.dumps(_robot(bodies=bodies)))
    desc = read_robot_file(path)
    assert desc.bodies["platform"].mass == pytest.approx(RobotDescription.default().bodies["platform"].mass + 0.5)


def test_schema_verb_lists_prints_and_writes(tmp_path, capsys):
    assert main(["schema"]) == 0
    listing = capsys.readouterr().out
    assert all(formats.format_id(n) in listing for n in formats.FORMATS)
    assert main(["schema", "model", "--out", str(tmp_path)]) == 0  # an alias: model.json's format
    printed = json.loads(capsys.readouterr().out)
    assert printed == formats.schema("mass_properties")
    assert json.loads((tmp_path / "mass_properties.schema.json").read_text()) == printed
    with pytest.raises(SystemExit):  # argparse's own refusal, exit 2, with the known names
        main(["schema", "wheel"])


# a path outside the repository, or the contract folder it once pointed to, named in prose
OUTSIDE = re.compile(r"\.\./shared|\bshared/spec\b|\bspec/[\w-]+\.md|\bthe spec\b|\bspec's\b|\(spec\)|\bspec:")


def test_nothing_refers_to_a_path_outside_the_repository():
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    found = []
    for name in files:
        path = ROOT / name
        if path == Path(__file__).resolve() or path.suffix in {".png", ".step", ".stl", ".glb", ".npz"}:
            continue  # this file names the pattern it looks for; binaries
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        found += [f"{name}:{n}: {line.strip()}" for n, line in enumerate(text.splitlines(), 1) if OUTSIDE.search(line)]
    assert not found, "\n".join(found)


def _example(page: str, name: str) -> str:
    """The text of the code block ``:name: NAME`` of a documentation page."""
    text = (DOCS / page).read_text()
    m = re.search(rf"```{{code-block}} \w+\n:name: {re.escape(name)}\n\n(.*?)\n```", text, re.S)
    assert m, f"{page}: no code block named {name}"
    return m.group(1) + "\n"


def test_the_documented_examples_are_files_the_verbs_accept(tmp_path, capsys):
    """What a user who read only docs/formats writes: the robot file of its example, and a
    measurement in the columns and with the sidecar of its examples."""
    import numpy as np

    from deltabench.estimation.measurement import load

    robot = tmp_path / "robot.json"
    robot.write_text(_example("formats/robot.md", "example-robot-file"))
    assert _run(["info", "--robot", robot], capsys)[0] == 0

    csv_text = _example("formats/measurement.md", "example-measurement-csv")
    sidecar = _example("formats/measurement.md", "example-measurement-sidecar")
    short = tmp_path / "short.csv"
    short.write_text(csv_text)
    short.with_suffix(".json").write_text(sidecar)
    rows = len(csv_text.splitlines()) - 1
    assert len(load(short).t) == rows  # the example itself reads as it stands

    # the example's columns, filled with a virtual experiment long enough to fit (its gains are
    # the sidecar's); velocities as a logger differentiates its encoder
    assert _run(["experiment", "--duration", "2", "--seed", "5", "--name", "v", "--out", tmp_path], capsys)[0] == 0
    with open(tmp_path / "v.csv") as f:
        header = f.readline().strip().split(",")
    data = dict(zip(header, np.loadtxt(tmp_path / "v.csv", delimiter=",", skiprows=1).T))
    for j in "123":
        data[f"qd{j}"] = np.gradient(data[f"q{j}"], data["t"])
    columns = csv_text.splitlines()[0].split(",")
    log = tmp_path / "mylog.csv"
    np.savetxt(log, np.column_stack([data[c] for c in columns]), delimiter=",", header=",".join(columns),
               comments="", fmt="%.9g")
    log.with_suffix(".json").write_text(sidecar)
    code, err = _run(["estimate", log, "--robot", robot, "--out", tmp_path / "est"], capsys)
    assert code == 0, err
    record = json.loads((tmp_path / "est" / "estimate.json").read_text())
    assert record["status"] == "ok"

    # from a later minor version (a field and an engine this release does not know): read; the
    # write check, which holds this release's writers to this release's schema, would refuse it
    from deltabench.estimation.workflow import read_estimate

    later_minor = {**record, "engine": "an-engine-of-1.9", "field_of_1_9": 1}
    (tmp_path / "minor.json").write_text(json.dumps(later_minor))
    assert read_estimate(tmp_path / "minor.json")["field_of_1_9"] == 1
    with pytest.raises(formats.FormatError, match="field_of_1_9"):
        formats.validate(later_minor, "estimate", "minor.json")
    del later_minor["parameters"]  # what this release needs is still required
    (tmp_path / "minor.json").write_text(json.dumps(later_minor))
    with pytest.raises(formats.FormatError, match="field 'parameters' missing"):
        read_estimate(tmp_path / "minor.json")

    # the same estimate from a later major version: validate refuses it, naming the version
    (tmp_path / "later.json").write_text(json.dumps({**record, "format": "deltabench.estimate/7"}))
    code, err = _run(["validate", tmp_path / "later.json", log, "--out", tmp_path / "val"], capsys)
    assert code == 1 and "version 7 of deltabench.estimate" in err and "Traceback" not in err


@pytest.mark.parametrize("script, argv, written, fmt", [
    ("bench_engines", ["--engines", "fastpath", "--duration", "0.2"], "bench_engines.json", "bench"),
    ("convergence", ["--engines", "fastpath"], "convergence.json", "convergence"),
    ("bench_foundation", ["--repeat", "1", "--skip-reference"], "bench_foundation.json", "bench"),
    ("bench_estimation", ["--duration", "1", "--engines", "fastpath", "--no-baselines"], "bench_estimation.json",
     "bench"),
    ("bench_diagnosis", ["--no-sweep"], "bench_diagnosis.json", "bench"),
])
def test_the_benchmark_scripts_write_their_formats(tmp_path, script, argv, written, fmt):
    """The benchmark outputs no verb test writes, on their shortest settings (8-17 s each on
    the 2-core machine): the write check validates them, and they name their format."""
    import importlib

    module = importlib.import_module(f"deltabench.benchmarks.{script}")
    assert module.main([*argv, "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / written).read_text())
    assert doc["format"] == formats.format_id(fmt) and not formats.problems(doc, fmt)
