"""fishlab reproduce's runner: progress per cell, the stall watchdog, no TCP warnings from the kernel."""

import os
import time

import nbformat
import pytest

from fishlab import reproduce as rp


def _notebook(folder, name, sources):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell("# test")] + [nbformat.v4.new_code_cell(s) for s in sources]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = folder / name
    nbformat.write(nb, path)
    return path


def test_cpu_seconds_reads_proc():
    if not os.path.exists("/proc/self/stat"):
        pytest.skip("no /proc on this system: the watchdog keeps only its heartbeat")
    start = rp._cpu_seconds(os.getpid())
    t = time.process_time()
    while time.process_time() - t < 0.3:
        pass
    assert rp._cpu_seconds(os.getpid()) - start >= 0.2
    assert rp._cpu_seconds(2**22 + 12345) is None and rp._cpu_seconds(None) is None


def test_watchdog_counts_output_and_cpu_as_activity():
    w = rp.StallWatchdog(lambda: os.getpid(), timeout=5.0, poll=1.0)
    w.cell_started_at(3, 2)
    assert not w.check(now=w.last_activity + 4.0) and w.stalled is None
    w.activity()
    assert not w.check(now=w.last_activity + 1.0)


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="the stall watchdog reads /proc")
def test_a_silent_idle_cell_fails_with_its_number_and_a_busy_one_does_not(tmp_path, monkeypatch, capfd):
    busy = "import time\nt = time.time()\nwhile time.time() - t < 6:\n    pass"  # silent but computing
    path = _notebook(tmp_path, "99_stall.ipynb", ["x = 1", busy, "import time\ntime.sleep(120)", "y = 2"])
    monkeypatch.setattr(rp, "notebooks", lambda: [path])
    monkeypatch.setattr(rp, "NOTEBOOK_DIR", tmp_path)
    for name in ("FISHLAB_RESULTS", "FISHLAB_HEADLESS"):  # reproduce sets them: restore after the test
        monkeypatch.setenv(name, os.environ.get(name, ""))
    start = time.monotonic()
    stalled = r"99_stall.ipynb: stalled in cell 3 .*no output and no kernel CPU.*on both attempts"
    with pytest.raises(RuntimeError, match=stalled):
        rp.reproduce(tmp_path / "results", stall_timeout=3.0)
    assert time.monotonic() - start < 90  # two attempts
    assert (tmp_path / "results" / "notebooks" / "99_stall.ipynb").exists()  # kept for inspection
    err = capfd.readouterr().err
    assert "TCP" not in err  # the kernel runs on IPC transport: no unencrypted-TCP warnings
    assert "99_stall.ipynb" in err and "cell" in err  # the per-notebook progress bar


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="the stall watchdog reads /proc")
def test_a_notebook_that_stalls_once_runs_again_with_a_fresh_kernel(tmp_path, monkeypatch, capfd):
    marker = tmp_path / "stalled-once"
    once = (f"import os, time\nif not os.path.exists({str(marker)!r}):\n"
            f"    open({str(marker)!r}, 'w').close()\n    time.sleep(120)")  # fmt: skip
    path = _notebook(tmp_path, "98_once.ipynb", ["x = 1", once, "y = 2"])
    monkeypatch.setattr(rp, "notebooks", lambda: [path])
    monkeypatch.setattr(rp, "NOTEBOOK_DIR", tmp_path)
    for name in ("FISHLAB_RESULTS", "FISHLAB_HEADLESS"):
        monkeypatch.setenv(name, os.environ.get(name, ""))
    summary = rp.reproduce(tmp_path / "results", stall_timeout=3.0)
    assert summary.is_file() and marker.exists()
    done = nbformat.read(tmp_path / "results" / "notebooks" / "98_once.ipynb", as_version=4)
    assert [c.get("execution_count") for c in done.cells if c.cell_type == "code"] == [1, 2, 3]
    said = capfd.readouterr()
    assert "stalled in cell 2" in said.out + said.err and "running it again with a fresh kernel" in said.out


def test_stall_timeout_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="stall_timeout"):
        rp.reproduce(tmp_path, stall_timeout=0.0)


def test_keep_going_runs_every_cell_and_the_summary_lists_failures_and_provenance(tmp_path, monkeypatch):
    table = ("import os, pathlib\nout = pathlib.Path(os.environ['FISHLAB_RESULTS']) / 'tables'\n"
             "(out / '97_keep.md').write_text('## A table (notebook 97)\\n\\n| a |\\n|---|\\n| 1 |\\n')")
    fast = "import os\nassert os.environ['FISHLAB_FAST'] == '1'"
    claim = "assert x == 2, 'a claim that does not hold'"
    path = _notebook(tmp_path, "97_keep.ipynb", ["x = 1", claim, table, fast])
    monkeypatch.setattr(rp, "notebooks", lambda: [path])
    monkeypatch.setattr(rp, "NOTEBOOK_DIR", tmp_path)
    for name in ("FISHLAB_RESULTS", "FISHLAB_HEADLESS", "FISHLAB_FAST"):
        monkeypatch.setenv(name, os.environ.get(name, ""))
    monkeypatch.setenv("FISHLAB_FAST", "0")
    results = tmp_path / "results"
    (results / "tables").mkdir(parents=True)
    (results / "tables" / "96_stale.md").write_text("## A table no run recorded\n\nold\n")
    with pytest.raises(rp.FailedCellsError) as err:
        rp.reproduce(results, fast=True, keep_going=True)
    assert err.value.failures == [("97_keep.ipynb", 2, "AssertionError: a claim that does not hold")]
    assert os.environ["FISHLAB_FAST"] == "0"  # --fast's variable is the run's only
    summary = err.value.summary.read_text()
    assert "| 97_keep.ipynb | 2 | AssertionError: a claim that does not hold |" in summary
    lines = summary.splitlines()
    head = lines.index("## A table (notebook 97)")
    assert lines[head + 2].startswith("*97_keep ran with robot ") and "Table I" in lines[head + 2]
    assert "(fast mode: shortened horizons)" in lines[head + 2]
    stale = lines.index("## A table no run recorded")
    assert lines[stale + 2] == "*Robot and scaling unknown: no run of fishlab reproduce recorded this table.*"
    assert lines[2].startswith("Run with robot ") and "Table I" in lines[2]


def test_reproduce_fast_writes_into_its_own_folder(tmp_path, monkeypatch, capsys):
    from fishlab.cli import main

    monkeypatch.setenv("FISHLAB_RESULTS", str(tmp_path))
    assert main(["reproduce", "--fast", "--only", "no-such-notebook"]) == 2
    assert "no notebook matches" in capsys.readouterr().err
    assert (tmp_path / "fast").is_dir()  # never over the full run's results
