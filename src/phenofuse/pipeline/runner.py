"""``phenofuse run``: validate, plan, execute every capture, record, export.

The runner is the only place that knows the order of the stages (``steps.STEPS``).
Captures are the unit of parallel work: a local process pool (``--workers N``) or a Dask
cluster (``--scheduler tcp://host:8786`` or ``local:N``, docs/cluster.md) runs
:func:`~phenofuse.pipeline.worker.process_capture`;
the main process alone writes the DuckDB store, the run log and the exports.
"""

from __future__ import annotations

import json
import logging
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

import phenofuse
from phenofuse.capture import Campaign, load_campaign
from phenofuse.config import CampaignConfig, config_hash
from phenofuse.pipeline.context import campaign_context, load_panel
from phenofuse.pipeline.executors import (
    SchedulerLost,
    _Executor,
    default_workers,
    parse_scheduler,
)
from phenofuse.pipeline.exit_codes import EXIT_OK, EXIT_SOME_FAILED
from phenofuse.pipeline.framework import Step
from phenofuse.pipeline.lock import campaign_lock
from phenofuse.pipeline.steps import STEPS, step_by_name
from phenofuse.pipeline.store import Store
from phenofuse.pipeline.worker import CaptureResult, Job
from phenofuse.validate import Problem, ValidationReport, validate_campaign

log = logging.getLogger("phenofuse")

#: Captures recorded per DuckDB transaction, and the longest wait between two commits (s).
FLUSH_EVERY = 64
FLUSH_S = 2.0


#: Validation problems printed by ``run`` before "... and N more".
MAX_PRINTED_PROBLEMS = 20


class CampaignInvalid(Exception):
    """The campaign cannot be run; ``report`` lists every problem that stops it."""

    def __init__(self, report: ValidationReport):
        super().__init__("\n".join(str(p) for p in report.problems))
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
    problems: list[Problem] = field(default_factory=list)

    @property
    def failed(self) -> list[CaptureResult]:
        return [r for r in self.results if r.status in ("failed", "partial")]

    @property
    def exit_code(self) -> int:
        """``EXIT_OK`` when every capture succeeded, ``EXIT_SOME_FAILED`` when a capture
        failed or was partial, or a manifest row was rejected."""
        return EXIT_SOME_FAILED if self.failed or self.rejected_rows else EXIT_OK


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


def _selected_steps(steps: tuple[Step, ...], only: Iterable[str] | None) -> frozenset[str] | None:
    if not only:
        return None
    names = set()
    for name in only:
        s = step_by_name(name, steps)
        names.add(s.name)
    return frozenset(names)


def _validated(config_path: Path, strict: bool, console: Console) -> list[Problem]:
    """Validate the campaign as ``phenofuse validate`` does and print its problems.

    Configuration-level errors (and, with ``strict``, every warning) stop the run; row- and
    image-level ones become qc flags of their captures.  Returns the problems to store.
    """
    # "info" problems concern other commands (the MIAPPE fields of an export)
    problems = [p for p in validate_campaign(config_path).problems if p.severity != "info"]
    fatal = [p for p in problems if p.severity == "error" and not _is_row_level(p)]
    if strict:
        fatal += [p for p in problems if p.severity == "warning"]
    if fatal:
        raise CampaignInvalid(ValidationReport(fatal))
    shown = sorted(problems, key=lambda p: (p.severity != "error", p.file))
    for p in shown[:MAX_PRINTED_PROBLEMS]:
        colour = "red" if p.severity == "error" else "yellow"
        console.print(f"[{colour}]{p.severity}[/]: {escape(str(p).partition(': ')[2])}")
    if len(shown) > MAX_PRINTED_PROBLEMS:
        console.print(
            f"... and {len(shown) - MAX_PRINTED_PROBLEMS} more (see 'phenofuse validate' and "
            "the qc table)"
        )
    return problems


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
    analyse: bool | None = None,
    strict: bool = False,
    keep_failures: bool = False,
) -> RunSummary:
    """Run the pipeline on a campaign.

    Parameters
    ----------
    config_path
        ``campaign.toml``.
    workers
        Local worker processes (default: ``processing.workers``, else the number of cores).
    scheduler
        Dask executor; overrides ``processing.scheduler``: ``tcp://HOST:PORT`` (a running
        ``dask scheduler``), ``local:N`` (a LocalCluster of N single-threaded worker
        processes, started and closed by the run) or a scheduler file (``.json``); see
        :func:`parse_scheduler` and docs/cluster.md.
    only
        Step names to (re)compute; other steps are reused from the cache when available.
    force
        Recompute even when a cached result exists (only the ``only`` steps if given).
    progress
        Show a progress bar (default: ``processing.progress`` and a terminal).
    steps, console
        The step declarations (default: the pipeline); where messages go (default stderr).
    report
        Write ``results/report/index.html`` at the end.
    analyse
        Run the campaign analysis after the captures; None = when the report is written.
    strict
        Validation warnings stop the run as errors do.
    keep_failures
        Reuse cached failures of steps whose inputs did not change (default: recompute).

    Raises
    ------
    CampaignInvalid
        When configuration-level problems prevent the run (every problem is listed).
    CampaignLocked
        When another process (a run, an analysis) holds the campaign's lock: nothing is
        validated or written (exit status ``EXIT_LOCKED``).
    SchedulerError
        An unusable ``scheduler`` value or a scheduler that does not answer
        (:class:`SchedulerUnreachable`): nothing is run (``exit_code`` ``EXIT_INVALID``); the
        scheduler lost during the run (:class:`SchedulerLost`): the run is recorded as
        aborted, finished captures are kept, a rerun resumes (``EXIT_ABORTED``).
    """
    t0 = time.perf_counter()
    config_path = Path(config_path).resolve()
    # held from before anything is written until the analysis and the report are
    with _run_lock(config_path):
        return _run(
            t0,
            config_path,
            workers,
            scheduler,
            only,
            force,
            progress,
            steps,
            console or Console(stderr=True),
            on_result,
            report,
            analyse,
            strict,
            keep_failures,
        )


def _run_lock(config_path: Path) -> AbstractContextManager:
    """The campaign's lock; none when ``campaign.toml`` does not load (the validation then
    says why and nothing is written)."""
    try:
        out = CampaignConfig.load(config_path).output_dir
    except (OSError, ValueError):  # TOML and schema errors are ValueErrors
        return nullcontext()
    return campaign_lock(out, "run")


def _run(
    t0,
    config_path,
    workers,
    scheduler,
    only,
    force,
    progress,
    steps,
    console,
    on_result,
    report,
    analyse,
    strict,
    keep_failures,
) -> RunSummary:
    """:func:`run_campaign` under the campaign's lock."""
    problems = _validated(config_path, strict, console)
    cfg = CampaignConfig.load(config_path)
    if scheduler:
        spec = parse_scheduler(scheduler)  # before anything is written
    elif cfg.processing.scheduler:
        spec = parse_scheduler(cfg.processing.scheduler, "[processing] scheduler")
    else:
        spec = None
    campaign: Campaign = load_campaign(cfg)
    out = cfg.output_dir
    out.mkdir(parents=True, exist_ok=True)
    run_id = time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
    runlog = RunLog(out / "run.log", run_id)
    n_workers = workers or cfg.processing.workers or default_workers()
    ex = _Executor(spec, n_workers, console)
    only_set = _selected_steps(steps, only)

    job, rejected, params, panel_cfg = _make_job(
        cfg, campaign, steps, only_set, force, keep_failures
    )
    captures = campaign.captures
    store = Store(out / "results.duckdb")
    counts = _Counts()
    results: list[CaptureResult] = []
    recorder = None
    try:
        ex.open(runlog)  # a cluster is reached before the run is recorded
        info = _RunInfo(run_id, config_path, ex.name, ex.n_workers, only_set, force)
        _start(store, runlog, console, info, cfg, captures, problems, rejected)
        mapper = ex.map
        show = cfg.processing.progress if progress is None else progress
        with _progress_bar(console, show) as bar:
            task = bar.add_task(cfg.campaign.name, total=len(captures))
            recorder = _Recorder(store, runlog, run_id, console, counts, on_result)
            # Panel captures first: the canopy captures of their date read what they measured.
            panels = [c for c in captures if c.kind == "panel"]
            canopy = [c for c in captures if c.kind != "panel"]
            for res in mapper(job, panels) if panels else ():
                results.append(recorder.add(res))
                bar.advance(task)
            recorder.flush()  # panel results are durable before canopy runs
            job = replace(job, context=campaign_context(panel_cfg, results, campaign, params))
            for res in mapper(job, canopy) if canopy else ():
                results.append(recorder.add(res))
                bar.advance(task)
            recorder.flush()
        store.export(out, cfg.site.timezone)
        store.finish_run(run_id, "finished", counts.as_dict())
        runlog.event(
            "run_finished",
            duration_s=round(time.perf_counter() - t0, 3),
            **{f"n_{k}": v for k, v in counts.as_dict().items()},
        )
    except BaseException as exc:
        if isinstance(exc, SchedulerLost) and recorder is not None:
            recorder.flush()  # the captures received before the loss are stored
        store.finish_run(run_id, f"aborted: {type(exc).__name__}", counts.as_dict())
        runlog.event("run_aborted", level="error", error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        ex.close()
        store.close()
        runlog.close()
    _after_run(out, config_path, run_id, console, report, analyse)
    return RunSummary(
        run_id,
        out,
        len(captures),
        counts.status,
        counts.steps,
        time.perf_counter() - t0,
        results,
        len(rejected),
        problems,
    )


def _make_job(cfg, campaign, steps, only_set, force, keep_failures):
    """The job every worker receives, the rejected manifest rows, the step parameters and
    the panel description."""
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
        output_dir=cfg.output_dir,
        rig=campaign.rig,
        steps=tuple(steps),
        params=params,
        qc_params=cfg.qc,
        only=only_set,
        force=force,
        keep_failures=keep_failures,
        manifest_qc=manifest_qc,
        context={"panel_config": panel_cfg},
        timezone=cfg.site.timezone,
    )
    return job, rejected, params, panel_cfg


@dataclass(frozen=True)
class _RunInfo:
    run_id: str
    config_path: Path
    executor: str
    n_workers: int
    only: frozenset[str] | None
    force: bool


def _start(store, runlog, console, info: _RunInfo, cfg, captures, problems, rejected) -> None:
    """Open the run in the store and the log: validation problems, rejected manifest rows."""
    store.start_run(
        info.run_id,
        phenofuse.__version__,
        str(info.config_path),
        config_hash(cfg),
        info.executor,
        info.n_workers,
        len(captures),
    )
    store.keep_only([c.capture_id for c in captures])
    store.record_validation(problems, info.run_id)
    runlog.event(
        "run_started",
        config=str(info.config_path),
        executor=info.executor,
        n_captures=len(captures),
        only=sorted(info.only or []),
        force=info.force,
        version=phenofuse.__version__,
    )
    for p in problems:
        runlog.event("validation", level=p.severity, file=p.file, where=p.where, message=p.message)
    for issue in rejected:
        runlog.event(
            "row_rejected",
            level="warning",
            line=issue.line,
            reason=issue.reason,
            message=issue.message,
        )
        store.record_rejected_row(issue.capture_id, issue.reason, issue.message, info.run_id)
        console.print(f"[yellow]warning[/]: {escape(issue.message)}")


def _progress_bar(console: Console, show: bool) -> Progress:
    return Progress(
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


@dataclass
class _Counts:
    status: Counter = field(default_factory=Counter)
    steps: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict[str, int]:
        return {**self.status, **self.steps}


@dataclass
class _Recorder:
    """Logs each capture's result and writes the store in batches.

    DuckDB commits are batched (a commit costs milliseconds); the cache markers already hold
    every finished result, so a kill loses nothing.
    """

    store: Store
    runlog: RunLog
    run_id: str
    console: Console
    counts: _Counts
    on_result: Callable[[CaptureResult], None] | None
    pending: list[CaptureResult] = field(default_factory=list)
    last_flush: float = field(default_factory=time.monotonic)

    def add(self, res: CaptureResult) -> CaptureResult:
        self.counts.status[res.status] += 1
        for s in res.steps:
            if s.status in ("ok", "failed"):
                self.counts.steps["cached" if s.cached else "computed"] += 1
            if s.status == "not_applicable":
                continue
            extra = {"traceback": s.traceback} if s.traceback else {}
            self.runlog.event(
                "step",
                level="warning" if s.status == "failed" else "info",
                capture_id=res.capture_id,
                step=s.step,
                status=s.status,
                cached=s.cached,
                duration_s=round(s.duration_s, 4),
                reason=s.reason,
                message=s.message,
                **extra,
            )
        for q in res.qc:
            if q["severity"] == "error":
                self.console.print(
                    f"[red]{res.capture_id}[/] {q['step']}: {escape(q['message'])}",
                    highlight=False,
                )
        self.runlog.event(
            "capture_done",
            capture_id=res.capture_id,
            status=res.status,
            computed=res.computed,
            duration_s=round(res.duration_s, 4),
        )
        if self.on_result is not None:
            self.on_result(res)
        self.pending.append(res)
        if len(self.pending) >= FLUSH_EVERY or time.monotonic() - self.last_flush > FLUSH_S:
            self.flush()
        return res

    def flush(self) -> None:
        self.store.record(self.pending, self.run_id)
        self.pending, self.last_flush = [], time.monotonic()


def _after_run(
    out: Path, config_path: Path, run_id: str, console: Console, report: bool, analyse
) -> None:
    """After the store is closed: the campaign analysis (default: when the report is
    written, its season section reads it), then the report."""
    if report if analyse is None else analyse:
        _analyse(out, config_path, run_id, console)
    if report:
        _report(out, config_path, run_id, console)


def _analyse(out: Path, config_path: Path, run_id: str, console: Console) -> None:
    """The campaign analysis; a failure is logged and printed, never fatal."""
    from phenofuse.agronomy.campaign import AnalysisInputError, analyse_campaign

    runlog = RunLog(out / "run.log", run_id)
    try:
        result = analyse_campaign(config_path)
    except AnalysisInputError as exc:
        runlog.event("analysis_refused", level="warning", error=str(exc))
        console.print(f"[yellow]analysis not run[/]: {exc}", highlight=False)
    except Exception as exc:  # the analysis must never cost the run its results
        runlog.event("analysis_failed", level="error", error=f"{type(exc).__name__}: {exc}")
        console.print(f"[red]analysis failed[/]: {type(exc).__name__}: {exc}", highlight=False)
    else:
        runlog.event("analysis_written", tables=sorted(result.tables), notes=len(result.notes))
    finally:
        runlog.close()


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


def _is_row_level(problem: Problem) -> bool:
    """Row- and image-level problems (``line N, ...``) and those found in the images' data
    become qc flags; the others are the campaign's configuration and stop the run."""
    return problem.where.startswith("line ") or problem.from_data
