"""The getting-started pages' commands run as shown, on shortened inputs.

The convention of the pages in docs/getting-started/ (MyST Markdown):

* A ```{code-block} console``` block is runnable. A line starting with ``$ `` is a command,
  a line starting with ``> `` continues it (the shell's secondary prompt), any other line is
  the output of the command before it.
* A ```{code-block}``` block of another language (json, python) with ``:caption: NAME`` is
  a file the reader saves as NAME: it is written to the page's folder where it appears,
  before the commands after it.
  Every JSON block of the pages that names a format (``"format": "deltabench.X/1"``) must
  follow that format's schema.
* A plain ```bash``` block holds the README's two commands (install + main job, tests); they
  are not run here (pip, pytest and the full main job) but must be exactly README.md's.

Each page runs in a folder of its own, its commands in page order, so a command finds the
files the ones before it wrote. A command goes through bash (globs, loops, quoting, the
reader's shell) with ``deltabench`` defined as a shell function that records its arguments;
each recorded call then runs in this process through ``deltabench.app.main.main`` (no
interpreter start-up, the compiled kernels loaded once) and must exit 0. ``python`` in a
command is this interpreter; a ``dask`` command (a scheduler or worker that runs until
stopped) is not run. Shortened inputs: ``--duration`` of an experiment or a campaign is 2 s,
a simulation 0.3 s, an excitation 3 s (one optimiser start of 30 iterations), a campaign runs
one seed in this process (``--executor serial``) and
``--scheduler ADDRESS`` becomes an in-process dask cluster (``--executor dask``).

Output shown after ``ls DIR`` must be exactly DIR's files (in any layout); output shown after
any other command that is not ``deltabench`` must be its output, line for line. The numbers
the pages quote from full-length runs are not checked here (the inputs are shortened).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ROOT / "docs" / "getting-started"
PAGE_NAMES = ("index", "own-logs", "own-robot", "fleet")

# `deltabench` as a shell function: each call's arguments, NUL-separated, in a numbered file
SHIM = ('__n=0\n'
        'deltabench() { __n=$((__n + 1)); printf "%s\\0" "$@" > "$DOCS_ARGV/$(printf %04d "$__n")"; }\n'
        'python() { "$DOCS_PYTHON" "$@"; }\n')


def blocks(path: Path) -> list[tuple[str, dict, list[str]]]:
    """(info string, directive options, content lines) of every fenced block, in order."""
    out, lines, k = [], path.read_text(encoding="utf-8").splitlines(), 0
    while k < len(lines):
        m = re.match(r"^```(\S.*)?$", lines[k])
        k += 1
        if not m:
            continue
        info, opts, body = (m.group(1) or "").strip(), {}, []
        while k < len(lines) and lines[k] != "```":
            body.append(lines[k])
            k += 1
        k += 1
        if info.startswith("{"):  # a directive: its :name: value options, then a blank line
            while body and body[0].startswith(":"):
                key, _, value = body.pop(0)[1:].partition(":")
                opts[key.strip()] = value.strip()
            if body and not body[0].strip():
                body.pop(0)
        out.append((info, opts, body))
    return out


def commands(body: list[str]) -> list[tuple[str, list[str]]]:
    """(command, output lines) of a console block."""
    out: list[tuple[str, list[str]]] = []
    for line in body:
        if line.startswith("$ "):
            out.append((line[2:], []))
        elif line.startswith("> ") and out and not out[-1][1]:
            out[-1] = (out[-1][0] + "\n" + line[2:], [])
        elif line.strip():
            assert out, f"output before any command: {line!r}"
            out[-1][1].append(line)
    return out


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Fresh machine", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", section, flags=re.S)]


def _set(argv: list[str], option: str, value: str) -> list[str]:
    if option in argv:
        k = argv.index(option)
        return argv[:k + 1] + [value] + argv[k + 2:]
    return argv + [option, value]


def shortened(argv: list[str]) -> list[str]:
    verb = argv[0]
    assert verb != "run", "the getting-started pages run no main job (tests/test_cli.py runs it)"
    if verb == "experiment":
        argv = _set(argv, "--duration", "2")
    elif verb == "simulate":
        argv = _set(argv, "--duration", "0.3")
    elif verb == "excite":
        argv = _set(_set(_set(argv, "--duration", "3"), "--starts", "1"), "--maxiter", "30")
    elif verb == "campaign":
        argv = _set(_set(argv, "--duration", "2"), "--seeds", "0")
    elif verb == "virtual-fleet":  # two robots, two days, one change on day 2
        argv = _set(_set(_set(_set(argv, "--duration", "3"), "--robots", "2"), "--days", "2"),
                    "--changes", "robot-2=payload_mass@2")
    if verb in ("campaign", "virtual-fleet", "monitor"):
        if "--scheduler" in argv:  # no cluster here: the same dask path, in-process
            k = argv.index("--scheduler")
            argv = argv[:k] + ["--executor", "dask", "--workers", "1"] + argv[k + 2:]
        elif "--executor" not in argv:
            argv += ["--executor", "serial"]
    return argv


def run_command(cmd: str, shown: list[str], cwd: Path, argv_dir: Path) -> None:
    from deltabench.app.main import main

    words = cmd.split()  # the first words: the program, for ls its folder
    assert words[:3] not in (["python", "-m", "pip"], ["python", "-m", "pytest"]), cmd
    if words[0] == "dask":
        return
    for f in argv_dir.iterdir():
        f.unlink()
    env = dict(os.environ, DOCS_ARGV=str(argv_dir), DOCS_PYTHON=sys.executable)
    r = subprocess.run(["bash", "-c", SHIM + cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"{cmd}\n{r.stderr}"
    calls = [f.read_bytes().decode().split("\0")[:-1] for f in sorted(argv_dir.iterdir())]
    for argv in calls:
        argv = shortened(argv)
        assert main(argv) == 0, f"deltabench {' '.join(argv)} (from: {cmd})"
    if shown and not calls:
        if words[0] == "ls":
            listed = sorted(p.name for p in (cwd / words[1]).iterdir() if not p.name.startswith("."))
            assert sorted(" ".join(shown).split()) == listed, cmd
        else:
            assert [ln.rstrip() for ln in r.stdout.splitlines()] == [ln.rstrip() for ln in shown], cmd


def run_page(name: str, folder: Path, argv_dir: Path) -> None:
    for info, opts, body in blocks(PAGES / f"{name}.md"):
        if info.startswith("{code-block}") and info != "{code-block} console" and "caption" in opts:
            (folder / opts["caption"]).write_text("\n".join(body) + "\n", encoding="utf-8")
        elif info == "{code-block} console":
            for cmd, shown in commands(body):
                run_command(cmd, shown, folder, argv_dir)


@pytest.mark.parametrize("name", [n for n in PAGE_NAMES if n != "index"])
def test_page_commands_run(name, tmp_path, monkeypatch):
    folder, argv_dir = tmp_path / "work", tmp_path / "argv"
    folder.mkdir()
    argv_dir.mkdir()
    monkeypatch.chdir(folder)  # the verbs' relative paths are the page's folder
    run_page(name, folder, argv_dir)
    if name == "own-logs":  # the fields the page reads out of each output
        est = json.loads((folder / "est" / "estimate.json").read_text())
        assert {"parameters", "base_parameters", "fit", "status", "converged", "message", "notes", "warnings",
                "identifiability", "history", "assumptions", "prior", "model"} <= set(est)
        assert est["base_parameters"]["count"] == 13
        m_arm = est["parameters"]["m_arm"]
        assert {"value", "std", "std_data", "std_prior", "initial", "unit", "verdict"} <= set(m_arm)
        val = json.loads((folder / "val" / "validation.json").read_text())["files"][0]
        assert val["prediction"] == "closed-loop replay"
        assert val["rms_torque_residual_lowpass_Nm"] < 0.1 * val["rms_torque_residual_lowpass_initial_Nm"]
        diag = json.loads((folder / "diag" / "diagnosis.json").read_text())
        assert {"status", "verdict", "gap", "rigid_body_changes", "effects"} <= set(diag)
        assert diag["status"] == "explained" and diag["rigid_body_changes"]
        assert "could_also_be" in diag["rigid_body_changes"][0]
    if name == "own-robot":
        rec = json.loads((folder / "diag-cad" / "diagnosis.json").read_text())
        assert "payload_mass" in rec["rigid_body_changes"][0]["could_also_be"]
        assert json.loads((folder / "diag" / "diagnosis.json").read_text())["rigid_body_changes"] == []
        # the compact robot: its CAD's robot file, compared on every engine, estimated in its geometry
        robot = json.loads((folder / "compact-cad" / "compact-delta.json").read_text())
        assert {"arm", "forearm", "rod", "platform"} <= set(robot["bodies"])
        cmp = json.loads((folder / "compare-compact" / "results.json").read_text())
        assert cmp["robot"]["geometry"]["L_arm"] == 0.25 and not cmp["engine_failures"]
        est = json.loads((folder / "compact-est" / "estimate.json").read_text())
        assert est["model"]["geometry"]["L_arm"] == 0.25 and est["base_parameters"]["count"] == 13
        # the robot without rods: 5 base parameters, no rod mass
        est = json.loads((folder / "flat-est" / "estimate.json").read_text())
        assert est["model"]["geometry"]["rods"] is False and est["base_parameters"]["count"] == 5
        assert "m_rod" not in est["parameters"]


def test_install_and_test_commands_are_the_readmes():
    shown = [("\n".join(body)).strip() for name in PAGE_NAMES for info, _, body in blocks(PAGES / f"{name}.md")
             if info == "bash"]
    assert shown == readme_commands() == ['python -m pip install -e ".[all]" && deltabench run',
                                          "python -m pytest -q"]


def test_json_examples_follow_their_formats():
    from deltabench.formats import validate

    seen = 0
    for name in PAGE_NAMES:
        for info, _, body in blocks(PAGES / f"{name}.md"):
            if info in ("json", "{code-block} json"):
                obj = json.loads("\n".join(body))
                fmt = re.fullmatch(r"deltabench\.(\w+)/\d+", obj.get("format", ""))
                if fmt:
                    validate(obj, fmt.group(1), f"{name}.md")
                    seen += 1
    assert seen >= 2


def test_an_unreachable_home_is_refused_as_the_page_says(tmp_path, monkeypatch):
    """own-robot.md shows the refusal of its compact robot with home out of reach."""
    from deltabench.app.main import main

    body = next(b for _, o, b in blocks(PAGES / "own-robot.md") if o.get("caption") == "compact.json")
    robot = json.loads("\n".join(body))
    robot["geometry"].update(home=[0, 0, -1.5])
    monkeypatch.chdir(tmp_path)
    Path("compact.json").write_text(json.dumps(robot))
    with pytest.raises(SystemExit) as exc:
        main(["info", "--robot", "compact.json"])
    page = (PAGES / "own-robot.md").read_text()
    assert str(exc.value.code) == re.search(r"```text\n(deltabench: compact\.json: .*)\n```", page).group(1)
