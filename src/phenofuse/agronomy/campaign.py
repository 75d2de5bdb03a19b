"""The campaign analysis: from the capture traits to the agronomic answers.

:func:`analyse_tables` is pure: it takes the trait table of a run, the plots, weather and
reference tables and the ``[analysis]`` parameters, and returns every analysis table plus the
reasons why some analyses could not be made. :func:`analyse_campaign` reads those inputs from
a campaign folder, writes the tables into the results database (``analysis_<name>``) and as
CSV under ``results/analysis/``, and the fitted models as JSON under ``results/models/``.

What is computed (docs/methods/README.md#campaign-analysis):

1. thermal time and PVTU of every capture from its plot's sowing date (``capture_times``);
2. per plot and date, the mean of each image trait over the plot's captures (``plot_dates``);
3. the reference measurements with the derived NNI and N content (``references``);
4. per plot, organ and trait, the season curve and its period integrals (``dynamics``);
5. per trait of ``[analysis.stats] traits`` and per date, Tukey HSD letters between the
   treatments (``letters``) and the two-way mixed ANOVA (``anova``);
6. PLSR models from the image traits to each reference variable (``models``) and the yield
   models (``yield_models``);
7. what the tables mean and where they come from (``about``: time axis and its unit, the
   periods, the parameters that shape the results; :func:`analyse_campaign` adds the
   software version, the configuration hash and the run whose traits were analysed).

Each step runs when its inputs exist; otherwise the reason lands in ``notes``.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from phenofuse.params.agronomy import AnalysisParams

log = logging.getLogger(__name__)

#: Columns of every notes row.
NOTE_COLUMNS = ("analysis", "subject", "reason")


class AnalysisInputError(ValueError):
    """An input table of the analysis is unusable (the message names file, column and fix)."""


@dataclass
class AnalysisResult:
    """What :func:`analyse_tables` produced.

    Attributes
    ----------
    tables : dict[str, pandas.DataFrame]
        Analysis tables by name (``capture_times``, ``plot_dates``, ``references``,
        ``dynamics``, ``curves``, ``letters``, ``anova``, ``models``, ``yield_models``); only the
        ones that could be computed.
    models : dict[str, dict]
        Fitted PLSR models as JSON-ready dicts, by target.
    notes : pandas.DataFrame
        ``analysis, subject, reason``: what was not computed and why.
    """

    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    models: dict[str, dict] = field(default_factory=dict)
    notes: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=NOTE_COLUMNS))


def _note(notes: list[tuple[str, str, str]], analysis: str, subject: str, reason: str) -> None:
    notes.append((analysis, subject, reason))
    log.info("analysis %s %s: %s", analysis, subject, reason)


def feature_name(organ: str, trait: str) -> str:
    """Column name of an image trait in the model tables: ``<trait>@<organ>``."""
    return f"{trait}@{organ}"


def _local_dates(times: pd.Series, timezone: str) -> pd.Series:
    t = pd.to_datetime(times, utc=True)
    return t.dt.tz_convert(timezone).dt.tz_localize(None).dt.normalize()


def plot_date_means(traits: pd.DataFrame, plots: pd.DataFrame, timezone: str) -> pd.DataFrame:
    """Mean of each image trait per plot, local date and organ, over the plot's captures.

    Values flagged by a ``qc`` reason are left out (they are counted in ``n_flagged``).

    Parameters
    ----------
    traits
        The run's trait table (``capture_id, plot_id, time, organ, trait, value, unit, qc``).
    plots
        plots.csv (``plot_id``, ``trial``, ``treatment``, ...).
    timezone
        Site time zone: dates are local calendar days.

    Returns
    -------
    pandas.DataFrame
        ``plot_id, date, organ, trait, unit, value, n_captures, n_flagged`` plus the plot's
        ``trial`` and ``treatment`` (when plots.csv has them) and ``time`` (mean capture time).
    """
    t = traits[np.isfinite(traits["value"].astype(float))].copy()
    t["time"] = pd.to_datetime(t["time"], utc=True)
    t["date"] = _local_dates(t["time"], timezone)
    flagged = t["qc"].fillna("").astype(str) != ""
    t["flagged"] = flagged
    keys = ["plot_id", "date", "organ", "trait"]
    good = t[~flagged]
    out = good.groupby(keys, sort=True).agg(
        value=("value", "mean"),
        unit=("unit", "first"),
        n_captures=("capture_id", "nunique"),
        time=("time", "mean"),
    )
    n_flagged = t[flagged].groupby(keys).size().rename("n_flagged")
    out = out.join(n_flagged, how="left").fillna({"n_flagged": 0}).reset_index()
    out["n_flagged"] = out["n_flagged"].astype(int)
    extra = [c for c in ("trial", "treatment") if c in plots.columns]
    if extra:
        out = out.merge(plots[["plot_id", *extra]].astype(str), on="plot_id", how="left")
    return out


def _thermal(
    plot_dates: pd.DataFrame,
    captures: pd.DataFrame,
    plots: pd.DataFrame,
    weather: pd.DataFrame | None,
    site: tuple[float, str],
    params: AnalysisParams,
    notes: list,
) -> tuple[pd.DataFrame | None, pd.DataFrame]:
    """Thermal time and PVTU of each capture; the plot-date table gets both columns."""
    from phenofuse.agronomy.thermal import WeatherCoverageError, captures_thermal_time

    latitude, timezone = site
    if weather is None:
        _note(notes, "thermal_time", "campaign", "no weather table ([paths] weather)")
        return None, plot_dates.assign(thermal_time=np.nan, pvtu=np.nan)
    try:
        tt = captures_thermal_time(
            captures, plots, weather, latitude, timezone, params.thermal_time
        )
    except (WeatherCoverageError, ValueError) as exc:
        _note(notes, "thermal_time", "campaign", str(exc))
        return None, plot_dates.assign(thermal_time=np.nan, pvtu=np.nan)
    ct = pd.concat([captures[["capture_id", "plot_id", "time"]], tt], axis=1)
    ct["date"] = _local_dates(ct["time"], timezone)
    per_day = ct.groupby(["plot_id", "date"])[["thermal_time", "pvtu"]].mean().reset_index()
    return ct, plot_dates.merge(per_day, on=["plot_id", "date"], how="left")


def _dynamics(
    plot_dates: pd.DataFrame, params: AnalysisParams, notes: list
) -> tuple[pd.DataFrame | None, pd.DataFrame | None]:
    from phenofuse.agronomy.dynamics import season_dynamics

    p = params.dynamics
    axis = p.time_axis
    if plot_dates[axis].isna().all():
        _note(notes, "dynamics", "campaign", f"no {axis} for the captures (see thermal_time)")
        return None, None
    d = season_dynamics(
        plot_dates.dropna(subset=[axis]),
        time_col=axis,
        periods=p.periods,
        smoothing=p.smoothing,
        min_dates=p.min_dates,
    )
    reasons = d.summary["reason"].fillna("").astype(str)
    if (reasons != "").all():
        most = int(d.summary["n_dates"].max()) if len(d.summary) else 0
        _note(
            notes,
            "dynamics",
            "campaign",
            f"no curve could be fitted: the longest series has {most} date(s), a cubic "
            f"smoothing spline needs at least {p.min_dates} ([analysis.dynamics] min_dates)",
        )
    return d.summary, d.curves


def _letters(rows: pd.DataFrame, where: str, alpha: float, notes: list, **labels) -> list:
    """Tukey letters between the treatments on each date of one trial."""
    from phenofuse.agronomy.stats import letters_by

    out = []
    for day, one in rows.groupby("date", sort=True):
        if one.groupby("treatment").size().min() < 2:
            _note(notes, "stats", f"{where} {day}", "a treatment has fewer than 2 plots")
            continue
        try:
            out.append(letters_by(one, "value", "treatment", "date", alpha=alpha).assign(**labels))
        except ValueError as exc:
            _note(notes, "stats", f"{where} {day}", str(exc))
    return out


def _stats(
    plot_dates: pd.DataFrame, params: AnalysisParams, notes: list
) -> tuple[pd.DataFrame | None, pd.DataFrame | None]:
    """Per selected trait and trial: Tukey letters between the treatments on each date, and
    the two-way mixed ANOVA (date within plots, treatment between)."""
    from phenofuse.agronomy.stats import mixed_anova_table

    p = params.stats
    if "treatment" not in plot_dates.columns:
        _note(notes, "stats", "campaign", "plots.csv has no treatment column")
        return None, None
    letters, anova = [], []
    for spec in p.traits:
        trait, _, organ = spec.partition("@")
        organ = organ or "image"
        sub = plot_dates[(plot_dates.trait == trait) & (plot_dates.organ == organ)]
        subject = feature_name(organ, trait)
        if sub.empty:
            _note(notes, "stats", subject, "no values in the trait table")
            continue
        if sub["treatment"].nunique() < 2:
            _note(notes, "stats", subject, "fewer than two treatments")
            continue
        dated = sub.assign(date=sub["date"].dt.strftime("%Y-%m-%d"))
        trials = dated.groupby("trial") if "trial" in dated.columns else [("", dated)]
        for trial, one in trials:
            where = f"{subject} {trial}".strip()
            letters += _letters(one, where, p.alpha, notes, organ=organ, trait=trait, trial=trial)
            complete = one.groupby("plot_id")["date"].nunique()
            if one["date"].nunique() < 2 or (complete >= 2).sum() < 4:
                _note(notes, "stats", where, "mixed ANOVA needs 2 dates and 4 plots seen twice")
                continue
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", UserWarning)
                    a = mixed_anova_table(
                        one, "value", within="date", between="treatment", subject="plot_id"
                    )
                for w in caught:  # e.g. plots without every date, left out
                    _note(notes, "stats", where, f"mixed ANOVA: {w.message}")
            except ValueError as exc:
                _note(notes, "stats", where, f"mixed ANOVA: {exc}")
            else:
                anova.append(a.assign(organ=organ, trait=trait, trial=trial))
    lt = pd.concat(letters, ignore_index=True) if letters else None
    at = pd.concat(anova, ignore_index=True) if anova else None
    return lt, at


def analyse_tables(
    traits: pd.DataFrame,
    captures: pd.DataFrame,
    plots: pd.DataFrame,
    *,
    latitude: float,
    timezone: str,
    weather: pd.DataFrame | None = None,
    references: pd.DataFrame | None = None,
    params: AnalysisParams | None = None,
) -> AnalysisResult:
    """Every campaign analysis the tables allow (pure: no file is read or written).

    Parameters
    ----------
    traits
        Trait table of the run.
    captures
        Canopy captures (``capture_id, plot_id, time``).
    plots
        plots.csv as strings.
    latitude, timezone
        Site latitude (deg, north positive) and IANA time zone.
    weather
        weather.csv (``time``, ``air_temperature_c``, ...), or None.
    references
        Parsed references (:func:`phenofuse.agronomy.references.parse_references`), or None.
    params
        ``[analysis]``.

    Returns
    -------
    AnalysisResult
    """
    from phenofuse.agronomy.references import add_derived

    p = params or AnalysisParams()
    notes: list[tuple[str, str, str]] = []
    result = AnalysisResult()
    traits = traits[traits["organ"].notna() & traits["trait"].notna()]
    if traits.empty:
        _note(notes, "campaign", "traits", "the trait table is empty: run the pipeline first")
        result.notes = pd.DataFrame(notes, columns=NOTE_COLUMNS)
        return result
    plot_dates = plot_date_means(traits, plots, timezone)
    ct, plot_dates = _thermal(plot_dates, captures, plots, weather, (latitude, timezone), p, notes)
    if ct is not None:
        result.tables["capture_times"] = ct
    result.tables["plot_dates"] = plot_dates
    refs = None
    if references is None or references.empty:
        _note(notes, "references", "campaign", "no references table ([paths] references)")
    else:
        refs = add_derived(references, p.nitrogen)
        result.tables["references"] = refs
    summary, curves = _dynamics(plot_dates, p, notes)
    if summary is not None:
        result.tables["dynamics"] = summary
        result.tables["curves"] = curves
    letters, anova = _stats(plot_dates, p, notes)
    if letters is not None:
        result.tables["letters"] = letters
    if anova is not None:
        result.tables["anova"] = anova
    if refs is not None:
        from phenofuse.agronomy.modelling import fit_campaign_models

        fit_campaign_models(plot_dates, refs, summary, p, result, notes)
    result.notes = pd.DataFrame(notes, columns=NOTE_COLUMNS)
    result.tables["about"] = about_table(p)
    return result


#: Columns of the ``about`` table.
ABOUT_COLUMNS = ("key", "value", "description")


def about_table(params: AnalysisParams, **provenance: str) -> pd.DataFrame:
    """What the analysis tables mean: one row per setting that shapes them.

    Parameters
    ----------
    params
        ``[analysis]``.
    **provenance
        Further rows (key = value), e.g. ``phenofuse_version``, ``config_hash``, ``run_id``.

    Returns
    -------
    pandas.DataFrame
        ``key, value, description`` (values as strings).
    """
    import json

    d = params.dynamics
    unit = "°C·d" if d.time_axis == "thermal_time" else "PVTU (°C·d)"
    rows = [
        ("time_axis", d.time_axis, "time axis of curves, periods and maxima (dynamics)"),
        ("time_unit", unit, "unit of the time axis"),
        ("periods", json.dumps(d.periods, sort_keys=True), "integration periods [start, end]"),
        ("smoothing", str(d.smoothing), "smoothing of the season splines"),
        ("thermal_base_c", f"{params.thermal_time.base_temperature_c:g}", "base temperature (°C)"),
        ("alpha", f"{params.stats.alpha:g}", "significance level of ANOVA and Tukey letters"),
        ("models_average_by", params.models.average_by, "samples of the PLSR models"),
        ("models_max_days_apart", f"{params.models.max_days_apart:g}",
         "largest gap between an image date and its reference (d)"),
        ("models_seed", str(params.models.random_seed), "seed of the validation splits"),
    ]  # fmt: skip
    rows += [(k, str(v), "provenance") for k, v in provenance.items()]
    return pd.DataFrame(rows, columns=ABOUT_COLUMNS)


# ------------------------------------------------------------------------------------------
# I/O: the campaign folder and the results database
# ------------------------------------------------------------------------------------------


def _read_optional(path: Path | None, what: str) -> pd.DataFrame | None:
    from phenofuse.io.tables import TableError, read_table

    if path is None:
        return None
    try:
        return read_table(path)
    except TableError as exc:
        raise AnalysisInputError(f"{what}: {exc}") from exc


def analyse_campaign(config_path: str | Path, write: bool = True) -> AnalysisResult:
    """Analyse a campaign after ``phenofuse run``: read, analyse, write.

    Parameters
    ----------
    config_path
        campaign.toml.
    write
        Write the tables into ``results/results.duckdb`` (``analysis_<name>``, replaced each
        time), as CSV under ``results/analysis/`` and the models under ``results/models/``.

    Raises
    ------
    AnalysisInputError
        When an input table is unusable (a missing column, an unknown plot, a wrong unit):
        one message naming the file, the row or column and the fix.
    """
    import duckdb

    from phenofuse.agronomy.references import ReferencesError, parse_references
    from phenofuse.config import CampaignConfig
    from phenofuse.io.tables import TableError, read_table

    cfg = CampaignConfig.load(config_path)
    out = cfg.output_dir
    db = out / "results.duckdb"
    if not db.is_file():
        raise AnalysisInputError(
            f"{db}: results database not found; run 'phenofuse run {config_path}' first"
        )
    con = duckdb.connect(str(db), read_only=True)
    try:
        con.execute("SET TimeZone = 'UTC'")
        traits = con.execute(
            "SELECT t.* FROM traits t JOIN captures c USING (capture_id) WHERE c.kind = 'canopy'"
            " ORDER BY capture_id, organ, trait"
        ).df()
        captures = con.execute(
            "SELECT capture_id, plot_id, time FROM captures WHERE kind = 'canopy' "
            "ORDER BY time, capture_id"
        ).df()
        last = con.execute(
            "SELECT run_id, config_hash FROM runs WHERE finished_at IS NOT NULL "
            "ORDER BY finished_at DESC LIMIT 1"
        ).fetchone()
    finally:
        con.close()
    try:
        plots = read_table(cfg.resolve(cfg.paths.plots))
    except TableError as exc:
        raise AnalysisInputError(f"plots: {exc}") from exc
    if "plot_id" not in plots.columns:
        raise AnalysisInputError(
            f"{cfg.resolve(cfg.paths.plots)}: no column 'plot_id'; columns: "
            + ", ".join(plots.columns)
        )
    weather = _read_optional(cfg.resolve(cfg.paths.weather), "weather")
    refs = None
    ref_path = cfg.resolve(cfg.paths.references)
    if ref_path is not None:
        table = _read_optional(ref_path, "references")
        try:
            refs = parse_references(table, str(ref_path), plots["plot_id"].astype(str))
        except ReferencesError as exc:
            raise AnalysisInputError(str(exc)) from exc
    result = analyse_tables(
        traits,
        captures,
        plots,
        latitude=cfg.site.latitude,
        timezone=cfg.site.timezone,
        weather=weather,
        references=refs,
        params=cfg.analysis,
    )
    from phenofuse import __version__

    result.tables["about"] = about_table(
        cfg.analysis,
        phenofuse_version=__version__,
        traits_run_id=last[0] if last else "",
        run_config_hash=last[1] if last else "",
    )
    if write:
        write_analysis(result, out)
    return result


def write_analysis(result: AnalysisResult, output_dir: Path) -> None:
    """Tables into the results database (``analysis_<name>``, each replaced in one
    transaction) and as CSV under ``analysis/``; models as JSON under ``models/``, under the
    campaign's lock (:mod:`phenofuse.pipeline.lock`; re-entrant: ``run`` already holds it)."""
    from phenofuse.pipeline.lock import campaign_lock

    with campaign_lock(output_dir, "analyse"):
        _write_analysis(result, output_dir)


def _write_analysis(result: AnalysisResult, output_dir: Path) -> None:
    import json

    import duckdb

    folder = output_dir / "analysis"
    folder.mkdir(parents=True, exist_ok=True)
    tables = dict(result.tables, notes=result.notes)
    con = duckdb.connect(str(output_dir / "results.duckdb"))
    try:
        con.execute("BEGIN TRANSACTION")
        old = con.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_name LIKE 'analysis_%'"
        ).fetchall()
        for (name,) in old:
            con.execute(f'DROP TABLE "{name}"')
        for name, df in tables.items():
            con.register("_df", df)
            con.execute(f'CREATE TABLE "analysis_{name}" AS SELECT * FROM _df')
            con.unregister("_df")
        con.execute("COMMIT")
    except Exception:
        con.execute("ROLLBACK")
        raise
    finally:
        con.close()
    for stale in folder.glob("*.csv"):
        if stale.stem not in tables:
            stale.unlink()
    for name, df in tables.items():
        tmp = folder / f".{name}.csv.tmp"
        df.to_csv(tmp, index=False, lineterminator="\n")
        tmp.replace(folder / f"{name}.csv")
    models = output_dir / "models"
    if result.models:
        models.mkdir(exist_ok=True)
    for target, model in result.models.items():
        tmp = models / f".{target}.json.tmp"
        tmp.write_text(json.dumps(model, indent=1, sort_keys=True))
        tmp.replace(models / f"{target}.json")
