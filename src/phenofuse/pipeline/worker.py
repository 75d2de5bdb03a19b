"""Processing one capture: run (or reuse) every step it can, write its products atomically.

This runs inside executor workers (process pool or Dask).  It never touches the DuckDB store:
it returns a :class:`CaptureResult` that the main process records.  Finished steps are
remembered by a marker ``<capture folder>/.steps/<step>.json`` written *after* the step's
rasters, keyed by a hash of inputs + parameters + code version, so a killed run resumes
without recomputing anything finished.
"""

from __future__ import annotations

import hashlib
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
from phenofuse.io.images import InputError, read_pages, write_json, write_tiff
from phenofuse.pipeline.framework import Step, StepContext, StepSkipped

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

    @property
    def status(self) -> str:
        states = {s.status for s in self.steps if s.status in ("ok", "failed")}
        if not states:
            return "nothing_to_do"
        if "failed" in states:
            return "partial" if "ok" in states else "failed"
        return "ok"

    @property
    def computed(self) -> list[str]:
        """Steps computed (not reused from the cache) in this run."""
        return [s.step for s in self.steps if s.status in ("ok", "failed") and not s.cached]


_DIGESTS: dict[tuple[str, int, int], str] = {}


def file_digest(path: Path) -> str:
    """Content hash of a file (blake2b, 16 bytes), memoised on (path, size, mtime)."""
    try:
        st = path.stat()
    except OSError:
        return "missing"
    memo = (str(path), st.st_size, st.st_mtime_ns)
    if memo in _DIGESTS:
        return _DIGESTS[memo]
    h = hashlib.blake2b(digest_size=16)
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    _DIGESTS[memo] = h.hexdigest()
    return _DIGESTS[memo]


def step_key(
    step: Step,
    capture: Capture,
    sensors: tuple[str, ...],
    params: BaseModel | None,
    rig: RigConfig,
    qc_params: QcParams,
    upstream_keys: dict[str, str],
    context: dict[str, Any] | None = None,
) -> str:
    """Cache key: hash of the step's inputs, parameters, model file and code version."""
    from phenofuse.params.ears import resolve_model_path

    model = resolve_model_path(getattr(params, "model_path", None)) if params else None
    payload = {
        "step": step.name,
        "version": step.version,
        "phenofuse": phenofuse.__version__,
        "params": params.model_dump(mode="json") if params is not None else None,
        "qc": qc_params.model_dump(mode="json"),
        "cameras": {s: rig.cameras[s].model_dump(mode="json") for s in sensors},
        "inputs": {s: file_digest(capture.images[s]) for s in sensors},
        "exposures": {s: capture.exposures.get(s) for s in sensors},
        "time": capture.time.isoformat(),
        "ils": file_digest(capture.ils_path) if capture.ils_path else None,
        "model": file_digest(model) if model is not None else None,
        "upstream": upstream_keys,
        "context": {k: _jsonable((context or {}).get(k)) for k in step.context},
    }
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.blake2b(blob, digest_size=16).hexdigest()


def _jsonable(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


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


def process_capture(job: Job, capture: Capture) -> CaptureResult:
    """Run every applicable step of one capture (reusing finished ones).

    A step that fails gives the capture a ``qc`` reason; the other steps still run.
    """
    t0 = time.perf_counter()
    folder = capture_dir(job.output_dir, capture.capture_id)
    markers = folder / MARKERS
    records: list[StepRecord] = []
    traits: list[dict[str, Any]] = []
    qc_rows: list[dict[str, str]] = []
    upstream: dict[str, Any] = {}
    upstream_meta: dict[str, dict] = {}
    done: dict[str, str] = {}  # step name -> key of a successful result
    frame: dict | None = None
    step_meta: dict[str, dict] = {}
    manifest_qc = job.manifest_qc.get(capture.capture_id, [])

    for step in job.steps:
        sensors = step.resolve_sensors(capture, job.rig)
        if sensors is None:
            records.append(StepRecord(step.name, "not_applicable"))
            continue
        missing = [n for n in step.needs if n not in done]
        if missing:
            reason = f"needs:{'+'.join(missing)}"
            records.append(
                StepRecord(
                    step.name,
                    "skipped",
                    reason=reason,
                    message=f"earlier step(s) {', '.join(missing)} did not succeed",
                )
            )
            qc_rows.append(
                {
                    "step": step.name,
                    "reason": reason,
                    "message": records[-1].message,
                    "severity": "warning",
                }
            )
            continue
        params = job.params.get(step.section) if step.section else None
        ups = {n: done[n] for n in step.needs + step.uses if n in done}
        key = step_key(step, capture, sensors, params, job.rig, job.qc_params, ups, job.context)
        marker_path = markers / f"{step.name}.json"
        marker = _read_marker(marker_path)
        selected = job.only is None or step.name in job.only
        reuse = (
            marker is not None
            and marker.get("key") == key
            and all((folder / f"{r}.tif").is_file() for r in marker.get("rasters", []))
            and not (job.force and selected)
        )
        if not reuse and not selected:
            records.append(StepRecord(step.name, "not_selected", key))
            continue
        if not reuse:
            marker = _run_step(step, capture, job, params, key, upstream, upstream_meta, folder)
            write_json(marker_path, marker)
        records.append(
            StepRecord(
                step.name,
                marker["status"],
                key,
                reuse,
                marker.get("duration_s", 0.0),
                marker.get("reason", ""),
                marker.get("message", ""),
            )
        )
        step_meta[step.name] = {
            "status": marker["status"],
            "meta": marker.get("meta", {}),
            "qc": marker.get("qc", []),
        }
        for q in marker.get("qc", []):
            qc_rows.append(
                {
                    "step": step.name,
                    "reason": q[0],
                    "message": q[1],
                    "severity": "error" if marker["status"] == "failed" else "warning",
                }
            )
        if marker["status"] in ("ok",):
            done[step.name] = key
            for r in marker.get("rasters", []):
                upstream[r] = _lazy_raster(folder / f"{r}.tif", r in marker.get("pages", []))
            upstream_meta[step.name] = marker.get("meta", {})
            if marker.get("frame"):
                frame = marker["frame"]
            flags = ";".join(
                sorted({q[0] for q in marker.get("qc", [])} | {r for r, _ in manifest_qc})
            )
            for t in marker.get("traits", []):
                row = dict(t)
                row["qc"] = ";".join(x for x in (row.get("qc", ""), flags) if x)
                row["step"] = step.name
                traits.append(row)
    for reason, message in manifest_qc:
        qc_rows.append(
            {"step": "manifest", "reason": reason, "message": message, "severity": "warning"}
        )

    if frame is not None:
        write_json(folder / "frame.json", frame)
    if (
        any(not r.cached and r.status in ("ok", "failed", "skipped") for r in records)
        or not (folder / "qc.json").exists()
    ):
        folder.mkdir(parents=True, exist_ok=True)
        write_json(
            folder / "qc.json",
            {
                "capture_id": capture.capture_id,
                "steps": step_meta,
                "qc": qc_rows,
            },
        )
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
    )


def _run_step(
    step: Step,
    capture: Capture,
    job: Job,
    params,
    key: str,
    upstream: dict,
    upstream_meta: dict,
    folder: Path,
) -> dict:
    """Run one step and write its rasters; return the marker content."""
    t0 = time.perf_counter()
    ctx = StepContext(
        capture,
        job.rig,
        params,
        job.qc_params,
        dict(upstream),
        dict(upstream_meta),
        context=job.context,
        timezone=job.timezone,
    )
    marker: dict[str, Any] = {
        "key": key,
        "step": step.name,
        "version": step.version,
        "computed_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    try:
        out = step.func(ctx)
    except StepSkipped as exc:
        marker.update(
            status="skipped",
            reason=exc.reason,
            message=exc.message,
            qc=[[exc.reason, exc.message]],
            rasters=[],
            traits=[],
        )
    except InputError as exc:
        marker.update(
            status="failed",
            reason=exc.reason,
            message=exc.message,
            qc=[[exc.reason, exc.message]],
            rasters=[],
            traits=[],
        )
    except Exception as exc:  # a bug or an unforeseen input: flag the capture, go on
        reason = f"error:{step.name}"
        message = f"{type(exc).__name__}: {exc}"
        marker.update(
            status="failed",
            reason=reason,
            message=message,
            qc=[[reason, message]],
            rasters=[],
            traits=[],
            traceback=traceback.format_exc(limit=8),
        )
    else:
        for name, data in out.rasters.items():
            write_tiff(folder / f"{name}.tif", data)
        for name, obj in out.files.items():
            write_json(folder / f"{name}.json", obj)
        qc = [list(q) for q in (ctx.warnings + out.qc)]
        marker.update(
            status="ok",
            rasters=sorted(out.rasters),
            pages=sorted(k for k, v in out.rasters.items() if isinstance(v, list | tuple)),
            traits=[
                {
                    "organ": t.organ,
                    "trait": t.trait,
                    "value": t.value,
                    "unit": t.unit,
                    "method": t.method,
                    "qc": t.qc,
                }
                for t in out.traits
            ],
            qc=qc,
            meta=out.meta,
            frame=out.frame,
        )
    marker["duration_s"] = time.perf_counter() - t0
    marker["pid"] = os.getpid()
    return marker
