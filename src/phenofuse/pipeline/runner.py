"""``phenofuse run``: validate, plan, execute every capture, record, export.

The runner is the only place that knows the order of the stages (``steps.STEPS``).
Captures are the unit of parallel work: a local process pool (``--workers N``) or a Dask
cluster (``--scheduler tcp://host:8786``) runs :func:`~phenofuse.pipeline.worker.process_capture`;
the main process alone writes the DuckDB store, the run log and the exports.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

import phenofuse
from phenofuse.capture import Campaign, Capture, load_campaign
from phenofuse.config import CampaignConfig
from phenofuse.pipeline.framework import Step
from phenofuse.pipeline.steps import STEPS, campaign_context, load_panel, step_by_name
from phenofuse.pipeline.store import Store
from phenofuse.pipeline.worker import CaptureResult, Job, process_capture
from phenofuse.validate import ValidationReport, validate_campaign

log = logging.getLogger("phenofuse")

#: Captures recorded per DuckDB transaction, and the longest wait between two commits (s).
FLUSH_EVERY = 64
FLUSH_S = 2.0


class CampaignInvalid(Exception):
    """The campaign cannot be run; ``report`` lists every problem."""

    def __init__(self, report: ValidationReport):
        super().__init__("\n".join(str(p) for p in report.errors))
        self.report = report


@dataclass
class RunSummary:
    """What a run did."""

    run_id: str
    output_dir: Path
    n_captures: int
    status_counts: Counter
    step_counts: Counter
    duration_s: float
    results: list[CaptureResult] = field(default_factory=list)
    rejected_rows: int = 0

    @property
    def failed(self) -> list[CaptureResult]:
        return [r for r in self.results if r.status in ("failed", "partial")]


class RunLog:
    """Structured run log: one JSON object per line in ``results/run.log``."""

    def __init__(self, path: Path, run_id: str):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.f = path.open("a", encoding="utf-8")
        self.run_id = run_id

    def event(self, event: str, level: str = "info", **fields) -> None:
        rec = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "level": level,
            "run_id": self.run_id,
            "event": event,
            **fields,
        }
        self.f.write(json.dumps(rec, default=str) + "\n")
        self.f.flush()  # survives a killed process; no fsync per line (too slow)

    def close(self) -> None:
        self.f.close()


# ------------------------------------------------------------------------- executors
def _map_local(job: Job, captures: list[Capture], workers: int) -> Iterator[CaptureResult]:
    if workers <= 1:
        for c in captures:
            yield process_capture(job, c)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(process_capture, job, c) for c in captures]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def _map_dask(job: Job, captures: list[Capture], scheduler: str) -> Iterator[CaptureResult]:
    from distributed import Client, as_completed

    with Client(scheduler) as client:
        job_future = client.scatter(job, broadcast=True)
        futures = [
            client.submit(
                process_capture,
                job_future,
                c,
                key=f"capture-{c.capture_id}-{uuid.uuid4().hex[:6]}",
                pure=False,
            )
            for c in captures
        ]
        for fut in as_completed(futures):
            yield fut.result()


def default_workers() -> int:
    """Cores available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def config_hash(cfg: CampaignConfig) -> str:
    """Hash of the effective configuration (defaults included)."""
    blob = json.dumps(cfg.model_dump(mode="json"), sort_keys=True).encode()
    return hashlib.blake2b(blob, digest_size=8).hexdigest()


def _selected_steps(steps: tuple[Step, ...], only: Iterable[str] | None) -> frozenset[str] | None:
    if not only:
        return None
    names = set()
    for name in only:
        s = step_by_name(name, steps)
        names.add(s.name)
    return frozenset(names)


def run_campaign(
    config_path: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    only: Iterable[str] | None = None,
    force: bool = False,
    progress: bool | None = None,
    steps: tuple[Step, ...] = STEPS,
    console: Console | None = None,
    on_result: Callable[[CaptureResult], None] | None = None,
    report: bool = True,
) -> RunSummary:
    """Run the pipeline on a campaign.

    Parameters
    ----------
    config_path
        ``campaign.toml``.
    workers
        Local worker processes (default: ``processing.workers``, else the number of cores).
    scheduler
        Dask scheduler address; overrides ``processing.scheduler``.
    only
        Step names to (re)compute; other steps are reused from the cache when available.
    force
        Recompute even when a cached result exists (only the ``only`` steps if given).
    progress
        Show a progress bar (default: ``processing.progress`` and a terminal).
    steps
        The step declarations (the default pipeline unless testing).
    console
        Where messages go (rich console on stderr by default).
    report
        Write ``results/report/index.html`` at the end.

    Raises
    ------
    CampaignInvalid
        When configuration-level problems prevent the run (every problem is listed).
    """
    t0 = time.perf_counter()
    console = console or Console(stderr=True)
    config_path = Path(config_path).resolve()
    report = validate_campaign(config_path, check_images=False)
    fatal = [p for p in report.errors if _is_fatal(p)]
    if fatal:
        raise CampaignInvalid(ValidationReport(fatal))
    cfg = CampaignConfig.load(config_path)
    campaign: Campaign = load_campaign(cfg)
    out = cfg.output_dir
    out.mkdir(parents=True, exist_ok=True)
    run_id = time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
    runlog = RunLog(out / "run.log", run_id)
    scheduler = scheduler or cfg.processing.scheduler
    n_workers = workers or cfg.processing.workers or default_workers()
    executor = f"dask:{scheduler}" if scheduler else f"local:{n_workers}"
    only_set = _selected_steps(steps, only)

    manifest_qc: dict[str, list[tuple[str, str]]] = {}
    rejected = []
    for issue in campaign.issues:
        if issue.fatal_for_row:
            rejected.append(issue)
        else:
            manifest_qc.setdefault(issue.capture_id, []).append((issue.reason, issue.message))
    params = {s.section: cfg.section(s.section) for s in steps if s.section}
    panel_cfg = load_panel(cfg)
    job = Job(
        out,
        campaign.rig,
        tuple(steps),
        params,
        cfg.qc,
        only_set,
        force,
        manifest_qc,
        {"panel_config": panel_cfg},
        cfg.site.timezone,
    )
    captures = campaign.captures

    store = Store(out / "results.duckdb")
    status_counts: Counter = Counter()
    step_counts: Counter = Counter()
    results: list[CaptureResult] = []
    try:
        store.start_run(
            run_id,
            phenofuse.__version__,
            str(config_path),
            config_hash(cfg),
            executor,
            n_workers,
            len(captures),
        )
        store.keep_only([c.capture_id for c in captures])
        runlog.event(
            "run_started",
            config=str(config_path),
            executor=executor,
            n_captures=len(captures),
            only=sorted(only_set or []),
            force=force,
            version=phenofuse.__version__,
        )
        for issue in rejected:
            runlog.event(
                "row_rejected",
                level="warning",
                line=issue.line,
                reason=issue.reason,
                message=issue.message,
            )
            store.record_rejected_row(issue.capture_id, issue.reason, issue.message, run_id)
            console.print(f"[yellow]warning[/]: {issue.message}")
        show = cfg.processing.progress if progress is None else progress
        bar = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("captures"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=console,
            disable=not show,
            transient=False,
        )

        def mapper(job_: Job, batch: list[Capture]):
            if scheduler:
                return _map_dask(job_, batch, scheduler)
            return _map_local(job_, batch, n_workers)

        # Panel captures first: the canopy captures of their date read what they measured.
        panels = [c for c in captures if c.kind == "panel"]
        canopy = [c for c in captures if c.kind != "panel"]
        with bar:
            task = bar.add_task(cfg.campaign.name, total=len(captures))
            pending: list[CaptureResult] = []
            last_flush = time.monotonic()
            for phase in ("panel", "canopy"):
                batch = panels if phase == "panel" else canopy
                if phase == "canopy":
                    job = replace(
                        job, context=campaign_context(panel_cfg, results, campaign, params)
                    )
                if not batch:
                    continue
                for res in mapper(job, batch):
                    pending.append(res)
                    results.append(res)
                    status_counts[res.status] += 1
                    for s in res.steps:
                        if s.status in ("ok", "failed"):
                            step_counts["cached" if s.cached else "computed"] += 1
                        level = "warning" if s.status == "failed" else "info"
                        if s.status != "not_applicable":
                            runlog.event(
                                "step",
                                level=level,
                                capture_id=res.capture_id,
                                step=s.step,
                                status=s.status,
                                cached=s.cached,
                                duration_s=round(s.duration_s, 4),
                                reason=s.reason,
                                message=s.message,
                            )
                    for q in res.qc:
                        if q["severity"] == "error":
                            console.print(
                                f"[red]{res.capture_id}[/] {q['step']}: {q['message']}",
                                highlight=False,
                            )
                    runlog.event(
                        "capture_done",
                        capture_id=res.capture_id,
                        status=res.status,
                        computed=res.computed,
                        duration_s=round(res.duration_s, 4),
                    )
                    if on_result is not None:
                        on_result(res)
                    bar.advance(task)
                    # DuckDB commits are batched (a commit costs milliseconds); the cache markers
                    # already hold every finished result, so a kill loses nothing.
                    if len(pending) >= FLUSH_EVERY or time.monotonic() - last_flush > FLUSH_S:
                        store.record(pending, run_id)
                        pending, last_flush = [], time.monotonic()
                store.record(pending, run_id)  # panel results are durable before canopy runs
                pending = []
        store.export(out, cfg.site.timezone)
        store.finish_run(run_id, "finished", {**status_counts, **step_counts})
        runlog.event(
            "run_finished",
            duration_s=round(time.perf_counter() - t0, 3),
            **{f"n_{k}": v for k, v in {**status_counts, **step_counts}.items()},
        )
    except BaseException as exc:
        store.finish_run(run_id, f"aborted: {type(exc).__name__}", {**status_counts, **step_counts})
        runlog.event("run_aborted", level="error", error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        store.close()
        runlog.close()
    if report:  # after the store is closed: the report reads it
        _report(out, config_path, run_id, console)
    return RunSummary(
        run_id,
        out,
        len(captures),
        status_counts,
        step_counts,
        time.perf_counter() - t0,
        results,
        len(rejected),
    )


def _report(out: Path, config_path: Path, run_id: str, console: Console) -> None:
    """Build the HTML report; a failure is logged, never fatal (the results are written)."""
    from phenofuse.report import build_report

    runlog = RunLog(out / "run.log", run_id)
    try:
        path = build_report(out, config_path)
    except Exception as exc:  # the report must never cost the run its results
        runlog.event("report_failed", level="error", error=f"{type(exc).__name__}: {exc}")
        console.print(f"[red]report failed[/]: {type(exc).__name__}: {exc}", highlight=False)
    else:
        runlog.event("report_written", path=str(path))
    finally:
        runlog.close()


def _is_fatal(problem) -> bool:
    """Configuration-level errors stop the run; per-row/per-image ones become qc flags."""
    return not problem.where.startswith("line ")
