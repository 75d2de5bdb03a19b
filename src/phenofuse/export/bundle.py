"""What every export format writes, built once from the campaign's results (pure).

:func:`build_bundle` turns an :class:`~phenofuse.export.collect.ExportData` into a
:class:`Bundle`: the observation variables, the wide tables per level, the observations in
long form (one row per value, with its level, plot, date, time, capture, method and qc), the
study description, the provenance and the notes of what could not be exported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from phenofuse.export.collect import ExportData
from phenofuse.export.study import StudyDescription, describe_study
from phenofuse.export.tables import (
    capture_table,
    capture_time_variables,
    image_variables,
    local_dates,
    plot_date_table,
    plot_table,
    prediction_rows,
    reference_rows,
)
from phenofuse.export.variables import ObservationVariable

#: Columns of :attr:`Bundle.observations`.
OBSERVATION_COLUMNS = ["level", "plot_id", "date", "time", "capture_id", "variable", "value",
                       "method", "qc"]  # fmt: skip


@dataclass
class Bundle:
    """The content of an export, whatever its format.

    Attributes
    ----------
    variables : list of ObservationVariable
        Every variable with at least one value, sorted by level then id.
    tables : dict of str to pandas.DataFrame
        Wide tables by level (``capture``, ``plot_date``, ``plot``, ``treatment_date``).
    observations : pandas.DataFrame
        One row per value (:data:`OBSERVATION_COLUMNS`): image values per capture (time and
        capture id), references and predictions per plot and date, season summaries per plot.
    study : StudyDescription
        Investigation, studies, people, factors, events, material.
    provenance : dict
        Software version, configuration hash, run id, export time.
    plots, captures : pandas.DataFrame
        plots.csv and the captures with their image files (``file_<sensor>``).
    root : Path
        Folder of campaign.toml (image paths are relative to it).
    timezone : str
        Site time zone.
    notes : list of str
        What is not exported and why.
    """

    variables: list[ObservationVariable]
    tables: dict[str, pd.DataFrame]
    observations: pd.DataFrame
    study: StudyDescription
    provenance: dict
    plots: pd.DataFrame
    captures: pd.DataFrame
    root: Path
    timezone: str
    notes: list[str] = field(default_factory=list)

    def variable(self, vid: str) -> ObservationVariable:
        return next(v for v in self.variables if v.id == vid)


def _references(data: ExportData) -> pd.DataFrame | None:
    """The reference measurements in canonical names and units (the analysis' table when it
    ran, with the derived NNI and N content; else references.csv parsed)."""
    if "references" in data.analysis and len(data.analysis["references"]):
        return data.analysis["references"]
    path = data.config.resolve(data.config.paths.references)
    if path is None or not path.is_file():
        return None
    from phenofuse.agronomy.references import parse_references
    from phenofuse.io.tables import read_table

    return parse_references(read_table(path), str(path), data.plots["plot_id"].astype(str))


def build_bundle(data: ExportData, exported_at: str, config_hash: str) -> Bundle:
    """Everything an export writes (see the module docstring)."""
    from phenofuse import __version__

    notes: list[str] = []
    tz = data.timezone
    traits = data.traits
    ct = data.analysis.get("capture_times")
    variables = image_variables(traits) + capture_time_variables(ct)
    capture = capture_table(traits, data.captures, tz, ct)
    refs = _references(data)
    ref_rows, ref_vars = (reference_rows(refs) if refs is not None and len(refs)
                          else (None, []))  # fmt: skip
    dynamics = data.analysis.get("dynamics")
    pred_rows, pred_plot, pred_vars = prediction_rows(
        data.analysis.get("plot_dates"), dynamics, data.models
    )
    for target in sorted(set(data.models) - {v.trait for v in pred_vars}):
        notes.append(f"model {target}: its features are not all in the analysis tables; "
                     "no predictions exported")  # fmt: skip
    plot_date = plot_date_table(traits, data.captures, data.plots, tz, ref_rows, pred_rows)
    about = data.analysis.get("about")
    time_unit = "°C·d"
    if about is not None and "key" in about.columns:
        hit = about.loc[about["key"] == "time_unit", "value"]
        time_unit = str(hit.iloc[0]) if len(hit) else time_unit
    plot, dyn_vars = plot_table(dynamics, data.plots, time_unit, pred_plot)
    tables = {"capture": capture, "plot_date": plot_date}
    if len(plot):
        tables["plot"] = plot
    letters = data.analysis.get("letters")
    if letters is not None and len(letters):
        tables["treatment_date"] = letters
    if not data.analysis:
        notes.append("no analysis tables: run 'phenofuse analyse' to export thermal time, "
                     "season summaries, predictions and letters")  # fmt: skip
    variables += ref_vars + pred_vars + dyn_vars
    observations = _observations(traits, data, ct, ref_rows, pred_rows, plot)
    present = set(observations["variable"])
    variables = [v for v in variables if v.id in present]
    order = {"capture": 0, "plot_date": 1, "plot": 2}
    variables.sort(key=lambda v: (order[v.level], v.id))
    cap_dates = capture.loc[capture["kind"] == "canopy", ["plot_id", "date"]]
    cfg = data.config
    study = describe_study(cfg.study, cfg.campaign, cfg.site, data.plots, cap_dates)
    if study.constant_factors:
        notes.append("plots.csv columns with one level are not experimental factors (MIAPPE: "
                     "2+ values): " + ", ".join(study.constant_factors))  # fmt: skip
    provenance = {
        "software": "phenofuse",
        "software_version": __version__,
        "config_hash": config_hash,
        "run_id": data.run.get("run_id", ""),
        "run_config_hash": data.run.get("config_hash", ""),
        "run_finished_at": data.run.get("finished_at", ""),
        "run_phenofuse_version": data.run.get("phenofuse_version", ""),
        "exported_at": exported_at,
        "campaign": data.config.campaign.name,
        "config_path": str(data.config._source or ""),
    }
    return Bundle(
        variables, tables, observations, study, provenance, data.plots, data.captures,
        data.config.root, tz, notes,
    )  # fmt: skip


def _observations(traits, data: ExportData, ct, ref_rows, pred_rows, plot) -> pd.DataFrame:
    tz = data.timezone
    parts = []
    t = traits.assign(
        level="capture",
        date=local_dates(traits["time"], tz),
        time=pd.to_datetime(traits["time"], utc=True).dt.tz_convert(tz).map(
            lambda x: x.isoformat()),
        variable=traits["trait"] + "@" + traits["organ"],
    )  # fmt: skip
    parts.append(t[t["value"].notna()])
    if ct is not None and len(ct):
        times = pd.to_datetime(ct["time"], utc=True).dt.tz_convert(tz)
        for name in ("thermal_time", "pvtu"):
            parts.append(pd.DataFrame({
                "level": "capture", "plot_id": ct["plot_id"], "capture_id": ct["capture_id"],
                "date": times.dt.strftime("%Y-%m-%d"), "time": times.map(lambda x: x.isoformat()),
                "variable": name, "value": ct[name], "method": "", "qc": "",
            }))  # fmt: skip
    for rows in (ref_rows, pred_rows):
        if rows is not None and len(rows):
            parts.append(rows.assign(level="plot_date", time="", capture_id="", method="", qc=""))
    if plot is not None and len(plot):
        values = [c for c in plot.columns if c not in data.plots.columns]
        long = plot.melt(id_vars="plot_id", value_vars=values, var_name="variable",
                         value_name="value").dropna()  # fmt: skip
        parts.append(long.assign(level="plot", date="", time="", capture_id="", method="",
                                 qc=""))  # fmt: skip
    obs = pd.concat([p.reindex(columns=OBSERVATION_COLUMNS) for p in parts], ignore_index=True)
    obs = obs[pd.to_numeric(obs["value"], errors="coerce").notna()]
    for c in OBSERVATION_COLUMNS:
        if c != "value":
            obs[c] = obs[c].fillna("").astype(str)
    return obs.reset_index(drop=True)
