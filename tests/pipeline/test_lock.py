"""The campaign lock: a second command on the same campaign is refused, names the holder and
writes nothing; a holder that ends (even killed) leaves no stale lock."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phenofuse.cli import app
from phenofuse.config import CampaignConfig
from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.exit_codes import EXIT_LOCKED
from phenofuse.pipeline.lock import LOCK_NAME, CampaignLocked, campaign_lock
from phenofuse.pipeline.runner import run_campaign

#: Another process: takes the lock of argv[1] for argv[2], says so, holds it until stdin ends.
HOLDER = """
import sys
from phenofuse.pipeline.lock import campaign_lock
with campaign_lock(sys.argv[1], sys.argv[2]):
    print("locked", flush=True)
    sys.stdin.read()
"""


@pytest.fixture
def hold():
    """Start a process holding a folder's lock: ``hold(folder, what) -> Popen``."""
    procs: list[subprocess.Popen] = []

    def start(folder: Path, what: str = "run") -> subprocess.Popen:
        proc = subprocess.Popen(
            [sys.executable, "-c", HOLDER, str(folder), what],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        procs.append(proc)
        assert proc.stdout.readline() == "locked\n"
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)


def _locked_by(folder: Path) -> CampaignLocked:
    with pytest.raises(CampaignLocked) as info, campaign_lock(folder, "analyse"):
        pytest.fail("acquired a lock another process holds")
    return info.value


def test_a_second_process_is_refused_and_told_who_holds_it(tmp_path, hold):
    folder = tmp_path / "results"
    proc = hold(folder, "run")
    exc = _locked_by(folder)
    assert exc.holder.pid == proc.pid and exc.holder.what == "run"
    assert exc.holder.host == socket.gethostname() and exc.holder.since[:2] == "20"
    assert exc.folder == folder.resolve()
    message = str(exc)
    assert str(folder) in message and "'phenofuse run'" in message
    assert f"pid {proc.pid} on {socket.gethostname()}, since {exc.holder.since}" in message
    assert f"stop process {proc.pid} and" in message  # this host: no "on HOST" after it
    proc.stdin.close()  # the holder finishes
    assert proc.wait(10) == 0
    assert not (folder / LOCK_NAME).exists()  # removed on release
    with campaign_lock(folder, "run") as me:
        assert me.pid == os.getpid() and me.what == "run"


def test_a_killed_holder_leaves_no_stale_lock(tmp_path, hold):
    folder = tmp_path / "results"
    proc = hold(folder, "run")
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert str(proc.pid) in (folder / LOCK_NAME).read_text()  # its file is left behind ...
    with campaign_lock(folder, "run") as me:  # ... but not its lock
        assert me.pid == os.getpid()
        assert str(os.getpid()) in (folder / LOCK_NAME).read_text()


def test_the_lock_is_reentrant_within_a_process(tmp_path, hold):
    folder = tmp_path / "results"
    with campaign_lock(folder, "run"):
        with campaign_lock(folder, "analyse") as inner:  # run's own analysis: no deadlock
            assert inner.what == "run"  # the first holder's description stays
        # still held after the inner release: another process is refused
        other = subprocess.run(
            [sys.executable, "-c", HOLDER, str(folder), "run"],
            input="",
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert other.returncode != 0 and "CampaignLocked" in other.stderr
        assert f"pid {os.getpid()}" in other.stderr
    assert not folder.exists()  # the lock made the folder; it stayed empty: removed
    hold(folder).stdin.close()  # released: another process takes it


@pytest.fixture
def campaign(tmp_path) -> Path:
    return tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=2)


def test_a_second_run_is_refused_and_writes_nothing(campaign, hold):
    run_campaign(campaign, workers=1, progress=False, report=False, analyse=False)
    out = CampaignConfig.load(campaign).output_dir
    before = {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in out.iterdir()}
    proc = hold(out, "run")
    runner = CliRunner()
    res = runner.invoke(app, ["run", str(campaign), "-j", "1", "--no-progress"])
    assert res.exit_code == EXIT_LOCKED == 3, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)  # no traceback
    text = " ".join(res.output.split())  # rich wraps long lines
    assert text.startswith("error: ") and text.count("error") == 1, res.output
    assert str(out) in text and f"pid {proc.pid}" in text and "since" in text
    assert f"stop process {proc.pid}" in text and "wait for it to finish" in text
    assert "Traceback" not in res.output
    after = {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in out.iterdir()}
    after.pop(LOCK_NAME)  # the holder's
    assert after == before  # results.duckdb, run.log, ... untouched
    # the analysis is refused too, and the readers of the store: a run holds it open
    for command in (["analyse"], ["export", "--format", "wide"], ["report"]):
        res = runner.invoke(app, [*command, str(campaign)])
        text = " ".join(res.output.split())
        assert res.exit_code == EXIT_LOCKED and f"pid {proc.pid}" in text, (command, res.output)
        assert "Traceback" not in res.output
    assert not (out / "export").exists() and not (out / "report").exists()
    proc.stdin.close()
    proc.wait(10)
    res = runner.invoke(app, ["run", str(campaign), "-j", "1", "--no-progress", "--no-report"])
    assert res.exit_code == 0, res.output  # the holder is gone: the run goes ahead


def test_a_run_ends_with_its_analysis_and_releases_the_lock(campaign):
    summary = run_campaign(campaign, workers=1, progress=False, report=False, analyse=True)
    out = summary.output_dir
    assert (out / "analysis").is_dir() and (out / "results.duckdb").is_file()
    assert not (out / LOCK_NAME).exists()
    with campaign_lock(out, "run"):
        pass
