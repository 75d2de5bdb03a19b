"""Campaign models: image traits matched to the destructive references, PLSR per reference
variable and the yield models (thesis Ch. VIII §2.4 and §4; docs/methods/models.md).

Samples are built from the analysis' plot-date table (:func:`phenofuse.agronomy.campaign.
plot_date_means`): each reference measurement is matched to the same plot's captures of the
nearest date at most ``[analysis.models] max_days_apart`` days away, then averaged per
treatment (trial x treatment x reference date, the thesis' "management scenario and date") or
kept per plot. A model is validated by repeated random splits (whole scenarios or plots drawn)
and, with several trials, by leaving each trial out in turn (the thesis' external validation).
"""

from __future__ import annotations

import fnmatch

import numpy as np
import pandas as pd

from phenofuse.params.agronomy import AnalysisParams

#: Columns of the ``models`` table.
MODEL_COLUMNS = (
    "target", "unit", "scheme", "n_samples", "n_features", "n_components", "n_test", "r2",
    "rmse", "bias", "r2_sd", "rmse_sd",
)  # fmt: skip


def _feature_table(plot_dates: pd.DataFrame) -> pd.DataFrame:
    """Wide table: one row per plot and date, one column per ``<trait>@<organ>``."""
    from phenofuse.agronomy.campaign import feature_name

    d = plot_dates.assign(feature=[feature_name(o, t) for o, t in zip(plot_dates.organ,
                                                                        plot_dates.trait,
                                                                        strict=True)])  # fmt: skip
    wide = d.pivot_table(index=["plot_id", "date"], columns="feature", values="value")
    wide.columns.name = None
    return wide.reset_index()


def _candidate_features(columns, params: AnalysisParams) -> list[str]:
    p = params.models
    if p.features:
        return [c for c in p.features if c in columns]
    keep = []
    for c in columns:
        trait = c.split("@", 1)[0]
        if not any(fnmatch.fnmatch(trait, pat) for pat in p.exclude):
            keep.append(c)
    return keep


def match_references(
    plot_dates: pd.DataFrame, refs: pd.DataFrame, max_days_apart: int
) -> pd.DataFrame:
    """Reference rows joined to the image features of the same plot's nearest date.

    Returns
    -------
    pandas.DataFrame
        One row per reference measurement: ``plot_id``, ``date`` (of the reference),
        ``image_date``, ``days_apart``, ``variable``, ``value`` (the reference, renamed
        ``reference``) and every feature column; references with no image date close enough
        are left out.
    """
    wide = _feature_table(plot_dates)
    refs = refs.assign(
        date=pd.to_datetime(refs["date"]).dt.normalize().astype("datetime64[ns]"),
        plot_id=refs["plot_id"].astype(str),
    )
    if wide.empty or refs.empty:
        return pd.DataFrame()
    wide = wide.assign(
        plot_id=wide["plot_id"].astype(str), image_date=wide["date"].astype("datetime64[ns]")
    )
    wide = wide.drop(columns="date").sort_values("image_date", kind="stable")
    left = refs[["plot_id", "date", "variable", "value"]].reset_index(drop=True)
    left["_row"] = np.arange(len(left))
    left = left.sort_values("date", kind="stable")
    # nearest image date of the same plot; of two equally near, the earlier one
    m = pd.merge_asof(
        left, wide, left_on="date", right_on="image_date", by="plot_id", direction="nearest"
    )
    m = m.dropna(subset=["image_date"])
    m["days_apart"] = (m["image_date"] - m["date"]).abs().dt.days.astype(int)
    m = m[m["days_apart"] <= max_days_apart].sort_values("_row", kind="stable")
    m = m.rename(columns={"value": "reference"}).drop(columns="_row")
    m["reference"] = m["reference"].astype(float)
    features = [c for c in wide.columns if c not in ("plot_id", "image_date")]
    cols = ["plot_id", *features, "date", "image_date", "days_apart", "variable", "reference"]
    return m[cols].reset_index(drop=True)


def _samples(matched: pd.DataFrame, plots_info: pd.DataFrame, features, by: str):
    """Model samples of one variable: per plot, or averaged per trial x treatment x date."""
    m = matched.merge(plots_info, on="plot_id", how="left")
    if by == "treatment" and "treatment" in m.columns:
        keys = [k for k in ("trial", "treatment") if k in m.columns] + ["date"]
        agg = m.groupby(keys, dropna=False)[[*features, "reference"]].mean().reset_index()
        agg["group"] = agg[[k for k in keys if k != "date"]].astype(str).agg("/".join, axis=1)
        return agg
    m["group"] = m["plot_id"]
    return m


def _usable(samples: pd.DataFrame, features: list[str], min_share: float = 0.9):
    """Features present in at least ``min_share`` of the samples and not constant."""
    keep, dropped = [], []
    for f in features:
        v = samples[f]
        if v.notna().mean() >= min_share and np.nanstd(v.to_numpy(float)) > 0:
            keep.append(f)
        else:
            dropped.append(f)
    return keep, dropped


def _rows(target: str, unit: str, fit, n: int) -> list[dict]:
    out = []
    for v in fit.validation.itertuples(index=False):
        out.append(
            dict(
                target=target,
                unit=unit,
                scheme=v.scheme,
                n_samples=n,
                n_features=len(fit.features),
                n_components=str(v.n_components),
                n_test=float(v.n_test),
                r2=float(v.r2_pooled),
                rmse=float(v.rmse_pooled),
                bias=float(v.bias_pooled),
                r2_sd=float(v.r2_sd),
                rmse_sd=float(v.rmse_sd),
            )  # fmt: skip
        )
    return out


def _external(target: str, unit: str, fit, n: int, trials: list[str]) -> list[dict]:
    """Rows of the trials held out one at a time that ``external_test_trials`` names."""
    from phenofuse.agronomy.plsr import regression_metrics

    out = []
    pred = fit.predictions[fit.predictions["scheme"] == "trial"]
    for trial in trials:
        sel = pred[pred["split"].astype(str) == trial]
        if sel.empty:
            continue
        m = regression_metrics(sel["observed"].to_numpy(), sel["predicted"].to_numpy())
        comp = fit.splits[(fit.splits.scheme == "trial") & (fit.splits.split.astype(str) == trial)]
        out.append(
            dict(
                target=target,
                unit=unit,
                scheme=f"external:{trial}",
                n_samples=n,
                n_features=len(fit.features),
                n_components=str(comp["n_components"].iloc[0]) if len(comp) else "",
                n_test=float(m["n"]),
                r2=float(m["r2"]),
                rmse=float(m["rmse"]),
                bias=float(m["bias"]),
                r2_sd=np.nan,
                rmse_sd=np.nan,
            )  # fmt: skip
        )
    return out


def fit_campaign_models(plot_dates, refs, summary, params: AnalysisParams, result, notes) -> None:
    """PLSR per reference variable of ``[analysis.models] targets`` and the yield models;
    tables ``models``, ``model_samples``, ``yield_models`` and JSON models into ``result``."""
    from phenofuse.agronomy.campaign import _note
    from phenofuse.agronomy.plsr import ModelDataError, fit_plsr, model_to_dict

    p = params.models
    info_cols = [c for c in ("plot_id", "trial", "treatment") if c in plot_dates.columns]
    plots_info = plot_dates[info_cols].drop_duplicates("plot_id")
    matched = match_references(plot_dates, refs[refs.variable != "yield"], p.max_days_apart)
    columns = [c for c in _feature_table(plot_dates).columns if c not in ("plot_id", "date")]
    features = _candidate_features(columns, params)
    absent = [f for f in p.features if f not in columns]
    if absent:
        _note(notes, "models", "features", f"not in the trait table, left out: {', '.join(absent)}")
    rows, sample_tables = [], []
    for target in p.targets:
        sub = matched[matched.variable == target] if len(matched) else matched
        if sub.empty:
            _note(notes, "models", target, "no reference of it matched to an image date")
            continue
        samples = _samples(sub, plots_info, features, p.average_by)
        use, dropped = _usable(samples, features)
        samples = samples.dropna(subset=[*use, "reference"])
        if len(samples) < p.min_samples or not use:
            _note(
                notes, "models", target,
                f"{len(samples)} samples with {len(use)} usable traits: at least "
                f"{p.min_samples} needed ([analysis.models] min_samples)",
            )  # fmt: skip
            continue
        trials = samples["trial"].astype(str) if "trial" in samples.columns else None
        trial_col = "trial" if trials is not None and trials.nunique() >= 2 else None
        max_comp = max(1, min(p.max_components, len(use), len(samples) // 2))
        try:
            fit = fit_plsr(
                samples.rename(columns={"reference": target}),
                target,
                use,
                group="group",
                trial=trial_col,
                max_components=max_comp,
                n_repeats=p.n_splits,
                test_size=p.test_fraction,
                seed=p.random_seed,
            )
        except (ModelDataError, ValueError) as exc:
            _note(notes, "models", target, str(exc))
            continue
        unit = str(refs.loc[refs.variable == target, "unit"].iloc[0])
        rows += _rows(target, unit, fit, len(samples))
        rows += _external(target, unit, fit, len(samples), p.external_test_trials)
        result.models[target] = model_to_dict(fit, target_unit=unit, source="phenofuse analyse")
        sample_tables.append(samples.assign(target=target))
        if dropped:
            _note(notes, "models", target, f"traits left out (missing or constant): "
                  f"{', '.join(dropped[:12])}{' ...' if len(dropped) > 12 else ''}")  # fmt: skip
    if rows:
        result.tables["models"] = pd.DataFrame(rows, columns=MODEL_COLUMNS)
    if sample_tables:
        result.tables["model_samples"] = pd.concat(sample_tables, ignore_index=True)
    _yield(plot_dates, refs, summary, params, result, notes)


def yield_predictors(
    plot_dates: pd.DataFrame, summary: pd.DataFrame | None, specs: list[str]
) -> tuple[pd.DataFrame, dict[str, str]]:
    """Per-plot yield predictors from ``[analysis.models] yield_predictors`` specs.

    ``<trait>@<organ>`` is the plot's mean over its dates, ``...:max`` its season maximum
    (the fitted curve's when there is one, else the largest date mean) and ``...:<period>``
    the curve's integral over that period (°C·d x the trait's unit).

    Returns
    -------
    table : pandas.DataFrame
        ``plot_id`` and one column per spec.
    reasons : dict
        Spec -> why it is missing for every plot.
    """
    plots = sorted(plot_dates["plot_id"].astype(str).unique())
    table = pd.DataFrame({"plot_id": plots})
    reasons: dict[str, str] = {}
    for spec in specs:
        name, _, how = spec.partition(":")
        trait, _, organ = name.partition("@")
        organ = organ or "image"
        sub = plot_dates[(plot_dates.trait == trait) & (plot_dates.organ == organ)]
        if sub.empty:
            reasons[spec] = "not in the trait table"
            continue
        if how in ("", "mean"):
            values = sub.groupby("plot_id")["value"].mean()
        elif how == "max":
            values = sub.groupby("plot_id")["value"].max()
            if summary is not None and len(summary):
                s = summary[(summary.trait == trait) & (summary.organ == organ)]
                curve_max = s.set_index("plot_id")["max_value"].dropna()
                values = curve_max.combine_first(values)
        else:
            col = f"integral_{how}"
            if summary is None or col not in summary.columns:
                reasons[spec] = f"no season curves with a period {how!r}"
                continue
            s = summary[(summary.trait == trait) & (summary.organ == organ)]
            values = s.set_index("plot_id")[col]
        table[spec] = table["plot_id"].map(values.astype(float))
        if table[spec].isna().all():
            reasons[spec] = "no plot has a value (too few dates, or a period not covered)"
            table = table.drop(columns=spec)
    return table, reasons


def _yield(plot_dates, refs, summary, params: AnalysisParams, result, notes) -> None:
    from phenofuse.agronomy.campaign import _note
    from phenofuse.agronomy.plsr import model_to_dict
    from phenofuse.agronomy.yields import yield_models

    p = params.models
    y = refs[refs.variable == "yield"]
    if y.empty:
        _note(notes, "yield", "campaign", "no yield in the references")
        return
    table, reasons = yield_predictors(plot_dates, summary, p.yield_predictors)
    for spec, why in reasons.items():
        _note(notes, "yield", spec, why)
    per_plot = y.groupby("plot_id")["value"].mean().rename("yield")
    table = table.merge(per_plot, left_on="plot_id", right_index=True, how="inner")
    info = plot_dates[[c for c in ("plot_id", "trial") if c in plot_dates.columns]]
    table = table.merge(info.drop_duplicates("plot_id"), on="plot_id", how="left")
    predictors = [c for c in p.yield_predictors if c in table.columns]
    table = table.dropna(subset=[*predictors, "yield"])
    if len(table) < p.min_samples or not predictors:
        _note(notes, "yield", "campaign",
              f"{len(table)} plots with yield and every predictor: at least {p.min_samples} "
              "needed")  # fmt: skip
        return
    trial = "trial" if "trial" in table.columns and table["trial"].nunique() >= 2 else None
    m = yield_models(
        table, "yield", predictors, trial=trial, n_repeats=p.n_splits,
        test_size=p.test_fraction, seed=p.random_seed,
        max_components=max(1, min(p.max_components, len(predictors), len(table) // 2)),
    )  # fmt: skip
    single = m.single.assign(model="single")
    plsr = pd.DataFrame(_rows("yield", "t/ha", m.plsr, len(table))).assign(model="plsr")
    result.tables["yield_models"] = pd.concat([single, plsr], ignore_index=True)
    result.tables["yield_samples"] = table
    result.models["yield"] = model_to_dict(m.plsr, target_unit="t/ha", source="phenofuse analyse")
