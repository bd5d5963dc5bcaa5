"""The documentation site builds, strictly: a warning (a broken link or reference, a page in
no table of contents, a docstring the API reference cannot render, a schema field without
words) fails the suite, so the site cannot drift from the code it is built from."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _build(src: Path, out: Path) -> subprocess.CompletedProcess:
    # README.md's command, plus --keep-going (every warning, not the first) and the doctrees beside
    # the output, so that parallel runs do not share them
    return subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           "-d", str(out / ".doctrees"), str(src), str(out)],
                          capture_output=True, text=True, timeout=600)


def test_the_site_builds_with_warnings_as_errors(tmp_path):
    r = _build(DOCS, tmp_path / "html")
    assert r.returncode == 0, r.stderr[-4000:]
    index = (tmp_path / "html" / "index.html").read_text()
    for page in ("getting-started/index", "conventions", "formats/index", "cli", "api"):
        assert f'href="{page}.html"' in index, page
    assert "deltabench estimate" in (tmp_path / "html" / "cli.html").read_text()  # from the parser


def test_a_broken_link_fails_the_build(tmp_path):
    """The same configuration on a page whose one link points nowhere: the build fails."""
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(DOCS / "conf.py", src / "conf.py")
    shutil.copytree(DOCS / "_ext", src / "_ext")
    (src / "index.md").write_text("# Title\n\nSee [the formats](formats/nowhere.md).\n")
    r = _build(src, tmp_path / "html")
    assert r.returncode != 0 and "nowhere" in r.stderr
