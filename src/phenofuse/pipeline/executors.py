"""Where the captures run: a local process pool or a Dask cluster (docs/cluster.md).

:func:`open_executor`-style use from :mod:`phenofuse.pipeline.runner`: ``--workers N`` runs
:func:`~phenofuse.pipeline.worker.process_capture` in a local pool, ``--scheduler
tcp://HOST:PORT`` / ``local:N`` / a scheduler file on a Dask cluster (one connection per
run, one capture per worker with the ``capture`` resource, native thread pools limited once
per worker). A lost worker's capture runs again elsewhere; a lost scheduler stops the run
(:class:`SchedulerLost`), and the rerun resumes from the cache markers.
"""

from __future__ import annotations

import json
import logging
import os
import re
import sys
import uuid
import warnings
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape

from phenofuse.capture import Capture
from phenofuse.pipeline.exit_codes import EXIT_ABORTED, EXIT_INVALID
from phenofuse.pipeline.worker import CaptureResult, Job, StepRecord, process_capture

if TYPE_CHECKING:
    from phenofuse.pipeline.runner import RunLog

log = logging.getLogger("phenofuse")

#: Seconds to wait for a Dask scheduler (``--scheduler tcp://...``) to answer.
CONNECT_TIMEOUT_S = 10.0
#: The resource a Dask worker declares to take one capture at a time
#: (``dask worker ADDRESS --nthreads 1 --resources capture=1``).
CAPTURE_RESOURCE = "capture"
#: Retries of a capture whose task raised (e.g. a network file system's hiccup). A capture
#: whose worker died is the scheduler's business: it is run again on another worker, up to
#: ``distributed.scheduler.allowed-failures`` times (default 3), then fails alone.
TASK_RETRIES = 1
#: How to start a worker that takes one capture at a time.
WORKER_COMMAND = "dask worker {address} --nthreads 1 --resources capture=1"
#: Environment variables of the native thread pools (read when a library is loaded).
THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS",
)


class SchedulerError(Exception):
    """The ``--scheduler`` value is unusable, the scheduler cannot be reached, or it was lost
    during the run; ``exit_code`` is the status ``phenofuse run`` exits with."""

    exit_code = EXIT_INVALID


class SchedulerUnreachable(SchedulerError):
    """No Dask scheduler answered at the address (nothing was run)."""


class SchedulerLost(SchedulerError):
    """The connection to the scheduler broke during the run (the run is aborted; finished
    captures are kept in their cache markers, a rerun resumes)."""

    exit_code = EXIT_ABORTED


@dataclass(frozen=True)
class SchedulerSpec:
    """A parsed ``--scheduler`` value: a scheduler ``address``, or ``local`` worker processes
    of a LocalCluster this run starts and closes."""

    address: str = ""
    local: int = 0
    source: str = "--scheduler"

    def __str__(self) -> str:
        return f"local:{self.local}" if self.local else self.address


_ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(\d{1,5})")
_LOCAL = re.compile(r"local:(\d+)")


def parse_scheduler(value: str, source: str = "--scheduler") -> SchedulerSpec:
    """Check a ``--scheduler`` value (``source`` names where it was given, for messages).

    ``tcp://HOST:PORT`` (or ``tls://``): a running Dask scheduler; ``local:N``: a
    LocalCluster of N single-threaded worker processes on this machine, started and closed
    by the run; a path to a scheduler file (JSON written by ``dask scheduler
    --scheduler-file`` or ``Client.write_scheduler_file``): the address it holds.

    Raises
    ------
    SchedulerError
        Anything else (the message names ``source`` and the accepted forms).
    """
    text = str(value).strip()
    m = _LOCAL.fullmatch(text)
    if m:
        if int(m.group(1)) < 1:
            raise SchedulerError(f"{source} {text!r}: local:N needs N >= 1 worker processes")
        return SchedulerSpec(local=int(m.group(1)), source=source)
    m = _ADDRESS.fullmatch(text)
    if m:
        if not 0 < int(m.group(3)) < 65536:
            raise SchedulerError(f"{source} {text!r}: port {m.group(3)} is not in 1-65535")
        return SchedulerSpec(address=text, source=source)
    if text.endswith(".json"):
        path = Path(text).expanduser()
        try:
            address = json.loads(path.read_text(encoding="utf-8"))["address"]
        except OSError as exc:
            raise SchedulerError(
                f"{source} {text!r}: cannot read the scheduler file ({exc.strerror or exc}); "
                "has the scheduler started yet?"
            ) from exc
        except (ValueError, KeyError, TypeError) as exc:
            raise SchedulerError(
                f"{source} {text!r}: not a Dask scheduler file (JSON with an 'address')"
            ) from exc
        spec = parse_scheduler(str(address), f"{source} {text!r} (address)")
        if spec.local:
            raise SchedulerError(f"{source} {text!r}: the address {address!r} is not tcp://")
        return replace(spec, source=source)
    raise SchedulerError(
        f"{source} {text!r}: not a Dask scheduler; give tcp://HOST:PORT (a running "
        "`dask scheduler`), local:N (N worker processes on this machine) or the path of a "
        "scheduler file (.json)"
    )


def limit_threads(n: int) -> None:
    """Cap the native thread pools of this process (OpenCV, BLAS/OpenMP, ITK) at ``n``.

    Called once per worker process: each local pool process and each Dask worker (its
    ``nthreads`` divided by the captures it runs at once), so that N workers on N cores do
    not each start a pool of N threads.
    """
    n = max(1, int(n))
    for var in THREAD_ENV:
        os.environ[var] = str(n)
    try:
        import cv2

        cv2.setNumThreads(n)
    except ImportError:  # pragma: no cover - a core dependency
        pass
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - optional
        pass
    else:
        threadpool_limits(n)  # libraries already loaded (numpy's BLAS, OpenMP)
    if "itk" in sys.modules:  # read ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS at import
        sys.modules["itk"].MultiThreaderBase.SetGlobalDefaultNumberOfThreads(n)


def worker_threads(nthreads: int, resources: dict[str, float] | None) -> int:
    """Native threads per capture of a Dask worker: its ``nthreads`` shared by the captures it
    runs at once (``min(nthreads, capture resource)``; ``nthreads`` without one)."""
    nthreads = max(1, int(nthreads))
    slots = (resources or {}).get(CAPTURE_RESOURCE)
    at_once = nthreads if not slots else max(1, min(nthreads, int(slots)))
    return max(1, nthreads // at_once)


def _threads_plugin():
    """A WorkerPlugin calling :func:`limit_threads` once on every worker, present and
    future (a worker that joins or restarts later)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class PhenofuseThreads(WorkerPlugin):
        name = "phenofuse-threads"
        idempotent = True

        def setup(self, worker):
            state = worker.state
            limit_threads(worker_threads(state.nthreads, state.total_resources))

    return PhenofuseThreads()


def capture_slots(workers: dict[str, dict]) -> tuple[bool, list[str]]:
    """Whether captures are submitted with ``resources={"capture": 1}``: when some worker
    declares a ``capture`` resource (a resource no worker has would leave every task waiting
    forever). Also the workers that get no capture then (none declared)."""
    without = sorted(a for a, w in workers.items() if not w.get("resources", {}).get("capture"))
    use = len(without) < len(workers)
    return use, without if use else []


def _slots(workers: dict[str, dict], use_resource: bool) -> int:
    """Captures the workers run at once (the runs table's ``workers``)."""
    n = 0
    for w in workers.values():
        threads = int(w.get("nthreads", 1))
        if use_resource:
            n += min(threads, int(w.get("resources", {}).get(CAPTURE_RESOURCE, 0)))
        else:
            n += threads
    return n


def _map_local(job: Job, captures: list[Capture], workers: int) -> Iterator[CaptureResult]:
    if workers <= 1:
        for c in captures:
            yield process_capture(job, c)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("forkserver")
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=limit_threads, initargs=(1,)
    ) as pool:
        futures = [pool.submit(process_capture, job, c) for c in captures]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


class _Executor:
    """Runs captures: the local pool (``-j N``) or a Dask cluster (``--scheduler``).

    A cluster is connected by :meth:`open`, before the run is recorded, and kept for every
    batch of the run (panels, then canopy); :meth:`close` closes the client and a
    ``local:N`` cluster.
    """

    def __init__(self, spec: SchedulerSpec | None, n_workers: int, console: Console):
        self.spec = spec
        self.n_workers = spec.local if spec and spec.local else n_workers
        self.console = console
        self.client = None
        self.address = ""
        self.resources: dict[str, int] | None = None
        self._stack = ExitStack()

    @property
    def name(self) -> str:
        """As the runs table records it: ``local:N``, ``dask:local:N`` or ``dask:ADDRESS``."""
        return f"dask:{self.spec}" if self.spec else f"local:{self.n_workers}"

    def open(self, runlog: RunLog) -> None:
        if self.spec is None:
            return
        stack = self._stack
        import distributed  # configures its loggers

        if not log.isEnabledFor(logging.DEBUG):  # the run says what matters (-v: all of it)
            stack.enter_context(_quiet(distributed.__name__))
        if self.spec.local:
            from distributed import LocalCluster

            with warnings.catch_warnings():  # its HTTP port when 8787 is taken: no matter
                warnings.filterwarnings("ignore", "Port .* is already in use", UserWarning)
                cluster = LocalCluster(
                    n_workers=self.spec.local,
                    threads_per_worker=1,
                    processes=True,
                    resources={CAPTURE_RESOURCE: 1},
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.CRITICAL,
                )
            stack.enter_context(cluster)
            self.address = cluster.scheduler_address
        else:
            self.address = self.spec.address
        self.client = stack.enter_context(self._connect())
        self.client.register_plugin(_threads_plugin())
        workers = self._workers()
        use, without = capture_slots(workers)
        self.resources = {CAPTURE_RESOURCE: 1} if use else None
        self.n_workers = _slots(workers, use)
        hint = WORKER_COMMAND.format(address=self.address)
        if not use:
            note = (
                f"the Dask workers declare no `{CAPTURE_RESOURCE}` resource: each runs up to "
                f"its --nthreads captures at once, every one with its full images in memory; "
                f"start workers with `{hint}`"
            )
        elif without:
            note = (
                f"{len(without)} of {len(workers)} Dask workers declare no "
                f"`{CAPTURE_RESOURCE}` resource and get no capture; start them with `{hint}`"
            )
        else:
            note = ""
        if note:
            self.console.print(f"[yellow]note[/]: {escape(note)}", highlight=False)
        runlog.event(
            "executor",
            level="warning" if note else "info",
            scheduler=self.address,
            workers=len(workers),
            threads=sum(w.get("nthreads", 1) for w in workers.values()),
            resources=self.resources or {},
            note=note,
        )

    def _connect(self):
        from distributed import Client

        try:
            return Client(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise SchedulerUnreachable(
                f"cannot reach the Dask scheduler at {self.address} within "
                f"{CONNECT_TIMEOUT_S:g} s: start it with `dask scheduler` (it prints its "
                f"address) and its workers with `{WORKER_COMMAND.format(address=self.address)}`"
                f", or check {self.spec.source}; on one machine use --scheduler local:N or -j N"
            ) from exc

    def _workers(self) -> dict[str, dict]:
        """The scheduler's workers; waits for a first one (a cluster's jobs may be queued)."""
        try:
            workers = self.client.scheduler_info(n_workers=-1)["workers"]
            if not workers:
                self.console.print(
                    f"waiting for a Dask worker to join the scheduler at {self.address} (start "
                    f"one with `{WORKER_COMMAND.format(address=self.address)}`)",
                    highlight=False,
                )
                self.client.wait_for_workers(1)
                workers = self.client.scheduler_info(n_workers=-1)["workers"]
        except (OSError, TimeoutError) as exc:
            raise self._lost(exc) from exc
        return workers

    def map(self, job: Job, captures: list[Capture]) -> Iterator[CaptureResult]:
        if self.client is None:
            return _map_local(job, captures, self.n_workers)
        return _map_dask(self, job, captures)

    def _lost(self, exc: BaseException) -> SchedulerLost:
        return SchedulerLost(
            f"lost the Dask scheduler at {self.address} during the run (it stopped, or the "
            "network failed): the captures finished so far are kept; rerun the same command "
            "to resume (with a new scheduler, or -j N on this machine): nothing finished is "
            "computed again"
        )

    def close(self) -> None:
        self._stack.close()


@contextmanager
def _quiet(name: str) -> Iterator[None]:
    """Silence a library's loggers (``name`` and its children, which dask configures with
    levels of their own): its tracebacks of a lost connection say less than the run does."""
    loggers = [logging.getLogger(name)] + [
        logging.getLogger(n)
        for n in list(logging.root.manager.loggerDict)
        if n.startswith(name + ".")
    ]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _identity(x):
    return x


def _map_dask(ex: _Executor, job: Job, captures: list[Capture]) -> Iterator[CaptureResult]:
    """Submit every capture (one task each; ``resources`` when workers declare ``capture``)
    and yield the results as they come. A capture whose worker died more often than the
    scheduler allows comes back failed (``worker_lost``); a lost scheduler raises
    :class:`SchedulerLost`."""
    from distributed import KilledWorker, as_completed
    from distributed.client import FutureCancelledError

    client = ex.client
    tag = uuid.uuid4().hex[:6]
    pending: dict[str, tuple] = {}
    try:
        # a task, not scattered data: computed again if every worker holding it is lost
        job_future = client.submit(_identity, job, key=f"phenofuse-job-{tag}", pure=False)
        for c in captures:
            fut = client.submit(
                process_capture,
                job_future,
                c,
                key=f"capture-{c.capture_id}-{tag}",
                pure=False,
                retries=TASK_RETRIES,
                resources=ex.resources,
            )
            pending[fut.key] = (fut, c)
        for fut in as_completed([f for f, _ in pending.values()], loop=client.loop):
            _, capture = pending.pop(fut.key)
            try:
                res = fut.result()
            except KilledWorker as exc:
                res = _lost_capture(capture, exc)
            del fut  # its result leaves the worker's memory
            yield res
    except (OSError, TimeoutError, FutureCancelledError) as exc:
        if isinstance(exc, FutureCancelledError) or client.status != "running":
            raise ex._lost(exc) from exc
        raise
    finally:
        if pending and client.status == "running":  # stopped early: stop the rest
            client.cancel([f for f, _ in pending.values()])


def _lost_capture(capture: Capture, exc: BaseException) -> CaptureResult:
    """The failed result of a capture whose Dask worker died each time it ran it."""
    message = (
        f"its Dask worker died each time it processed the capture ({type(exc).__name__}): "
        "out of memory, or a crash in a native library"
    )
    fix = (
        "see the workers' logs; give workers more memory (dask worker --memory-limit) or "
        "check the capture's images; the next run computes it again"
    )
    return CaptureResult(
        capture.capture_id,
        capture.plot_id,
        capture.time.isoformat(),
        capture.kind,
        sorted(capture.sensors),
        [StepRecord("capture", "failed", reason="worker_lost", message=message)],
        [],
        [
            {
                "step": "capture",
                "reason": "worker_lost",
                "message": message,
                "severity": "error",
                "fix": fix,
                "capture_id": capture.capture_id,
            }
        ],
        0.0,
    )


def default_workers() -> int:
    """Cores available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
