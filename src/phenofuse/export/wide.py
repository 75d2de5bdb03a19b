"""``--format wide``: one CSV and one Parquet table per observation level, a data dictionary.

Files: ``<level>.csv`` / ``<level>.parquet`` for the levels of
:mod:`phenofuse.export.tables` (``capture``, ``plot_date``, ``plot`` and ``treatment_date``
when analysed), ``data_dictionary.csv`` (variable, level, unit, method, ontology ids) and
``provenance.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

from phenofuse.export.bundle import Bundle
from phenofuse.export.tables import data_dictionary


def write_wide(bundle: Bundle, folder: Path) -> list[Path]:
    """Write the wide tables, the data dictionary and the provenance into ``folder``."""
    written = []
    for level, table in bundle.tables.items():
        for suffix in ("csv", "parquet"):
            path = folder / f"{level}.{suffix}"
            if suffix == "csv":
                table.to_csv(path, index=False)
            else:
                table.to_parquet(path, index=False)
            written.append(path)
    path = folder / "data_dictionary.csv"
    data_dictionary(bundle.variables, bundle.tables).to_csv(path, index=False)
    written.append(path)
    path = folder / "provenance.json"
    path.write_text(json.dumps(bundle.provenance, indent=2) + "\n")
    written.append(path)
    return written
