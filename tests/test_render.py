"""Work handed to worker processes (reports/render.py): a figure drawn by the worker is the
figure drawn in process, failures come back with their file, and a page written while
figures are still being drawn links them instead of reading half of nothing."""

import json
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


def test_figures_the_worker_has_not_taken_are_drawn_by_the_waiting_caller(tmp_path):
    """wait() draws, from the end of the queue, what the worker has not started: each file is
    the one drawn in process, and a failure there is reported as the worker's are."""
    here = plots.save(_figure(), tmp_path, "here.png")
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where a folder should be")
    with render.in_background() as queue:
        there = [plots.save(_figure(), tmp_path, f"there{k}.png") for k in range(6)]
        plots.save(_figure(), blocked, "last.png")  # drawn by the caller: the worker is still starting
        failures = queue.wait()
        assert not queue.pending()
    assert len(failures) == 1 and str(blocked / "last.png") in failures[0]
    assert all(p.read_bytes() == here.read_bytes() for p in there)


def test_a_path_saved_twice_holds_the_last_figure(tmp_path):
    """The caller draws only what the worker was not handed, from the end: a path saved twice
    is left to the worker, which draws in order, so the later figure is the one on disk."""
    def titled(title):
        fig = _figure()
        fig.axes[0].set_title(title)
        return fig

    want = plots.save(titled("second"), tmp_path, "want.png")
    with render.in_background() as queue:
        plots.save(titled("first"), tmp_path, "same.png")
        for k in range(3):
            plots.save(_figure(), tmp_path, f"other{k}.png")
        same = plots.save(titled("second"), tmp_path, "same.png")
        assert queue.wait() == []
    assert same.read_bytes() == want.read_bytes()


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


def _sigint():
    import signal

    return signal.getsignal(signal.SIGINT)


def test_a_job_returns_its_result_or_raises_what_it_raised_or_says_it_died():
    import signal

    job = render.Job(divmod, 7, 2)
    assert job.result() == (3, 1)
    job.close()
    job = render.Job(_sigint)  # started with Ctrl-C ignored: the main process reports it
    assert job.result() == signal.SIG_IGN
    job.close()
    job = render.Job(os.nice, 0)  # and at a lower priority than the main process
    assert job.result() == min(19, os.nice(0) + render.WORKER_NICENESS)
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


def test_a_page_says_which_figures_failed_and_embeds_no_stale_file(tmp_path):
    stale, gone = tmp_path / "stale.png", tmp_path / "gone.png"
    plots.save(_figure(), tmp_path, "stale.png")  # an earlier run's file at the path
    page = write_report(tmp_path, "t", [Section("s", figures=[stale, gone])], {},
                        failed={stale: "ValueError: no data"})
    html = page["index"].read_text()
    assert "base64" not in html
    assert "stale was not drawn: ValueError: no data" in html and "gone was not drawn: no such file" in html


def test_a_failed_figure_mid_run_fails_the_run_not_the_next_stages(tmp_path, monkeypatch):
    """A figure that cannot be drawn: the stages after it still run, the page says which one
    failed, results.json lists it and the exit code is 1."""
    import importlib

    from deltabench.app import pipeline
    from deltabench.app.stages import cad

    monkeypatch.setattr(cad, "start", lambda ctx: None)
    monkeypatch.setattr(cad, "run", lambda ctx: (Section("CAD (stand-in)", ["ok"]), {"check_problems": []}))
    (tmp_path / "run" / "paper").mkdir(parents=True)
    (tmp_path / "run" / "paper" / "fig09_platform_path.png").mkdir()  # a folder where the file goes

    for key in ("estimation", "identifiability", "diagnosis", "campaign"):  # not what is tested here
        stage = importlib.import_module(f"deltabench.app.stages.{key}")
        monkeypatch.setattr(stage, "run", lambda ctx, key=key: (Section(key, ["stand-in"]),
                                                                {"error": "stand-in (test)"}))
    code = pipeline.run_pipeline(tmp_path / "run", quick=True, engines=("fastpath",))
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert code == 1 and res["failed_stages"] == [] and res["interrupted_in_stage"] is None
    assert {"paper", "paper_pd", "free_swing", "campaign"} <= set(res)  # the stages after the failed figure ran
    assert len(res["figure_failures"]) == 1 and "fig09_platform_path.png" in res["figure_failures"][0]
    assert "fig09_platform_path was not drawn" in (tmp_path / "run" / "index.html").read_text()


def test_results_written_from_fragments_are_the_file_written_whole(tmp_path):
    """The main job serialises a finished stage's results once and writes results.json from
    the fragments after every stage: byte for byte the file json would write."""
    import numpy as np

    from deltabench.files import atomic_write_json, json_text

    res = {"quick": True, "stage": {"a": np.arange(3), "text": "two\nlines", "empty": {}, "none": None},
           "other": [1.5, {"x": []}], "last": "s"}
    whole = atomic_write_json(tmp_path / "whole.json", res, "results").read_bytes()
    parts = atomic_write_json(tmp_path / "parts.json", res, "results",
                              {"stage": json_text(res["stage"]), "last": json_text("s")}).read_bytes()
    assert parts == whole and json.loads(parts)["stage"]["text"] == "two\nlines"
