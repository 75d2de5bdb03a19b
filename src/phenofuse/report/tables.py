"""Pure DataFrame transforms behind the report's tables and figures.

Every function takes frames shaped like the store's tables (``captures``, ``traits``, ``qc``;
see :mod:`phenofuse.pipeline.store`) and the campaign's ``plots.csv``, and returns a new
frame; nothing here reads files.
"""

from __future__ import annotations

import pandas as pd

#: Organs in the order the data contract lists them.
ORGANS = ("image", "plant", "leaves", "sunny_leaves", "shady_leaves", "ears")

#: Traits drawn per treatment and date, in this order, when present (``brf_<nm>`` bands are
#: added in ascending wavelength after ``ndvi``).
KEY_TRAITS = (
    "plant_ratio",
    "green_ratio",
    "leaf_ratio",
    "ear_ratio",
    "damage_ratio",
    "ear_density",
    "ear_count",
    "height_p95",
    "height_median",
    "ear_top_height",
    "leaf_angle_mean",
    "ndvi",
    "ndre",
    "cirededge",
    "temperature",
    "cwsi",
)

#: Conditions of the measurement, not crop traits: in the overview table, never in figures.
CONDITION_TRAITS = frozenset(
    {"sun_zenith", "cloudiness_index", "canopy_distance", "plausible_height_pct"}
)

SEVERITY_ORDER = {"error": 0, "warning": 1, "info": 2}

#: Label of captures whose plot has no treatment in plots.csv.
NO_TREATMENT = "(no treatment)"


def _organ_rank(organ: str) -> int:
    return ORGANS.index(organ) if organ in ORGANS else len(ORGANS)


def _brf_nm(trait: str) -> float | None:
    if trait.startswith("brf_"):
        try:
            return float(trait[4:])
        except ValueError:
            return None
    return None


def trait_rank(trait: str) -> tuple[float, float, str]:
    """Sort key: key traits first (in :data:`KEY_TRAITS` order, BRF bands right after NDVI by
    wavelength), then the others alphabetically, conditions last."""
    nm = _brf_nm(trait)
    if nm is not None:
        return (KEY_TRAITS.index("ndvi") + 0.5, nm, trait)
    if trait in KEY_TRAITS:
        return (float(KEY_TRAITS.index(trait)), 0.0, trait)
    if trait in CONDITION_TRAITS:
        return (len(KEY_TRAITS) + 1.0, 0.0, trait)
    return (float(len(KEY_TRAITS)), 0.0, trait)


def figure_traits(traits: pd.DataFrame) -> list[str]:
    """Traits that get a per-treatment figure: every trait present with at least one finite
    value, conditions excluded, in :func:`trait_rank` order."""
    if traits.empty:
        return []
    finite = traits[pd.to_numeric(traits["value"], errors="coerce").notna()]
    names = {t for t in finite["trait"].unique() if t not in CONDITION_TRAITS}
    return sorted(names, key=trait_rank)


def qc_summary(qc: pd.DataFrame) -> pd.DataFrame:
    """Every qc reason met: how many captures, at which step, one example.

    Parameters
    ----------
    qc
        Frame with columns ``capture_id, step, reason, message, severity``.

    Returns
    -------
    pandas.DataFrame
        Columns ``severity, reason, step, n_captures, example_capture, example_message``;
        errors first, then warnings, then anything else; within a severity the most frequent
        reason first.
    """
    cols = ["severity", "reason", "step", "n_captures", "example_capture", "example_message"]
    if qc.empty:
        return pd.DataFrame(columns=cols)
    q = qc.fillna("").sort_values(["capture_id", "step"])
    g = q.groupby(["severity", "reason", "step"], sort=False)
    out = g.agg(
        n_captures=("capture_id", "nunique"),
        example_capture=("capture_id", "first"),
        example_message=("message", "first"),
    ).reset_index()
    out["_sev"] = out["severity"].map(SEVERITY_ORDER).fillna(len(SEVERITY_ORDER))
    out = out.sort_values(
        ["_sev", "n_captures", "reason", "step"], ascending=[True, False, True, True]
    )
    return out[cols].reset_index(drop=True)


def problem_captures(captures: pd.DataFrame, qc: pd.DataFrame) -> pd.DataFrame:
    """Captures whose status is ``failed`` or ``partial``, plus manifest rows that never
    became a capture (status ``rejected``).

    Returns
    -------
    pandas.DataFrame
        Columns ``capture_id, plot_id, time, status, errors, warnings`` (reasons joined by
        ``"; "``), failed first, then partial, then rejected; by capture id within a status.
    """
    cols = ["capture_id", "plot_id", "time", "status", "errors", "warnings"]
    q = (
        qc.fillna("")
        if not qc.empty
        else pd.DataFrame(columns=["capture_id", "reason", "severity"])
    )

    def reasons(cid: str, severity: str) -> str:
        sel = q[(q["capture_id"] == cid) & (q["severity"] == severity)]
        return "; ".join(dict.fromkeys(sel["reason"]))

    rows = []
    bad = (
        captures[captures["status"].isin(["failed", "partial"])] if not captures.empty else captures
    )
    for r in bad.itertuples(index=False):
        rows.append(
            {
                "capture_id": r.capture_id,
                "plot_id": r.plot_id,
                "time": r.time,
                "status": r.status,
                "errors": reasons(r.capture_id, "error"),
                "warnings": reasons(r.capture_id, "warning"),
            }
        )
    known = set(captures["capture_id"]) if not captures.empty else set()
    if not q.empty:
        # rows of the manifest that never became a capture (the campaign's validation
        # problems have no capture and are not such a row)
        rejected = q.loc[~q["capture_id"].isin(known) & (q.get("step", "") != "validate")]
        for cid in dict.fromkeys(rejected["capture_id"]):
            rows.append(
                {
                    "capture_id": cid,
                    "plot_id": "",
                    "time": pd.NaT,
                    "status": "rejected",
                    "errors": reasons(cid, "error"),
                    "warnings": reasons(cid, "warning"),
                }
            )
    out = pd.DataFrame(rows, columns=cols)
    rank = {"failed": 0, "partial": 1, "rejected": 2}
    out["_r"] = out["status"].map(rank)
    return out.sort_values(["_r", "capture_id"])[cols].reset_index(drop=True)


def status_counts(captures: pd.DataFrame) -> dict[str, int]:
    """Number of captures per status (``ok``, ``partial``, ``failed``, ``nothing_to_do``)."""
    counts = {"ok": 0, "partial": 0, "failed": 0, "nothing_to_do": 0}
    if not captures.empty:
        for k, v in captures["status"].value_counts().items():
            counts[str(k)] = int(v)
    return counts


def trait_overview(traits: pd.DataFrame) -> pd.DataFrame:
    """Distribution of every (trait, organ) over captures.

    Parameters
    ----------
    traits
        The store's long trait table (``trait, organ, value, unit, qc, method`` used).

    Returns
    -------
    pandas.DataFrame
        Columns ``trait, organ, unit, n, n_missing, n_flagged, median, q25, q75, iqr,
        method, methods``: ``n`` finite values, ``n_missing`` NaN values, ``n_flagged``
        values with a non-empty ``qc``; quartiles over the finite values (NaN when none);
        ``method`` the most frequent method string and ``methods`` all of them, most
        frequent first. Sorted by :func:`trait_rank`, then organ.
    """
    cols = [
        "trait",
        "organ",
        "unit",
        "n",
        "n_missing",
        "n_flagged",
        "median",
        "q25",
        "q75",
        "iqr",
        "method",
        "methods",
    ]
    if traits.empty:
        return pd.DataFrame(columns=cols)
    t = traits.copy()
    t["value"] = pd.to_numeric(t["value"], errors="coerce")
    t["qc"] = t["qc"].fillna("")
    t["method"] = t["method"].fillna("")
    t["unit"] = t["unit"].fillna("")
    rows = []
    for (trait, organ), g in t.groupby(["trait", "organ"], sort=False):
        v = g["value"].dropna()
        methods = list(g["method"].value_counts().index)
        units = list(g["unit"].value_counts().index)
        q25, med, q75 = v.quantile([0.25, 0.5, 0.75]).tolist() if len(v) else [float("nan")] * 3
        rows.append(
            {
                "trait": trait,
                "organ": organ,
                "unit": ", ".join(units),
                "n": len(v),
                "n_missing": int(g["value"].isna().sum()),
                "n_flagged": int((g["qc"] != "").sum()),
                "median": med,
                "q25": q25,
                "q75": q75,
                "iqr": q75 - q25,
                "method": methods[0] if methods else "",
                "methods": methods,
            }
        )
    out = pd.DataFrame(rows, columns=cols)
    out["_k"] = [
        (trait_rank(a), _organ_rank(b)) for a, b in zip(out["trait"], out["organ"], strict=True)
    ]
    return out.sort_values("_k")[cols].reset_index(drop=True)


def with_treatment(traits: pd.DataFrame, plots: pd.DataFrame) -> pd.DataFrame:
    """Add a ``treatment`` column from ``plots.csv`` (by ``plot_id``); plots without one get
    :data:`NO_TREATMENT`."""
    t = traits.copy()
    if not plots.empty and {"plot_id", "treatment"} <= set(plots.columns):
        m = plots.drop_duplicates("plot_id").set_index("plot_id")["treatment"].astype(str)
        t["treatment"] = t["plot_id"].map(m)
    else:
        t["treatment"] = None
    t["treatment"] = t["treatment"].where(
        t["treatment"].notna() & (t["treatment"] != ""), NO_TREATMENT
    )
    return t


def local_dates(times: pd.Series, timezone: str) -> pd.Series:
    """Calendar date at the site (naive midnight timestamps) of UTC-aware or naive-UTC times."""
    ts = pd.to_datetime(times, utc=True)
    return ts.dt.tz_convert(timezone).dt.tz_localize(None).dt.normalize()


def treatment_series(traits: pd.DataFrame, plots: pd.DataFrame, timezone: str) -> pd.DataFrame:
    """Per trait, organ, treatment and site-local date: median and quartiles over captures.

    Parameters
    ----------
    traits
        The store's long trait table.
    plots
        ``plots.csv`` (``plot_id``, ``treatment``, ...); may be empty.
    timezone
        IANA time zone of the site; dates are local calendar days.

    Returns
    -------
    pandas.DataFrame
        Columns ``trait, organ, unit, treatment, date, median, q25, q75, n`` (``n`` finite
        values), one row per group with at least one finite value.
    """
    cols = ["trait", "organ", "unit", "treatment", "date", "median", "q25", "q75", "n"]
    if traits.empty:
        return pd.DataFrame(columns=cols)
    t = with_treatment(traits, plots)
    t["value"] = pd.to_numeric(t["value"], errors="coerce")
    t = t[t["value"].notna()]
    if t.empty:
        return pd.DataFrame(columns=cols)
    t["date"] = local_dates(t["time"], timezone)
    t["unit"] = t["unit"].fillna("")
    g = t.groupby(["trait", "organ", "unit", "treatment", "date"])["value"]
    out = pd.concat(
        {
            "median": g.median(),
            "q25": g.quantile(0.25),
            "q75": g.quantile(0.75),
            "n": g.size(),
        },
        axis=1,
    ).reset_index()
    return out[cols].sort_values(["trait", "organ", "treatment", "date"]).reset_index(drop=True)


def gallery_selection(captures: pd.DataFrame, limit: int = 12) -> list[str]:
    """Captures shown in the gallery: failed and partial ones first (up to half the
    places, by time), then captures spread evenly over time among the others (by time).

    Panel captures are left out unless there is nothing else.

    Returns
    -------
    list of str
        At most ``limit`` capture ids.
    """
    if captures.empty or limit <= 0:
        return []
    c = captures
    if "kind" in c.columns and (c["kind"] != "panel").any():
        c = c[c["kind"] != "panel"]
    c = c.sort_values(["time", "capture_id"])
    bad = c[c["status"].isin(["failed", "partial"])]["capture_id"].tolist()[: max(1, limit // 2)]
    rest = [x for x in c["capture_id"] if x not in set(bad)]
    room = limit - len(bad)
    if len(rest) > room:
        step = len(rest) / room
        rest = [rest[int(i * step)] for i in range(room)]
    return bad + rest
