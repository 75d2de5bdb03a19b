"""Exports others can reuse: MIAPPE ISA-Tab, BrAPI v2.1 JSON, wide tables (docs/export.md).

:func:`export_campaign` reads a campaign's results (:func:`collect`), builds what every format
writes (:func:`~phenofuse.export.bundle.build_bundle`) and writes one format into a new
folder, atomically: a previous export is never overwritten unless asked.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from phenofuse.export.collect import ExportInputError, collect

FORMATS = ("miappe-isa", "brapi", "wide")

__all__ = ["FORMATS", "ExportExistsError", "ExportInputError", "ExportResult", "export_campaign"]


class ExportExistsError(FileExistsError):
    """The export folder already holds an export (the message says how to replace it)."""


@dataclass
class ExportResult:
    """What :func:`export_campaign` wrote."""

    folder: Path
    files: list[Path]
    missing: list = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    n_variables: int = 0
    n_observations: int = 0


def _writer(fmt: str):
    if fmt == "wide":
        from phenofuse.export.wide import write_wide

        return write_wide
    if fmt == "brapi":
        from phenofuse.export.brapi import write_brapi

        return write_brapi
    if fmt == "miappe-isa":
        from phenofuse.export.isatab import write_isatab

        return write_isatab
    raise ValueError(f"unknown export format {fmt!r}: use one of {', '.join(FORMATS)}")


def export_campaign(
    config_path: str | Path, fmt: str, out: str | Path | None = None, overwrite: bool = False
) -> ExportResult:
    """Export a campaign's results in one format.

    Parameters
    ----------
    config_path
        campaign.toml (after ``phenofuse run``; ``phenofuse analyse`` adds its tables).
    fmt
        ``miappe-isa``, ``brapi`` or ``wide``.
    out
        Folder to create (default ``<output>/export/<fmt>``).
    overwrite
        Replace an existing export in ``out``; without it an existing non-empty folder is an
        :class:`ExportExistsError`.

    Raises
    ------
    ExportInputError
        No results database, unreadable plots.csv or rig.toml.
    ExportExistsError
        ``out`` holds files and ``overwrite`` is false.
    """
    from phenofuse.config import config_hash
    from phenofuse.export.bundle import build_bundle
    from phenofuse.export.study import missing_miappe_fields

    write = _writer(fmt)
    data = collect(config_path)
    folder = Path(out) if out is not None else data.config.output_dir / "export" / fmt
    folder = folder.resolve()
    if folder.exists() and any(folder.iterdir()) and not overwrite:
        raise ExportExistsError(
            f"{folder} already holds an export: pass --overwrite to replace it, or --out "
            "another folder"
        )
    now = datetime.now(UTC).replace(microsecond=0).isoformat()
    bundle = build_bundle(data, now, config_hash(data.config))
    bundle.provenance["format"] = fmt
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; an export is for others
    try:
        written = write(bundle, tmp)
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            folder.rename(old)
            tmp.rename(folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportResult(
        folder=folder,
        files=[folder / p.relative_to(tmp) for p in written],
        missing=missing_miappe_fields(data.config.study, bundle.study),
        notes=bundle.notes,
        n_variables=len(bundle.variables),
        n_observations=len(bundle.observations),
    )
