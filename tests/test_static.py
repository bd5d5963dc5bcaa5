"""The linter over the whole tree, as CI runs it (ruff, configured in pyproject.toml; installed
with the test extra): unused imports, undefined names, closures over loop variables, lines
past 120 characters."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    p = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)], capture_output=True,
                       text=True, cwd=ROOT)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
