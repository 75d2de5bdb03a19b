"""Read what an export needs from a campaign folder: the I/O edge of :mod:`phenofuse.export`.

:func:`collect` opens the results database read-only and returns an :class:`ExportData`: the
trait table, the captures (with their image files), the plots, the run that wrote the traits
(provenance), the analysis tables and saved models when ``phenofuse analyse`` has run, and the
reference measurements. Everything after it is pure.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from phenofuse.config import CampaignConfig


class ExportInputError(ValueError):
    """The campaign cannot be exported (the message names the file and the fix)."""


@dataclass
class ExportData:
    """Everything an export writes, read from one campaign.

    Attributes
    ----------
    config : CampaignConfig
        The campaign configuration (``[study]``, ``[site]``, ``[campaign]``).
    traits : pandas.DataFrame
        The long trait table (``capture_id, plot_id, time, organ, trait, value, unit, qc,
        method, step``), times in UTC.
    captures : pandas.DataFrame
        The results database's ``captures`` table joined with the manifest's image columns
        (``file_<sensor>``), one row per capture.
    plots : pandas.DataFrame
        plots.csv as text.
    sensors : list of str
        The manifest's sensor columns.
    run : dict
        The last finished run (``run_id``, ``phenofuse_version``, ``config_hash``,
        ``finished_at``), empty when there is none.
    analysis : dict of str to pandas.DataFrame
        ``analysis_<name>`` tables by name (empty before ``phenofuse analyse``).
    models : dict of str to dict
        Saved PLSR models (``results/models/<target>.json``) by target.
    """

    config: CampaignConfig
    traits: pd.DataFrame
    captures: pd.DataFrame
    plots: pd.DataFrame
    sensors: list[str]
    run: dict
    analysis: dict[str, pd.DataFrame] = field(default_factory=dict)
    models: dict[str, dict] = field(default_factory=dict)

    @property
    def timezone(self) -> str:
        return self.config.site.timezone


def _rig_sensors(cfg: CampaignConfig) -> list[str]:
    """The rig's camera names (the manifest's image columns)."""
    from phenofuse.config import RigConfig

    try:
        return list(RigConfig.load(cfg.resolve(cfg.paths.rig)).cameras)
    except (OSError, ValueError) as exc:
        raise ExportInputError(
            f"{cfg.resolve(cfg.paths.rig)}: {exc}; run 'phenofuse validate' to see why"
        ) from exc


def collect(config_path: str | Path) -> ExportData:
    """Read the campaign's results for an export.

    Raises
    ------
    ExportInputError
        When the results database or plots.csv is missing or unreadable.
    """
    import duckdb

    from phenofuse.io.tables import TableError, read_table

    cfg = CampaignConfig.load(config_path)
    db = cfg.output_dir / "results.duckdb"
    if not db.is_file():
        raise ExportInputError(
            f"{db}: results database not found; run 'phenofuse run {config_path}' first"
        )
    con = duckdb.connect(str(db), read_only=True)
    try:
        con.execute("SET TimeZone = 'UTC'")
        traits = con.execute("SELECT * FROM traits ORDER BY capture_id, organ, trait, step").df()
        captures = con.execute("SELECT * FROM captures ORDER BY time, capture_id").df()
        run = con.execute(
            "SELECT run_id, phenofuse_version, config_hash, finished_at FROM runs "
            "WHERE finished_at IS NOT NULL ORDER BY finished_at DESC LIMIT 1"
        ).df()
        names = [
            r[0]
            for r in con.execute(
                "SELECT table_name FROM information_schema.tables "
                "WHERE table_name LIKE 'analysis_%' ORDER BY table_name"
            ).fetchall()
        ]
        analysis = {n.removeprefix("analysis_"): con.execute(f'SELECT * FROM "{n}"').df()
                    for n in names}  # fmt: skip
    finally:
        con.close()
    try:
        plots = read_table(cfg.resolve(cfg.paths.plots)).astype(str)
        manifest = read_table(cfg.resolve(cfg.paths.captures)).astype(str)
    except TableError as exc:
        raise ExportInputError(str(exc)) from exc
    sensors = [c for c in _rig_sensors(cfg) if c in manifest.columns]
    files = manifest[["capture_id", *sensors]].rename(columns={s: f"file_{s}" for s in sensors})
    captures = captures.merge(files, on="capture_id", how="left")
    models = {}
    for path in sorted((cfg.output_dir / "models").glob("*.json")):
        try:
            models[path.stem] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ExportInputError(f"{path}: unreadable model ({exc}); rerun 'phenofuse "
                                   f"analyse {config_path}'") from exc  # fmt: skip
    run_row = {} if run.empty else run.iloc[0].to_dict()
    if run_row:
        run_row["finished_at"] = pd.Timestamp(run_row["finished_at"]).isoformat()
    return ExportData(
        config=cfg,
        traits=traits,
        captures=captures,
        plots=plots,
        sensors=sensors,
        run=run_row,
        analysis=analysis,
        models=models,
    )
