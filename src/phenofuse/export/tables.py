"""The export's tables, pure: variables and the wide tables per observation level.

Levels (docs/export.md#wide):

``capture``
    one row per capture (canopy and panel), one column per image variable with the
    capture's value as the trait table has it, flagged values included (their reasons in the
    ``value_qc`` column), plus the capture's thermal time when ``phenofuse analyse`` has run.
``plot_date``
    one row per plot and local date: per image variable the **mean of the date's captures,
    flagged values left out** (the values the analysis' models, letters and season curves
    use, :func:`phenofuse.agronomy.campaign.plot_date_means`); the reference measurements
    (``<variable>_measured``) and the PLSR predictions (``<target>_predicted``).
``plot``
    one row per plot: the season-curve summaries (integrals over the periods, maximum and
    its time) of ``phenofuse analyse``.
``treatment_date``
    the Tukey letters between treatments per trait and date (when analysed).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from phenofuse.export.variables import (
    ObservationVariable,
    analysis_variable,
    dynamics_variable,
    image_variable,
    predicted_variable,
    reference_variable,
)

#: Identifier columns of each level (before the variables).
ID_COLUMNS = {
    "capture": ["capture_id", "plot_id", "time", "date", "kind", "status", "qc", "value_qc"],
    "plot_date": ["plot_id", "<plots.csv columns>", "date", "n_captures"],
    "plot": ["plot_id", "<plots.csv columns>"],
}


def local_dates(times: pd.Series, timezone: str) -> pd.Series:
    """Calendar dates (``YYYY-MM-DD`` strings) of UTC times in the site's time zone."""
    t = pd.to_datetime(times, utc=True).dt.tz_convert(timezone)
    return t.dt.strftime("%Y-%m-%d")


def image_variables(traits: pd.DataFrame) -> list[ObservationVariable]:
    """One variable per ``(trait, organ)`` of the trait table, sorted by id."""
    out = []
    for (trait, organ), g in traits.groupby(["trait", "organ"], sort=True):
        units = g["unit"].dropna().astype(str).unique()
        methods = tuple(g["method"].dropna().astype(str)) if "method" in g else ()
        out.append(image_variable(trait, organ, units[0] if len(units) else "1", methods))
    return sorted(out, key=lambda v: v.id)


def _value_qc(traits: pd.DataFrame) -> pd.Series:
    """Per capture: its flagged values, ``reasons (variable, variable); ...`` (one entry per
    distinct qc text), empty when none."""
    flagged = traits[traits["qc"].fillna("").astype(str) != ""]
    if flagged.empty:
        return pd.Series(dtype=str)
    flagged = flagged.assign(variable=flagged["trait"] + "@" + flagged["organ"])

    def one(g: pd.DataFrame) -> str:
        groups = g.groupby("qc", sort=True)["variable"].agg(lambda v: ", ".join(sorted(v)))
        return "; ".join(f"{qc} ({names})" for qc, names in groups.items())

    return flagged.groupby("capture_id")[["qc", "variable"]].apply(one)


def plot_columns(plots: pd.DataFrame) -> list[str]:
    """plots.csv columns repeated beside ``plot_id`` in the plot-level tables."""
    return [c for c in plots.columns if c != "plot_id"]


def capture_table(
    traits: pd.DataFrame,
    captures: pd.DataFrame,
    timezone: str,
    capture_times: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The ``capture`` level: one row per capture, one column per image variable."""
    t = traits.assign(variable=traits["trait"] + "@" + traits["organ"])
    wide = t.pivot_table(
        index="capture_id", columns="variable", values="value", aggfunc="first", dropna=False
    )
    base = captures[["capture_id", "plot_id", "time", "kind", "status", "qc"]].copy()
    base["plot_id"] = base["plot_id"].fillna("").astype(str)
    base["date"] = local_dates(base["time"], timezone)
    base["time"] = pd.to_datetime(base["time"], utc=True).dt.tz_convert(timezone)
    base["time"] = base["time"].map(lambda x: x.isoformat())
    base["value_qc"] = base["capture_id"].map(_value_qc(traits)).fillna("")
    out = base[ID_COLUMNS["capture"]].merge(wide.reset_index(), on="capture_id", how="left")
    if capture_times is not None and len(capture_times):
        ct = capture_times[["capture_id", "thermal_time", "pvtu"]]
        out = out.merge(ct, on="capture_id", how="left")
    return out.sort_values(["time", "capture_id"], ignore_index=True)


def plot_date_table(
    traits: pd.DataFrame,
    captures: pd.DataFrame,
    plots: pd.DataFrame,
    timezone: str,
    references: pd.DataFrame | None = None,
    predictions: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The ``plot_date`` level: per plot and local date, the mean of the unflagged values of
    its canopy captures, the references and the predictions."""
    from phenofuse.agronomy.campaign import plot_date_means

    canopy = captures.loc[captures["kind"] == "canopy", "capture_id"]
    t = traits[traits["capture_id"].isin(canopy) & (traits["plot_id"].fillna("") != "")]
    means = plot_date_means(t, plots, timezone)
    means["date"] = means["date"].dt.strftime("%Y-%m-%d")
    means["variable"] = means["trait"] + "@" + means["organ"]
    wide = means.pivot_table(index=["plot_id", "date"], columns="variable", values="value")
    t = t.assign(date=local_dates(t["time"], timezone))
    n = t.groupby(["plot_id", "date"])["capture_id"].nunique().rename("n_captures")
    out = n.to_frame().join(wide, how="left").reset_index()
    for extra in (references, predictions):
        if extra is not None and len(extra):
            w = extra.pivot_table(index=["plot_id", "date"], columns="variable", values="value")
            out = out.merge(w.reset_index(), on=["plot_id", "date"], how="outer")
    out["n_captures"] = out["n_captures"].fillna(0).astype(int)
    info = plots[["plot_id", *plot_columns(plots)]].astype(str)
    out = info.merge(out, on="plot_id", how="right")
    return out.sort_values(["plot_id", "date"], ignore_index=True)


def reference_rows(refs: pd.DataFrame) -> tuple[pd.DataFrame, list[ObservationVariable]]:
    """References (canonical names and units) as ``plot_id, date, variable, value`` rows."""
    from phenofuse.agronomy.references import VARIABLES

    r = refs.copy()
    r["date"] = pd.to_datetime(r["date"]).dt.strftime("%Y-%m-%d")
    variables = []
    for name, g in r.groupby("variable", sort=True):
        spec = VARIABLES.get(name)
        unit = str(g["unit"].iloc[0])
        variables.append(reference_variable(name, unit, spec.description if spec else name))
    r["variable"] = r["variable"] + "_measured"
    return r[["plot_id", "date", "variable", "value"]], variables


def prediction_rows(
    plot_dates: pd.DataFrame | None, dynamics: pd.DataFrame | None, models: dict[str, dict]
) -> tuple[pd.DataFrame, pd.DataFrame, list[ObservationVariable]]:
    """Each saved PLSR model applied to every plot (and date) that has all its features.

    ``plot_dates`` is the analysis' ``plot_dates`` table (long: ``plot_id, date, organ, trait,
    value``), the models' training inputs. A model on plot-date traits (``<trait>@<organ>``)
    predicts per plot and date; a model with season features (``...:max``,
    ``...:<period>``: the yield model) predicts per plot, on
    :func:`phenofuse.agronomy.modelling.yield_predictors` of ``plot_dates`` and ``dynamics``.

    Returns
    -------
    plot_date_rows, plot_rows : pandas.DataFrame
        ``plot_id, date, variable, value`` and ``plot_id, variable, value``.
    variables : list of ObservationVariable
    """
    from phenofuse.agronomy.modelling import yield_predictors
    from phenofuse.agronomy.plsr import predict_from_json

    by_date, by_plot, variables = [], [], []
    if plot_dates is None or plot_dates.empty or not models:
        return pd.DataFrame(columns=["plot_id", "date", "variable", "value"]), pd.DataFrame(
            columns=["plot_id", "variable", "value"]), []  # fmt: skip
    long = plot_dates.assign(
        feature=plot_dates["trait"] + "@" + plot_dates["organ"],
        date=pd.to_datetime(plot_dates["date"]).dt.strftime("%Y-%m-%d"),
    )
    x_date = long.pivot_table(index=["plot_id", "date"], columns="feature", values="value")
    for target, model in sorted(models.items()):
        feats = list(model.get("features", []))
        seasonal = any(":" in f for f in feats)
        if seasonal:
            x = yield_predictors(plot_dates, dynamics, feats)[0].set_index("plot_id")
        else:
            x = x_date
        if not feats or any(f not in x.columns for f in feats):
            continue
        ok = x[feats].dropna()
        if ok.empty:
            continue
        values = np.asarray(predict_from_json(model, ok.reset_index()), float).ravel()
        keys = ok.reset_index()[["plot_id"] if seasonal else ["plot_id", "date"]]
        rows = keys.assign(variable=f"{target}_predicted", value=values)
        (by_plot if seasonal else by_date).append(rows)
        unit = str(model.get("target_unit", ""))
        variables.append(
            predicted_variable(target, unit, model, level="plot" if seasonal else "plot_date")
        )
    date_rows = (
        pd.concat(by_date, ignore_index=True)
        if by_date
        else pd.DataFrame(columns=["plot_id", "date", "variable", "value"])
    )
    plot_rows = (pd.concat(by_plot, ignore_index=True) if by_plot
                 else pd.DataFrame(columns=["plot_id", "variable", "value"]))  # fmt: skip
    return date_rows, plot_rows, variables


def plot_table(
    dynamics: pd.DataFrame | None,
    plots: pd.DataFrame,
    time_unit: str = "°C·d",
    predictions: pd.DataFrame | None = None,
) -> tuple[pd.DataFrame, list[ObservationVariable]]:
    """The ``plot`` level: season-curve summaries of every fitted curve, and the per-plot
    predictions (``plot_id, variable, value``)."""
    extra = (
        []
        if predictions is None or predictions.empty
        else list(predictions[["plot_id", "variable", "value"]].itertuples(index=False, name=None))
    )
    if (dynamics is None or dynamics.empty) and not extra:
        return pd.DataFrame(columns=["plot_id"]), []
    if dynamics is None:
        dynamics = pd.DataFrame(columns=["plot_id", "trait", "organ", "unit", "smoothing"])
    summaries = [c for c in dynamics.columns if c.startswith("integral_")]
    summaries += ["max_value", "max_time"]
    rows, variables = [], {}
    for r in dynamics.itertuples(index=False):
        for s in summaries:
            v = getattr(r, s, np.nan)
            if v is None or not np.isfinite(float(v)):
                continue
            unit = str(r.unit or "1")
            unit = (f"{unit}·{time_unit}" if s.startswith("integral_")
                    else time_unit if s == "max_time" else unit)  # fmt: skip
            var = dynamics_variable(r.trait, r.organ, s, unit, str(r.smoothing))
            variables.setdefault(var.id, var)
            rows.append((r.plot_id, var.id, float(v)))
    rows += extra
    if not rows:
        return pd.DataFrame(columns=["plot_id"]), []
    long = pd.DataFrame(rows, columns=["plot_id", "variable", "value"])
    wide = long.pivot_table(index="plot_id", columns="variable", values="value").reset_index()
    info = plots[["plot_id", *plot_columns(plots)]].astype(str)
    return info.merge(wide, on="plot_id", how="right"), sorted(
        variables.values(), key=lambda v: v.id
    )


def capture_time_variables(capture_times: pd.DataFrame | None) -> list[ObservationVariable]:
    """Thermal time and PVTU, when the analysis has them."""
    if capture_times is None or capture_times.empty:
        return []
    return [analysis_variable("thermal_time", "°C·d"), analysis_variable("pvtu", "°C·d")]


def data_dictionary(
    variables: list[ObservationVariable], tables: dict[str, pd.DataFrame] | None = None
) -> pd.DataFrame:
    """One row per variable: its level (of its observations), the wide tables that have it
    as a column, unit, trait, method, ontology terms, the method strings used."""
    tables = tables or {}
    rows = [
        {
            "variable": v.id,
            "level": v.level,
            "tables": ",".join(n for n, t in tables.items() if v.id in t.columns),
            "kind": v.kind,
            "trait": v.trait,
            "organ": v.organ,
            "unit": v.unit,
            "trait_name": v.trait_name,
            "description": v.description,
            "method": v.method,
            "method_class": v.method_class,
            "ontology_relation": v.ontology.relation,
            "co_trait_id": v.ontology.trait_id,
            "co_trait_name": v.ontology.trait_name,
            "co_variable_id": v.ontology.variable_id,
            "co_variable_name": v.ontology.variable_name,
            "ontology_note": v.ontology.note,
            "methods_used": " | ".join(v.methods),
        }
        for v in variables
    ]
    return pd.DataFrame(rows)
