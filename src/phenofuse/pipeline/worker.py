"""Processing one capture: run (or reuse) every step it can, write its products atomically.

This runs inside executor workers (process pool or Dask).  It never touches the DuckDB store:
it returns a :class:`CaptureResult` that the main process records.  Finished steps are
remembered by a marker ``<capture folder>/.steps/<step>.json`` written *after* the step's
rasters, keyed by a hash of inputs + parameters + code version, so a killed run resumes
without recomputing anything finished.

Faults (docs/architecture.md#faults): every file is written to a temporary name and renamed
when complete (:func:`phenofuse.io.images.write_bytes`); a step's old marker is removed
before its rasters are rewritten and the new one written last.  A write that fails (a full
disk) fails the step with ``disk_full`` / ``write_failed`` and no marker, and the capture's
remaining steps are not run; an input that changed while the capture was processed fails
the steps that read it with ``input_changed:<sensor>`` and no marker.  Such failures are
never cached: a rerun computes them (:mod:`phenofuse.pipeline.faults`).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tifffile
from pydantic import BaseModel

import phenofuse
from phenofuse.capture import Capture
from phenofuse.config import QcParams, RigConfig
from phenofuse.io.images import InputError, read_pages, write_json
from phenofuse.pipeline.faults import (
    DISK_FULL_ERRNOS,
    NOT_RUN_DISK_FULL,
    WriteFailed,
    changed_inputs,
    input_changed,
    remove_leftovers,
    remove_outputs,
    write_failure,
    write_products,
)
from phenofuse.pipeline.framework import Step, StepContext, StepSkipped, missing_inputs
from phenofuse.pipeline.inputs import Inputs, digest, rig_layout
from phenofuse.qc import Qc

MARKERS = ".steps"


@dataclass(frozen=True)
class Job:
    """What every worker needs to process captures (picklable)."""

    output_dir: Path
    rig: RigConfig
    steps: tuple[Step, ...]
    params: dict[str, BaseModel]
    qc_params: QcParams
    only: frozenset[str] | None = None
    force: bool = False
    keep_failures: bool = False
    manifest_qc: dict[str, list[tuple[str, str]]] = field(default_factory=dict)
    context: dict[str, Any] = field(default_factory=dict)
    timezone: str = "UTC"


@dataclass
class StepRecord:
    """Outcome of one step for one capture."""

    step: str
    status: str  # ok | failed | skipped | not_applicable | not_selected
    key: str = ""
    cached: bool = False
    duration_s: float = 0.0
    reason: str = ""
    message: str = ""
    traceback: str = ""


@dataclass
class CaptureResult:
    """Everything the main process records about one processed capture."""

    capture_id: str
    plot_id: str
    time: str
    kind: str
    sensors: list[str]
    steps: list[StepRecord]
    traits: list[dict[str, Any]]
    qc: list[dict[str, str]]
    duration_s: float
    meta: dict[str, dict] = field(default_factory=dict)
    #: Files of the capture folder (``qc.json``, ``frame.json``) that could not be written.
    unwritten: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        states = {s.status for s in self.steps if s.status in ("ok", "failed")}
        if not states:
            return "nothing_to_do"
        if "failed" in states or self.unwritten:
            return "partial" if "ok" in states else "failed"
        return "ok"

    @property
    def disk_full(self) -> bool:
        """True when a write of this capture failed on a full disk (``disk_full``)."""
        return any(q["reason"] == "disk_full" for q in self.qc)

    @property
    def computed(self) -> list[str]:
        """Steps computed (not reused from the cache) in this run."""
        return [s.step for s in self.steps if s.status in ("ok", "failed") and not s.cached]


def static_key(
    step: Step,
    capture: Capture,
    params: BaseModel | None,
    rig: RigConfig,
    upstream_keys: dict[str, str],
    context: dict[str, Any] | None = None,
) -> str:
    """The part of a step's cache key known before it runs (see
    :mod:`phenofuse.pipeline.inputs`): step, versions, its section, the rig layout, the
    capture's sensors, the declared context and the keys of the declared upstream steps."""
    return digest(
        {
            "step": step.name,
            "version": step.version,
            "phenofuse": phenofuse.__version__,
            "params": params,
            "layout": rig_layout(rig),
            "sensors": sorted(capture.sensors),
            "kind": capture.kind,
            "upstream": upstream_keys,
            "context": {k: (context or {}).get(k) for k in step.context},
        }
    )


def result_key(static: str, reads: dict[str, Any]) -> str:
    """The key of a finished step: its static key and the fingerprints of what it read."""
    return digest({"static": static, "reads": reads})


def capture_dir(output_dir: Path, capture_id: str) -> Path:
    """Folder of a capture's rasters: ``<output>/captures/<capture_id>``."""
    return Path(output_dir) / "captures" / capture_id


def _read_marker(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _lazy_raster(path: Path, pages: bool = False):
    if pages:
        return lambda: read_pages(path)
    return lambda: tifffile.imread(path)


def _qc_row(step: str, q: dict) -> dict[str, str]:
    return {
        "step": step,
        "reason": q["code"],
        "message": q["message"],
        "severity": q.get("severity", "warning"),
        "fix": q.get("fix", ""),
    }


def _not_applicable(step: Step, capture: Capture, rig: RigConfig) -> dict:
    """The qc record of a step that cannot run on a capture: which traits are missing and
    which input they need."""
    traits = ", ".join(step.traits)
    return Qc(
        f"not_applicable:{step.name}",
        f"no {traits}: the {step.name} step needs {missing_inputs(step, capture, rig)}",
        "info",
        "add the sensor to rig.toml and its images to captures.csv to get these traits",
    ).as_dict()


@dataclass
class _Done:
    """What a succeeded step left for the steps that declare it."""

    key: str
    products: dict[str, Any]
    meta: dict


def _reusable(marker: dict | None, static: str, inputs: Inputs, folder: Path, job: Job) -> bool:
    """A finished step's marker still holds: same static key, every input it read unchanged,
    its rasters and files present; a failure only with ``keep_failures``."""
    if marker is None or marker.get("static") != static:
        return False
    if marker.get("status") == "failed" and not job.keep_failures:
        return False
    if not all((folder / f"{r}.tif").is_file() for r in marker.get("rasters", [])):
        return False
    if not all((folder / f"{f}.json").is_file() for f in marker.get("files", [])):
        return False
    return inputs.unchanged(marker.get("reads", {}))


def process_capture(job: Job, capture: Capture) -> CaptureResult:
    """Run every applicable step of one capture (reusing finished ones).

    A step that fails gives the capture a ``qc`` reason; the other steps still run, except
    after a full disk (they are skipped, ``not_run:disk_full``).
    """
    t0 = time.perf_counter()
    folder = capture_dir(job.output_dir, capture.capture_id)
    remove_leftovers(folder)
    markers = folder / MARKERS
    records: list[StepRecord] = []
    traits: list[dict[str, Any]] = []
    qc_rows: list[dict[str, str]] = []
    done: dict[str, _Done] = {}
    frame: dict | None = None
    step_meta: dict[str, dict] = {}
    manifest_qc = job.manifest_qc.get(capture.capture_id, [])
    inputs = Inputs(capture, job.rig, job.qc_params, job.timezone)
    seen: dict[str, Any] = {}  # input name -> fingerprint first recorded for this capture
    disk_full = ""  # the step whose write found the disk full

    for step in job.steps:
        if step.resolve_sensors(capture, job.rig) is None:
            records.append(StepRecord(step.name, "not_applicable"))
            if capture.kind in step.kinds and step.traits:
                qc_rows.append(_qc_row(step.name, _not_applicable(step, capture, job.rig)))
            continue
        missing = [n for n in step.needs if n not in done]
        if missing:
            message = f"earlier step(s) {', '.join(missing)} did not succeed"
            _skip(step.name, f"needs:{'+'.join(missing)}", message, records, qc_rows)
            continue
        params = job.params.get(step.section) if step.section else None
        declared = [n for n in step.needs + step.uses if n in done]
        static = static_key(
            step, capture, params, job.rig, {n: done[n].key for n in declared}, job.context
        )
        marker_path = markers / f"{step.name}.json"
        marker = _read_marker(marker_path)
        selected = job.only is None or step.name in job.only
        reuse = _reusable(marker, static, inputs, folder, job) and not (job.force and selected)
        if not reuse and not selected:
            records.append(StepRecord(step.name, "not_selected"))
            continue
        if not reuse and disk_full:
            message = f"not run: the disk is full (see the {disk_full} step)"
            _skip(step.name, NOT_RUN_DISK_FULL, message, records, qc_rows)
            continue
        if reuse:
            seen.update({k: v for k, v in marker.get("reads", {}).items() if k not in seen})
        else:
            ctx = StepContext(
                capture,
                job.rig,
                params,
                job.qc_params,
                {r: v for n in declared for r, v in done[n].products.items()},
                {n: done[n].meta for n in declared},
                {k: job.context[k] for k in step.context if k in job.context},
                job.timezone,
            )
            marker = _compute(step, ctx, static, folder, marker, inputs, seen)
            if marker.get("reason") == "disk_full":
                disk_full = step.name
        records.append(_step_record(step.name, marker, reuse))
        step_meta[step.name] = {
            "status": marker["status"],
            "meta": marker.get("meta", {}),
            "qc": marker.get("qc", []),
        }
        severity = "error" if marker["status"] == "failed" else None
        for q in marker.get("qc", []):
            qc_rows.append(
                _qc_row(step.name, {**q, **({"severity": severity} if severity else {})})
            )
        if marker["status"] == "ok":
            pages = set(marker.get("pages", []))
            done[step.name] = _Done(
                marker["key"],
                {
                    r: _lazy_raster(folder / f"{r}.tif", r in pages)
                    for r in marker.get("rasters", [])
                },
                marker.get("meta", {}),
            )
            if marker.get("frame"):
                frame = marker["frame"]
            traits.extend(_trait_rows(step.name, marker, manifest_qc))
    for reason, message in manifest_qc:
        qc_rows.append(_qc_row("manifest", {"code": reason, "message": message}))

    unwritten = _capture_files(folder, capture.capture_id, frame, records, step_meta, qc_rows)
    for row in traits:
        row.update(
            capture_id=capture.capture_id, plot_id=capture.plot_id, time=capture.time.isoformat()
        )
    return CaptureResult(
        capture.capture_id,
        capture.plot_id,
        capture.time.isoformat(),
        capture.kind,
        sorted(capture.sensors),
        records,
        traits,
        [dict(q, capture_id=capture.capture_id) for q in qc_rows],
        time.perf_counter() - t0,
        {name: m["meta"] for name, m in step_meta.items() if m["status"] == "ok"},
        unwritten,
    )


def _step_record(step: str, marker: dict, reused: bool) -> StepRecord:
    """The outcome of a step from its marker (the traceback only when computed now)."""
    return StepRecord(
        step,
        marker["status"],
        marker["key"],
        reused,
        marker.get("duration_s", 0.0),
        marker.get("reason", ""),
        marker.get("message", ""),
        "" if reused else marker.get("traceback", ""),
    )


def _skip(
    step: str, reason: str, message: str, records: list[StepRecord], qc_rows: list[dict]
) -> None:
    """Record a step not run (``skipped``) and its qc row."""
    records.append(StepRecord(step, "skipped", reason=reason, message=message))
    qc_rows.append(_qc_row(step, {"code": reason, "message": message}))


def _compute(
    step: Step,
    ctx: StepContext,
    static: str,
    folder: Path,
    previous: dict | None,
    inputs: Inputs,
    seen: dict[str, Any],
) -> dict:
    """Run a step and keep its result: the old marker removed first (its rasters are about
    to be overwritten), the outputs written, the inputs re-checked, the new marker written
    last. A result computed from changed inputs or not written whole gets no marker
    (``transient``): a rerun computes it."""
    marker_path = folder / MARKERS / f"{step.name}.json"
    with contextlib.suppress(OSError):
        marker_path.unlink(missing_ok=True)
    marker = _run_step(step, ctx, static, folder)
    changed = changed_inputs(marker["reads"], seen, inputs)
    if changed and not marker.get("transient"):
        capture_id = ctx.capture.capture_id
        found = [input_changed(n, inputs, capture_id, step.name) for n in changed]
        marker = _discarded(marker, folder, found)
    _remove_stale(previous, marker, folder)
    if not marker.get("transient"):
        try:
            write_json(marker_path, marker)
        except OSError as exc:
            marker = _discarded(marker, folder, [write_failure(marker_path, exc)])
    return marker


def _discarded(marker: dict, folder: Path, found: list[Qc]) -> dict:
    """A step's result not kept: its outputs deleted, a failed marker carrying ``found``
    that is not written (``transient``)."""
    remove_outputs(folder, marker.get("rasters", []), marker.get("files", []))
    return {
        **marker,
        "status": "failed",
        "reason": found[0].code,
        "message": found[0].message,
        "qc": [q.as_dict() for q in found],
        "rasters": [],
        "files": [],
        "pages": [],
        "traits": [],
        "frame": None,
        "transient": True,
    }


def _capture_files(folder, capture_id, frame, records, step_meta, qc_rows) -> list[str]:
    """Write ``frame.json`` and ``qc.json`` (:func:`_write_capture_files`); the names of
    those not written. On a failure ``qc.json`` is removed (a later run writes it again) and,
    unless the capture already has one, a qc record is added to ``qc_rows``."""
    try:
        _write_capture_files(folder, capture_id, frame, records, step_meta, qc_rows)
    except WriteFailed as exc:
        with contextlib.suppress(OSError):
            (folder / "qc.json").unlink(missing_ok=True)
        q = write_failure(exc.path, exc.error)
        if not any(row["reason"] == q.code for row in qc_rows):
            qc_rows.append(_qc_row("capture", q.as_dict()))
        return [exc.path.name]
    return []


def _write_capture_files(folder, capture_id, frame, records, step_meta, qc_rows) -> None:
    """``frame.json`` and, when anything was computed (or it is missing), ``qc.json``.

    Raises
    ------
    WriteFailed
        Naming the file that could not be written.
    """
    targets: list[tuple[Path, Any]] = []
    if frame is not None:
        targets.append((folder / "frame.json", frame))
    computed = any(not r.cached and r.status in ("ok", "failed", "skipped") for r in records)
    if computed or not (folder / "qc.json").exists():
        qc = {"capture_id": capture_id, "steps": step_meta, "qc": qc_rows}
        targets.append((folder / "qc.json", qc))
    for path, obj in targets:
        try:
            write_json(path, obj)
        except OSError as exc:
            raise WriteFailed(path, exc) from exc


def _trait_rows(step: str, marker: dict, manifest_qc: list[tuple[str, str]]) -> list[dict]:
    """A succeeded step's trait rows, flagged with its qc codes (warnings and errors: an info
    record, e.g. a trait the rig cannot make, says nothing of the values made; a record
    naming some traits flags those only) and the row's manifest ones."""
    records = [q for q in marker.get("qc", []) if q.get("severity") != "info"]
    manifest = {r for r, _ in manifest_qc}
    rows = []
    for t in marker.get("traits", []):
        row = dict(t)
        mine = {q["code"] for q in records if not q.get("traits") or t["trait"] in q["traits"]}
        flags = ";".join(sorted(mine | manifest))
        row["qc"] = ";".join(x for x in (row.get("qc", ""), flags) if x)
        row["step"] = step
        rows.append(row)
    return rows


def _trait_dict(t) -> dict[str, Any]:
    return {
        "organ": t.organ,
        "trait": t.trait,
        "value": t.value,
        "unit": t.unit,
        "method": t.method,
        "qc": t.qc,
    }


def _remove_stale(previous: dict | None, marker: dict, folder: Path) -> None:
    """Delete what the step's previous run wrote and this run did not (e.g. the aligned
    image of an RGB camera no longer registered, or every output of a step that now failed):
    a capture folder holds only what its current inputs give."""
    if not previous:
        return
    for kind, suffix in (("rasters", ".tif"), ("files", ".json")):
        for name in set(previous.get(kind, [])) - set(marker.get(kind, [])):
            (folder / f"{name}{suffix}").unlink(missing_ok=True)


def _transient_failure(q: Qc) -> dict[str, Any]:
    """Marker fields of a failure not to be cached (a full disk): no marker is written."""
    return {
        "status": "failed",
        "reason": q.code,
        "message": q.message,
        "qc": [q.as_dict()],
        "transient": True,
    }


def _run_step(step: Step, ctx: StepContext, static: str, folder: Path) -> dict:
    """Run one step and write its outputs; return the marker content (with what it read).

    A write the file system refuses, or a full disk met by the step itself, gives a failed
    marker with ``transient`` set: it is not to be written (a rerun computes the step).
    """
    t0 = time.perf_counter()
    marker: dict[str, Any] = {
        "static": static,
        "step": step.name,
        "version": step.version,
        "computed_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "rasters": [],
        "traits": [],
    }
    try:
        out = step.func(ctx)
        undeclared = step.undeclared_outputs(out)
        if undeclared:
            raise RuntimeError(
                f"step {step.name!r} wrote {', '.join(undeclared)}, not in its declared "
                f"outputs {', '.join(step.outputs) or '(none)'}: declare them in its Step"
            )
        write_products(folder, out.rasters, out.files)
    except WriteFailed as exc:
        marker.update(_transient_failure(write_failure(exc.path, exc.error)))
    except StepSkipped as exc:
        q = Qc(exc.reason, exc.message, "info", exc.fix)
        marker.update(status="skipped", reason=exc.reason, message=exc.message, qc=[q.as_dict()])
    except InputError as exc:
        q = Qc(exc.reason, exc.message, "error", getattr(exc, "fix", ""))
        qc = [w.as_dict() for w in ctx.qc if w.code != exc.reason] + [q.as_dict()]
        marker.update(status="failed", reason=exc.reason, message=exc.message, qc=qc)
    except Exception as exc:  # a bug or an unforeseen input: flag the capture, go on
        if isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:  # met by the step
            where = exc.filename or f"a file of the {step.name} step"
            marker.update(_transient_failure(write_failure(where, exc)))
        else:
            reason = f"error:{step.name}"
            message = f"{type(exc).__name__}: {exc}"
            q = Qc(reason, message, "error", "see run.log for the traceback; report it if a bug")
            marker.update(
                status="failed",
                reason=reason,
                message=message,
                qc=[q.as_dict()],
                traceback=traceback.format_exc(limit=12),
            )
    else:
        qc = list(dict.fromkeys(ctx.qc + list(out.qc)))
        marker.update(
            status="ok",
            rasters=sorted(out.rasters),
            files=sorted(out.files),
            pages=sorted(k for k, v in out.rasters.items() if isinstance(v, list | tuple)),
            traits=[_trait_dict(t) for t in out.traits],
            qc=[q.as_dict() for q in qc],
            meta=out.meta,
            frame=out.frame,
        )
    marker["reads"] = ctx.reads
    marker["key"] = result_key(static, ctx.reads)
    marker["duration_s"] = time.perf_counter() - t0
    marker["pid"] = os.getpid()
    return marker
