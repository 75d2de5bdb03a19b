"""The results store: DuckDB is the source of truth; Parquet/CSV are exports.

Tables (``results/results.duckdb``)
-----------------------------------
``captures``  one row per capture: plot, time, kind, sensors, status, qc summary, last run.
``traits``    long format ``capture_id, plot_id, time, organ, trait, value, unit, qc, method,
              step`` — every value is a trait / method / scale (unit) record.
``qc``        every problem met: capture, step, reason, message, severity, fix; the
              campaign's validation problems have ``step = 'validate'`` and no capture.
``runs``      one row per ``phenofuse run``: times, version, configuration hash, counts.

Consistency (docs/architecture.md#faults): every change that spans several statements is
one transaction (a batch of captures: their ``captures``, ``traits`` and ``qc`` rows
together; the validation problems; the manifest clean-up), so after a kill at any moment the
store opens and holds, for each capture, either every row of one recorded result or none:
never a trait or qc row without its capture row, nor a capture row without its traits.  What
a killed run had not committed is rebuilt from the cache markers by the next run; the killed
run's ``runs`` row says ``interrupted``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path

import duckdb
import pandas as pd
import pyarrow as pa

from phenofuse.pipeline.worker import CaptureResult

TRAIT_COLUMNS = [
    "capture_id",
    "plot_id",
    "time",
    "organ",
    "trait",
    "value",
    "unit",
    "qc",
    "method",
    "step",
]
QC_COLUMNS = ["capture_id", "step", "reason", "message", "severity", "fix"]
_TRAIT_SCHEMA = pa.schema(
    [(c, pa.float64() if c == "value" else pa.string()) for c in TRAIT_COLUMNS]
)

SCHEMA = """
CREATE TABLE IF NOT EXISTS captures (
    capture_id VARCHAR PRIMARY KEY, plot_id VARCHAR, time TIMESTAMPTZ, kind VARCHAR,
    sensors VARCHAR, status VARCHAR, qc VARCHAR, run_id VARCHAR, duration_s DOUBLE,
    updated_at TIMESTAMPTZ);
CREATE TABLE IF NOT EXISTS traits (
    capture_id VARCHAR, plot_id VARCHAR, time TIMESTAMPTZ, organ VARCHAR, trait VARCHAR,
    value DOUBLE, unit VARCHAR, qc VARCHAR, method VARCHAR, step VARCHAR);
CREATE TABLE IF NOT EXISTS qc (
    capture_id VARCHAR, step VARCHAR, reason VARCHAR, message VARCHAR, severity VARCHAR,
    run_id VARCHAR, fix VARCHAR);
ALTER TABLE qc ADD COLUMN IF NOT EXISTS fix VARCHAR;
CREATE TABLE IF NOT EXISTS runs (
    run_id VARCHAR PRIMARY KEY, started_at TIMESTAMPTZ, finished_at TIMESTAMPTZ,
    status VARCHAR, phenofuse_version VARCHAR, config_path VARCHAR, config_hash VARCHAR,
    executor VARCHAR, workers INTEGER, n_captures INTEGER, n_ok INTEGER, n_partial INTEGER,
    n_failed INTEGER, n_steps_computed INTEGER, n_steps_cached INTEGER);
"""


def _now() -> datetime:
    return datetime.now(UTC)


class Store:
    """Open (creating if needed) the DuckDB results database of a campaign.

    Parameters
    ----------
    path
        ``results/results.duckdb``.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.con = duckdb.connect(str(self.path))
        self.con.execute("SET TimeZone = 'UTC'")
        self.con.execute(SCHEMA)

    def close(self) -> None:
        self.con.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[duckdb.DuckDBPyConnection]:
        """One transaction: committed when the block ends, rolled back on an error (the
        error raised is the first one, not a failed rollback's)."""
        con = self.con
        con.execute("BEGIN TRANSACTION")
        try:
            yield con
            con.execute("COMMIT")
        except BaseException:
            with suppress(duckdb.Error):
                con.execute("ROLLBACK")
            raise

    # ---------------------------------------------------------------- runs
    def start_run(
        self,
        run_id: str,
        version: str,
        config_path: str,
        config_hash: str,
        executor: str,
        workers: int,
        n_captures: int,
    ) -> None:
        # one run at a time (the campaign lock): a run still "running" was killed
        self.con.execute("UPDATE runs SET status = 'interrupted' WHERE status = 'running'")
        self.con.execute(
            "INSERT INTO runs (run_id, started_at, status, phenofuse_version, config_path, "
            "config_hash, executor, workers, n_captures) "
            "VALUES (?, ?, 'running', ?, ?, ?, ?, ?, ?)",
            [run_id, _now(), version, config_path, config_hash, executor, workers, n_captures],
        )

    def finish_run(self, run_id: str, status: str, counts: dict[str, int]) -> None:
        self.con.execute(
            "UPDATE runs SET finished_at = ?, status = ?, n_ok = ?, n_partial = ?, n_failed = ?, "
            "n_steps_computed = ?, n_steps_cached = ? WHERE run_id = ?",
            [
                _now(),
                status,
                counts.get("ok", 0),
                counts.get("partial", 0),
                counts.get("failed", 0),
                counts.get("computed", 0),
                counts.get("cached", 0),
                run_id,
            ],
        )

    # ------------------------------------------------------------ captures
    def keep_only(self, capture_ids: list[str]) -> None:
        """Drop rows of captures that are no longer in the manifest."""
        ids = pd.DataFrame({"capture_id": capture_ids})
        self.con.register("current_ids", ids)
        try:
            with self._transaction() as con:
                for table in ("traits", "qc", "captures"):
                    con.execute(
                        f"DELETE FROM {table} "
                        "WHERE capture_id NOT IN (SELECT capture_id FROM current_ids)"
                    )
        finally:
            self.con.unregister("current_ids")

    def record(self, results: CaptureResult | list[CaptureResult], run_id: str) -> None:
        """Replace everything stored about some captures, in one transaction.

        The runner batches captures (a DuckDB commit costs milliseconds); what a killed run
        had not committed yet is rebuilt from the cache markers by the next run, without
        recomputation.
        """
        batch = [results] if isinstance(results, CaptureResult) else list(results)
        if not batch:
            return
        now = _now()
        ids = pa.table({"capture_id": [r.capture_id for r in batch]})
        captures = pa.table(
            {
                "capture_id": [r.capture_id for r in batch],
                "plot_id": [r.plot_id for r in batch],
                "time": [r.time for r in batch],
                "kind": [r.kind for r in batch],
                "sensors": [",".join(r.sensors) for r in batch],
                "status": [r.status for r in batch],
                "qc": [";".join(sorted({q["reason"] for q in r.qc})) for r in batch],
                "run_id": [run_id] * len(batch),
                "duration_s": [float(r.duration_s) for r in batch],
            }
        )
        trait_rows = [t for r in batch for t in r.traits]
        traits = pa.table(
            {c: [t.get(c) for t in trait_rows] for c in TRAIT_COLUMNS}, schema=_TRAIT_SCHEMA
        )
        qc_rows = [q for r in batch for q in r.qc]
        qc = pa.table(
            {c: [q.get(c, "") for q in qc_rows] for c in QC_COLUMNS},
            schema=pa.schema([(c, pa.string()) for c in QC_COLUMNS]),
        )
        con = self.con
        con.register("ids_new", ids)
        con.register("captures_new", captures)
        con.register("traits_new", traits)
        con.register("qc_new", qc)
        try:
            with self._transaction():
                for table in ("traits", "qc", "captures"):
                    con.execute(
                        f"DELETE FROM {table} WHERE capture_id IN (SELECT capture_id FROM ids_new)"
                    )
                con.execute(
                    "INSERT INTO captures SELECT capture_id, plot_id, CAST(time AS TIMESTAMPTZ), "
                    "kind, sensors, status, qc, run_id, duration_s, ? FROM captures_new",
                    [now],
                )
                con.execute(
                    "INSERT INTO traits SELECT capture_id, plot_id, CAST(time AS TIMESTAMPTZ), "
                    "organ, trait, value, unit, qc, method, step FROM traits_new"
                )
                con.execute(
                    "INSERT INTO qc (capture_id, step, reason, message, severity, run_id, fix) "
                    "SELECT capture_id, step, reason, message, severity, ?, fix FROM qc_new",
                    [run_id],
                )
        finally:
            for name in ("ids_new", "captures_new", "traits_new", "qc_new"):
                con.unregister(name)

    def record_rejected_row(self, capture_id: str, reason: str, message: str, run_id: str) -> None:
        """A manifest row that could not become a capture (no usable id or time)."""
        with self._transaction() as con:
            con.execute("DELETE FROM qc WHERE capture_id = ? AND step = 'manifest'", [capture_id])
            con.execute(
                "INSERT INTO qc (capture_id, step, reason, message, severity, run_id, fix) "
                "VALUES (?, 'manifest', ?, ?, 'error', ?, '')",
                [capture_id, reason, message, run_id],
            )

    def record_validation(self, problems, run_id: str) -> None:
        """The campaign's validation problems (``step = 'validate'``, ``capture_id = ''``),
        replacing those of earlier runs; ``reason`` is ``file[key or line]``."""
        rows = [
            (
                "",
                "validate",
                f"{p.file}[{p.where}]" if p.where else p.file,
                p.message,
                p.severity,
                run_id,
                getattr(p, "fix", ""),
            )
            for p in problems
        ]
        with self._transaction() as con:
            con.execute("DELETE FROM qc WHERE step = 'validate'")
            if rows:
                con.executemany(
                    "INSERT INTO qc (capture_id, step, reason, message, severity, run_id, fix) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    rows,
                )

    # ------------------------------------------------------------- exports
    def traits_frame(self) -> pd.DataFrame:
        """The trait table, sorted (capture, organ, trait)."""
        return self.con.execute("SELECT * FROM traits ORDER BY capture_id, organ, trait, step").df()

    def export(self, output_dir: str | Path, timezone: str = "UTC") -> dict[str, Path]:
        """Write ``traits.parquet``, ``traits.csv`` and ``plots.parquet`` atomically.

        ``plots.parquet`` holds per plot, date (local to the site) and trait the median
        over captures, the number of captures and the number of flagged values.
        """
        out = Path(output_dir)
        paths = {}
        query = "SELECT * FROM traits ORDER BY capture_id, organ, trait, step"
        for name, fmt in (("traits.parquet", "PARQUET"), ("traits.csv", "CSV, HEADER")):
            paths[name] = self._copy_to(query, out / name, fmt)
        plots_q = f"""
            SELECT plot_id, CAST(timezone('{timezone}', time) AS DATE) AS date, organ, trait,
                   unit, median(value) AS value, count(*) AS n_captures,
                   count(*) FILTER (WHERE qc <> '') AS n_flagged
            FROM traits WHERE plot_id <> ''
            GROUP BY ALL ORDER BY plot_id, date, organ, trait"""
        paths["plots.parquet"] = self._copy_to(plots_q, out / "plots.parquet", "PARQUET")
        return paths

    def _copy_to(self, query: str, target: Path, fmt: str) -> Path:
        """Write a query's result atomically (a temporary file renamed; removed on an
        error, a full disk)."""
        tmp = target.parent / f".{target.name}.tmp"
        try:
            self.con.execute(f"COPY ({query}) TO '{tmp}' (FORMAT {fmt})")
            os.replace(tmp, target)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return target
