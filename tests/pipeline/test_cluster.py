"""Running on a real Dask cluster: ``--scheduler tcp://...`` and ``local:N``, and its faults
(a worker killed mid-capture, the scheduler killed mid-run).

The scheduler and the workers are real processes (``python -m dask scheduler|worker``,
loopback only), killed at the end of every test whatever happened.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import duckdb
import pandas as pd
import pytest
from rich.console import Console

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline import executors
from phenofuse.pipeline.executors import (
    SchedulerError,
    capture_slots,
    parse_scheduler,
    worker_threads,
)
from phenofuse.pipeline.exit_codes import EXIT_ABORTED, EXIT_INVALID
from phenofuse.pipeline.runner import run_campaign

QUIET = {"progress": False, "report": False, "analyse": False}
WORKER_FLAGS = ["--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--no-nanny"]


def _traits(out: Path) -> pd.DataFrame:
    return (
        pd.read_parquet(out / "traits.parquet")
        .sort_values(["capture_id", "organ", "trait"])
        .reset_index(drop=True)
    )


def _console() -> tuple[Console, io.StringIO]:
    """A console whose text is kept (the run's notices)."""
    buf = io.StringIO()
    return Console(file=buf, width=300), buf


def _finished_steps(out: Path) -> set[tuple[str, str]]:
    return {(p.parent.parent.name, p.stem) for p in (out / "captures").glob("*/.steps/*.json")}


def _marker(out: Path, capture_id: str, step: str) -> dict:
    return json.loads((out / "captures" / capture_id / ".steps" / f"{step}.json").read_text())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Cluster:
    """A ``dask scheduler`` and its ``dask worker`` processes, and a client of the test's."""

    folder: Path
    scheduler: subprocess.Popen | None = None
    workers: list[subprocess.Popen] = field(default_factory=list)
    address: str = ""
    client: object = None

    def _spawn(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.folder / f"{name}.log").open("w")
        return subprocess.Popen(
            [sys.executable, "-m", "dask", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            cwd=self.folder,
        )

    def start(self, n_workers: int, resources: bool = True) -> Cluster:
        from distributed import Client

        sched_file = self.folder / "scheduler.json"
        self.scheduler = self._spawn(
            "scheduler",
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(sched_file),
        )
        deadline = time.monotonic() + 60
        while not sched_file.exists():
            assert self.scheduler.poll() is None, self.logs()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.05)
        time.sleep(0.05)  # the file is written in one go; let it land
        self.address = json.loads(sched_file.read_text())["address"]
        for i in range(n_workers):
            self.add_worker(f"worker{i}", resources)
        self.client = Client(self.address, timeout=30, set_as_default=False)
        self.client.wait_for_workers(n_workers, timeout=90)
        return self

    def add_worker(self, name: str, resources: bool = True) -> None:
        extra = ["--resources", "capture=1"] if resources else []
        self.workers.append(
            self._spawn(
                name,
                "worker",
                self.address,
                *WORKER_FLAGS,
                *extra,
                "--host",
                "127.0.0.1",
                "--local-directory",
                str(self.folder / name),
            )
        )

    def pids(self) -> dict[str, int]:
        """Worker address -> process id."""
        return self.client.run(os.getpid)

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text()[-3000:]}" for p in self.folder.glob("*.log")
        )

    def stop(self) -> None:
        if self.client is not None:
            try:
                self.client.close(timeout=5)
            except Exception:  # the scheduler may be dead by now
                pass
        for proc in [*self.workers, self.scheduler]:
            if proc is not None and proc.poll() is None:
                proc.kill()
        for proc in [*self.workers, self.scheduler]:
            if proc is not None:
                proc.wait(timeout=30)


@pytest.fixture
def dask_cluster(tmp_path):
    """Start with ``dask_cluster(n_workers, resources=True)``; everything is killed at the
    end of the test."""
    started: list[Cluster] = []

    def start(n_workers: int, resources: bool = True) -> Cluster:
        folder = tmp_path / f"cluster{len(started)}"
        folder.mkdir()
        cluster = Cluster(folder)
        started.append(cluster)
        return cluster.start(n_workers, resources)

    yield start
    for cluster in started:
        cluster.stop()


@pytest.fixture(scope="module")
def tcp_cluster(tmp_path_factory):
    """A scheduler and two workers (``--nthreads 1 --resources capture=1``) shared by the
    tests of this module that do not kill the scheduler (worker start-up, i.e. importing
    phenofuse, costs seconds); killed at the end of the module."""
    cluster = Cluster(tmp_path_factory.mktemp("tcp_cluster"))
    try:
        started = cluster.start(2)
        # import the pipeline on both workers first: a worker still importing when the run
        # starts may get no capture at all (the other one takes them all)
        started.client.run(lambda: __import__("phenofuse.pipeline.steps"))
        yield started
    finally:
        cluster.stop()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> pd.DataFrame:
    """The trait table of the 6-capture campaign (:func:`_campaign`) run with ``-j 1``."""
    campaign = _campaign(tmp_path_factory.mktemp("reference"))
    return _traits(run_campaign(campaign, workers=1, **QUIET).output_dir)


def _campaign(folder: Path, **kw) -> Path:
    kw = {"n_captures": 6, "n_plots": 3, "seed": 9, **kw}
    return tiny_campaign(folder / "campaign", **kw)


# ------------------------------------------------------------------------------ no cluster
def test_scheduler_values_are_checked():
    assert parse_scheduler("tcp://127.0.0.1:8786").address == "tcp://127.0.0.1:8786"
    assert parse_scheduler("tcp://[::1]:8786").address == "tcp://[::1]:8786"
    assert parse_scheduler("local:3").local == 3
    for bad in ("127.0.0.1:8786", "tcp://host", "local", "local:0", "tcp://h:70000", "x.json"):
        with pytest.raises(SchedulerError, match="--scheduler"):
            parse_scheduler(bad)


def test_a_scheduler_file_gives_its_address(tmp_path):
    path = tmp_path / "scheduler.json"
    path.write_text(json.dumps({"address": "tcp://10.0.0.5:8786", "type": "Scheduler"}))
    assert parse_scheduler(str(path)).address == "tcp://10.0.0.5:8786"
    path.write_text("{}")
    with pytest.raises(SchedulerError, match="not a Dask scheduler file"):
        parse_scheduler(str(path))


def test_captures_take_a_resource_only_when_a_worker_has_it():
    with_r = {"resources": {"capture": 1.0}, "nthreads": 1}
    without = {"resources": {}, "nthreads": 4}
    assert capture_slots({"a": with_r, "b": with_r}) == (True, [])
    assert capture_slots({"a": with_r, "b": without}) == (True, ["b"])
    assert capture_slots({"a": without, "b": without}) == (False, [])  # never wait forever
    assert worker_threads(1, {"capture": 1}) == 1
    assert worker_threads(4, {"capture": 1}) == 4  # one capture at a time: all its threads
    assert worker_threads(4, {}) == 1  # four captures at once: one thread each
    assert worker_threads(4, {"capture": 2}) == 2


def test_bad_and_unreachable_schedulers_stop_the_command(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from phenofuse.cli import app

    campaign = _campaign(tmp_path, n_captures=1, n_plots=1)
    cli = CliRunner()
    res = cli.invoke(app, ["run", str(campaign), "--scheduler", "host:8786"])
    assert res.exit_code == 2 and "--scheduler" in res.output, res.output
    assert "tcp://HOST:PORT" in res.output and not (campaign.parent / "results").exists()

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    res = cli.invoke(app, ["run", str(campaign), "--scheduler", address, "--no-progress"])
    assert time.monotonic() - t0 < 30
    assert res.exit_code == EXIT_INVALID == 2, res.output
    text = " ".join(res.output.split())
    assert f"cannot reach the Dask scheduler at {address} within 1 s" in text, text
    assert "start it with `dask scheduler`" in text and "Traceback" not in res.output
    con = duckdb.connect(str(campaign.parent / "results" / "results.duckdb"), read_only=True)
    assert con.execute("SELECT count(*) FROM runs").fetchone() == (0,)  # nothing was run

    text = campaign.read_text() + '\n[processing]\nscheduler = "dask-host"\n'
    campaign.write_text(text)
    with pytest.raises(SchedulerError, match=r"\[processing\] scheduler 'dask-host'"):
        run_campaign(campaign, **QUIET)


# --------------------------------------------------------------------------- real clusters
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_tcp_cluster_gives_the_table_of_a_local_run(tmp_path, tcp_cluster, reference):
    cluster = tcp_cluster
    console, text = _console()
    summary = run_campaign(_campaign(tmp_path), scheduler=cluster.address, console=console, **QUIET)
    assert summary.status_counts == {"ok": 6}
    pd.testing.assert_frame_equal(_traits(summary.output_dir), reference)
    assert "note" not in text.getvalue()  # the workers declare `capture`: no notice
    # the run used the cluster's workers (which ones is the scheduler's choice: on a loaded
    # machine one worker may take all 6), each one capture at a time, OpenCV at one thread
    pids = set(cluster.pids().values())
    used = {_marker(summary.output_dir, r.capture_id, "plant")["pid"] for r in summary.results}
    assert used and used <= pids
    threads = cluster.client.run(lambda: __import__("cv2").getNumThreads())
    assert set(threads.values()) == {1}, threads
    con = duckdb.connect(str(summary.output_dir / "results.duckdb"), read_only=True)
    row = con.execute("SELECT executor, workers, status FROM runs").fetchall()
    assert row == [(f"dask:{cluster.address}", len(pids), "finished")]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_local_n_starts_and_closes_its_own_cluster(tmp_path, reference):
    # local:1 (one worker process to start: seconds); local:2 in benchmarks/cluster.py
    summary = run_campaign(_campaign(tmp_path), scheduler="local:1", **QUIET)
    pd.testing.assert_frame_equal(_traits(summary.output_dir), reference)
    con = duckdb.connect(str(summary.output_dir / "results.duckdb"), read_only=True)
    assert con.execute("SELECT executor, workers FROM runs").fetchall() == [("dask:local:1", 1)]
    pids = {_marker(summary.output_dir, r.capture_id, "plant")["pid"] for r in summary.results}
    assert len(pids) == 1 and os.getpid() not in pids
    for pid in pids:  # the run closed its workers
        deadline = time.monotonic() + 20
        while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not Path(f"/proc/{pid}").exists(), f"worker {pid} still alive"


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_worker_killed_mid_capture_loses_nothing(tmp_path, tcp_cluster):
    """Kills one of the module's two workers (the other tests work with one as well)."""
    # ~1.5 s a capture: the kill, 0.3 s into one, lands well inside it
    campaign = _campaign(tmp_path, size=(320, 400))
    cluster = tcp_cluster
    out = campaign.parent / "results"
    pids = cluster.pids()
    assert len(pids) == 2 and set(pids.values()) <= {p.pid for p in cluster.workers}
    killed: dict[str, str] = {}

    def executing(dask_worker):
        return [str(ts.key) for ts in dask_worker.state.executing]

    def kill_when_busy() -> None:
        seen: dict[tuple[str, str], float] = {}
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            done = len(list((out / "captures").glob("*/.steps/traits.json")))
            for addr in pids:
                keys = cluster.client.run(executing, workers=[addr]).get(addr, [])
                for key in keys:
                    if not key.startswith("capture-"):
                        continue
                    first = seen.setdefault((addr, key), time.monotonic())
                    if done >= 1 and time.monotonic() - first > 0.3:
                        os.kill(pids[addr], signal.SIGKILL)
                        killed.update(addr=addr, capture=key.split("-")[1])
                        return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_when_busy)
    killer.start()
    with ThreadPoolExecutor(1) as pool:
        summary = pool.submit(run_campaign, campaign, scheduler=cluster.address, **QUIET)
        summary = summary.result(timeout=180)
    killer.join()
    assert killed, "no worker was killed: " + cluster.logs()
    assert summary.status_counts == {"ok": 6}, summary.status_counts
    assert len(summary.results) == 6  # every capture once
    survivor = next(pid for a, pid in pids.items() if a != killed["addr"])
    # the capture being processed on the killed worker was finished on the other one
    assert _marker(out, killed["capture"], "traits")["pid"] == survivor
    assert [p.poll() for p in cluster.workers].count(-signal.SIGKILL) == 1
    # nothing lost: a rerun computes nothing, and gives the same table
    table = _traits(out)
    rerun = run_campaign(campaign, workers=1, **QUIET)
    assert rerun.step_counts == {"cached": summary.step_counts.total()}, rerun.step_counts
    pd.testing.assert_frame_equal(_traits(out), table)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_the_scheduler_killed_mid_run_stops_the_run_and_a_rerun_resumes(
    tmp_path, dask_cluster, reference
):
    campaign = _campaign(tmp_path)  # the reference's campaign
    # one worker without the `capture` resource: the run says how to start workers
    cluster = dask_cluster(1, resources=False)
    cluster.client.close()  # the test's own client would try to reconnect
    cluster.client = None
    out = campaign.parent / "results"
    log = out / "run.log"
    cmd = [sys.executable, "-m", "phenofuse.cli", "run", str(campaign), "--no-progress"]
    cmd += ["--no-report", "--no-analyse", "--scheduler", cluster.address]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="300"),
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and '"capture_done"' in log.read_text():
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before the scheduler was killed"
        cluster.scheduler.kill()
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    for worker in cluster.workers:  # as a cluster's jobs would be ended before the rerun
        worker.kill()
        worker.wait()
    text = " ".join(stderr.split())
    assert proc.returncode == EXIT_ABORTED == 4, stderr
    assert "Traceback" not in stderr, stderr
    assert "dask worker tcp://" in text and "--resources capture=1" in text  # the notice
    assert f"lost the Dask scheduler at {cluster.address} during the run" in text, text
    assert "finished so far are kept" in text and "rerun the same command to resume" in text
    con = duckdb.connect(str(out / "results.duckdb"), read_only=True)
    (status,) = con.execute("SELECT status FROM runs").fetchone()
    n_stored = con.execute("SELECT count(*) FROM captures").fetchone()[0]
    con.close()
    assert status == "aborted: SchedulerLost"
    events = [json.loads(line) for line in log.read_text().splitlines()]
    received = {e["capture_id"] for e in events if e["event"] == "capture_done"}
    assert n_stored == len(received) >= 1  # what the run received is stored
    finished = _finished_steps(out)
    done = {p.parent.parent.name for p in (out / "captures").glob("*/.steps/traits.json")}
    assert 1 <= len(done) < 6, f"kill came too late ({len(done)} done)"
    # the rerun (here -j 1; a new scheduler would do as well) recomputes nothing finished
    resumed = run_campaign(campaign, workers=1, **QUIET)
    assert resumed.status_counts == {"ok": 6}
    recomputed = {(r.capture_id, s) for r in resumed.results for s in r.computed}
    assert not recomputed & finished, "a finished step was recomputed"
    assert {r.capture_id for r in resumed.results if r.computed} == {
        f"C{i:03d}" for i in range(1, 7)
    } - done
    pd.testing.assert_frame_equal(_traits(out), reference)  # a clean run's table


def test_a_capture_that_kills_its_workers_fails_alone(tmp_path):
    """Dask's KilledWorker (the capture's worker died allowed-failures + 1 times) becomes a
    failed capture with the qc reason ``worker_lost``, which the store records."""
    from distributed import KilledWorker

    from phenofuse.capture import load_campaign
    from phenofuse.config import CampaignConfig
    from phenofuse.pipeline.store import Store

    capture = load_campaign(CampaignConfig.load(_campaign(tmp_path, n_captures=1))).captures[0]
    res = executors._lost_capture(capture, KilledWorker("capture-C001-x", "tcp://w:1", 3))
    assert res.status == "failed"
    assert [q["reason"] for q in res.qc] == ["worker_lost"]
    with Store(tmp_path / "results.duckdb") as store:
        store.record([res], "run1")
        row = store.con.execute("SELECT status, qc FROM captures").fetchall()
    assert row == [("failed", "worker_lost")]
