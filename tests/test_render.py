"""Work handed to worker processes (reports/render.py): a figure drawn by the worker is the
figure drawn in process, failures come back with their file, and a page written while
figures are still being drawn links them instead of reading half of nothing."""

import os

import pytest

from deltabench.reports import plots, render
from deltabench.reports.report import Section, write_report


def _figure():
    fig, ax = plots.plt.subplots(1, 2, figsize=(6, 3))
    ax[0].plot([0, 1, 2], [0, 1, 4], label="x")
    ax[0].legend()
    ax[1].set_title("a title the tight layout must fit")
    ax[1].set_xlabel("t s")
    return fig


def test_a_figure_drawn_in_the_worker_is_the_figure_drawn_in_process(tmp_path):
    here = plots.save(_figure(), tmp_path, "here.png")
    with render.in_background() as queue:
        there = plots.save(_figure(), tmp_path, "there.png")
        assert queue.wait() == []
    assert there.read_bytes() == here.read_bytes()


def test_a_failing_figure_is_reported_with_its_path_and_the_others_still_drawn(tmp_path):
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where a folder should be")
    with render.in_background() as queue:
        plots.save(_figure(), blocked, "f.png")
        ok = plots.save(_figure(), tmp_path, "ok.png")
        failures = queue.wait()
    assert len(failures) == 1 and str(blocked / "f.png") in failures[0]
    assert ok.stat().st_size > 1000


def _raises():
    raise ValueError("the field 'x' is negative")


def _dies():
    os._exit(3)


def test_a_job_returns_its_result_or_raises_what_it_raised_or_says_it_died():
    job = render.Job(divmod, 7, 2)
    assert job.result() == (3, 1)
    job.close()
    with pytest.raises(RuntimeError, match="ValueError: the field 'x' is negative"):
        render.Job(_raises).result()
    with pytest.raises(RuntimeError, match="exit code 3"):
        render.Job(_dies).result()


def test_a_page_written_while_a_figure_is_drawn_links_it(tmp_path):
    png = tmp_path / "sub" / "late.png"
    page = write_report(tmp_path, "t", [Section("s", figures=[png])], {}, pending=frozenset({png}))
    html = page["index"].read_text()
    assert "src='sub/late.png'" in html and "base64" not in html
