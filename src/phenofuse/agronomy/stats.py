"""Campaign statistics on trait tables: ANOVA, Tukey HSD letters, field scores.

The analyses follow S. Dandrifosse, *Dynamics of wheat organs by close-range multimodal
machine vision* (PhD thesis, Ch. V §4.3.3): a two-way ANOVA with repeated measures (date within
subjects = micro-plots, treatment between subjects) computed with pingouin (Vallat, 2018);
when the interaction is significant, a one-way ANOVA per date and Tukey's HSD post-hoc test
(Tukey, 1949; Tukey-Kramer for unequal group sizes), shown as a compact letter display
(Piepho, 2004; :mod:`phenofuse.agronomy.letters`). Significance level 0.05.

The field-score helpers hold the visual disease scale of the thesis (Ch. III §3.2, Table 7)
and compare image traits with human measurements (thesis Fig. 23: ear densities; Fig. 53:
image leaf damage vs disease scores). Method page: ``docs/methods/statistics.md``.

All functions are pure: they take DataFrames or arrays and return new ones.
"""

from __future__ import annotations

import contextlib
import math
import re
import warnings
from collections.abc import Hashable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy import stats as sps

from phenofuse.agronomy.letters import letters_from_pairs

__all__ = [
    "DISEASE_SCALE_FLOORS",
    "DISEASE_SCALE_INTENSITIES",
    "DISEASE_SCALE_REPARTITIONS",
    "Agreement",
    "Association",
    "InsufficientDataError",
    "MissingColumnError",
    "NonNumericError",
    "agreement",
    "association",
    "compare_columns",
    "damage_vs_scores",
    "disease_scale",
    "disease_score",
    "ear_density_agreement",
    "letters_by",
    "mixed_anova_table",
    "per_date_anova",
    "plot_disease_score",
    "stripe_rust_score",
    "tukey_hsd",
    "tukey_letters",
    "two_way_anova_table",
]


# --------------------------------------------------------------------------- errors


class MissingColumnError(ValueError):
    """A column the analysis needs is not in the table.

    Attributes
    ----------
    column : str
        The missing column.
    role : str
        What it was asked for (``"value"``, ``"group"``, ``"by"``, ...), or ``""``.
    available : list of str
        The columns the table has.
    """

    def __init__(self, column: str, available: Iterable[Hashable], role: str = "") -> None:
        self.column = column
        self.role = role
        self.available = [str(c) for c in available]
        what = f" ({role})" if role else ""
        super().__init__(
            f"no column {column!r}{what}; available columns: {', '.join(self.available)}"
        )


class NonNumericError(ValueError):
    """The value column holds entries that are not numbers.

    Attributes
    ----------
    column : str
        The value column.
    rows : list
        Index labels of the offending rows, in table order.
    values : list
        The offending entries.
    """

    def __init__(self, column: str, rows: Sequence[Hashable], values: Sequence[object]) -> None:
        self.column = column
        self.rows = list(rows)
        self.values = list(values)
        pairs = zip(self.rows[:5], self.values[:5], strict=True)
        shown = ", ".join(f"row {r}: {v!r}" for r, v in pairs)
        more = f" and {len(self.rows) - 5} more" if len(self.rows) > 5 else ""
        super().__init__(f"column {column!r} has non-numeric value(s): {shown}{more}")


class InsufficientDataError(ValueError):
    """A group has too few observations for the test (Tukey HSD needs 2 per group)."""


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence pingouin's divisions by zero (zero variance) and its pandas deprecations."""
    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.filterwarnings("ignore", module=r"pingouin(\..*)?$")
        yield


def _require(df: pd.DataFrame, **roles: str | None) -> None:
    for role, col in roles.items():
        if col is not None and col not in df.columns:
            raise MissingColumnError(col, df.columns, role)


def _numeric(df: pd.DataFrame, value: str) -> pd.Series:
    """The value column as floats; empty cells become NaN, anything else non-numeric raises."""
    s = df[value]
    if pd.api.types.is_bool_dtype(s):
        raise NonNumericError(value, list(s.index[:1]), list(s.iloc[:1]))
    if pd.api.types.is_numeric_dtype(s):
        return s.astype(float)
    conv = pd.to_numeric(s, errors="coerce")
    blank = s.isna() | s.astype(str).str.strip().eq("")
    bad = conv.isna() & ~blank
    if bad.any():
        raise NonNumericError(value, list(s.index[bad]), list(s[bad]))
    return conv.astype(float)


def _prepare(df: pd.DataFrame, value: str, *keys: str) -> pd.DataFrame:
    """``keys + [value]`` columns, value as float, rows with a missing key or value dropped."""
    out = df[[*keys, value]].copy()
    out[value] = _numeric(df, value)
    return out.dropna(subset=[*keys, value])


# --------------------------------------------------------------------------- Tukey HSD


def tukey_hsd(df: pd.DataFrame, value: str, group: str) -> pd.DataFrame:
    """All-pairwise Tukey HSD (Tukey-Kramer for unequal sizes) with pingouin.

    Parameters
    ----------
    df : DataFrame
        One row per observation.
    value, group : str
        Column of the measured values and of the group labels.

    Returns
    -------
    DataFrame
        :func:`pingouin.pairwise_tukey`'s table: ``A, B, mean_A, mean_B, diff, se, T,
        p_tukey, hedges``. With zero residual variance, ``p_tukey`` is 0 for pairs whose
        means differ and NaN for pairs with equal means.
    """
    import pingouin as pg

    _require(df, value=value, group=group)
    data = _prepare(df, value, group)
    with _quiet():
        return pg.pairwise_tukey(data=data, dv=value, between=group)


def _group_stats(data: pd.DataFrame, value: str, group: str) -> pd.DataFrame:
    g = data.groupby(group, sort=False, observed=True)[value]
    return pd.DataFrame({"n": g.size(), "mean": g.mean()})


def _letters_one(
    data: pd.DataFrame, value: str, group: str, alpha: float, context: str = ""
) -> pd.DataFrame:
    st = _group_stats(data, value, group)
    where = f" ({context})" if context else ""
    if st.empty:
        raise InsufficientDataError(f"no observation with a value{where}")
    small = st[st["n"] < 2]
    if not small.empty:
        listed = ", ".join(f"{g!r} (n={n})" for g, n in small["n"].items())
        raise InsufficientDataError(
            f"group(s) with fewer than 2 observations{where}: {listed}; Tukey HSD needs at "
            "least 2 per group (drop or merge those groups)"
        )
    different: list[tuple[Hashable, Hashable]] = []
    if len(st) > 1:
        import pingouin as pg

        with _quiet():
            tk = pg.pairwise_tukey(data=data, dv=value, between=group)
        sig = tk["p_tukey"].to_numpy(dtype=float) < alpha  # NaN -> not different
        different = list(zip(tk["A"][sig], tk["B"][sig], strict=True))
    letters = letters_from_pairs(st["mean"].to_dict(), different)
    out = st.rename_axis(group).reset_index()
    out["letters"] = [letters[g] for g in out[group]]
    return out


def tukey_letters(df: pd.DataFrame, value: str, group: str, alpha: float = 0.05) -> pd.DataFrame:
    """One-way comparison of groups: Tukey HSD shown as a compact letter display.

    Parameters
    ----------
    df : DataFrame
        One row per observation (e.g. one row per micro-plot).
    value : str
        Column of the measured values (numbers; empty cells are dropped).
    group : str
        Column of the group labels (e.g. the fertilisation scenario).
    alpha : float
        Significance level; a pair with ``p_tukey < alpha`` is significantly different.

    Returns
    -------
    DataFrame
        Columns ``group, n, mean, letters``; one row per group in order of first appearance
        in ``df``. Groups that share a letter are not significantly different; the highest
        mean gets ``a`` (:func:`phenofuse.agronomy.letters.letters_from_pairs`). A single
        group gets ``a``.

    Raises
    ------
    MissingColumnError
        If ``value`` or ``group`` is not a column.
    NonNumericError
        If the value column holds text that is not a number.
    InsufficientDataError
        If a group has fewer than 2 observations.
    """
    _check_alpha(alpha)
    _require(df, value=value, group=group)
    return _letters_one(_prepare(df, value, group), value, group, alpha)


def letters_by(
    df: pd.DataFrame, value: str, group: str, by: str, alpha: float = 0.05
) -> pd.DataFrame:
    """:func:`tukey_letters` separately for each level of ``by`` (e.g. each date).

    This is the thesis' procedure when the two-way ANOVA shows an interaction (Tables 10-12:
    one row of letters per date or per fertilisation level).

    Returns
    -------
    DataFrame
        Columns ``by, group, n, mean, letters``; levels of ``by`` and groups in order of
        first appearance.

    Raises
    ------
    MissingColumnError, NonNumericError, InsufficientDataError
        As :func:`tukey_letters`; the message of the last one names the ``by`` level.
    """
    _check_alpha(alpha)
    _require(df, value=value, group=group, by=by)
    if by == group:
        raise ValueError(f"by and group are the same column {by!r}")
    data = _prepare(df, value, by, group)
    parts = []
    for level, sub in data.groupby(by, sort=False, observed=True):
        part = _letters_one(sub, value, group, alpha, context=f"{by}={level!r}")
        part.insert(0, by, level)
        parts.append(part)
    if not parts:
        raise InsufficientDataError("no observation with a value")
    return pd.concat(parts, ignore_index=True)


def _check_alpha(alpha: float) -> None:
    if not (0.0 < alpha < 1.0):
        raise ValueError(f"alpha must be between 0 and 1, got {alpha}")


# --------------------------------------------------------------------------- ANOVA


def per_date_anova(
    df: pd.DataFrame, value: str, group: str, by: str = "date", alpha: float = 0.05
) -> pd.DataFrame:
    """One-way ANOVA of ``value`` between groups, separately for each level of ``by``.

    Returns
    -------
    DataFrame
        Columns ``by, n, n_groups, ddof1, ddof2, F, p_unc, np2, significant`` (one row per
        level, in order of first appearance). A level with a single group, or without
        residual degrees of freedom, has NaN statistics and ``significant = False``.
    """
    import pingouin as pg

    _check_alpha(alpha)
    _require(df, value=value, group=group, by=by)
    data = _prepare(df, value, by, group)
    rows = []
    for level, sub in data.groupby(by, sort=False, observed=True):
        k = sub[group].nunique()
        row = {by: level, "n": len(sub), "n_groups": k, "ddof1": k - 1, "ddof2": len(sub) - k}
        row.update(F=math.nan, p_unc=math.nan, np2=math.nan)
        if k >= 2 and len(sub) > k:
            with _quiet():
                a = pg.anova(data=sub, dv=value, between=group, detailed=False)
            row.update(F=float(a["F"].iloc[0]), p_unc=float(a["p_unc"].iloc[0]))
            row["np2"] = float(a["np2"].iloc[0])
        row["significant"] = bool(row["p_unc"] < alpha)
        rows.append(row)
    return pd.DataFrame(rows)


def mixed_anova_table(
    df: pd.DataFrame,
    value: str,
    within: str = "date",
    between: str = "treatment",
    subject: str = "plot_id",
    correction: bool | str = "auto",
) -> pd.DataFrame:
    """Two-way mixed ANOVA: repeated measures on ``within``, ``between`` between subjects.

    Thesis Ch. V §4.3.3: the date is the within-subject factor, the fertilisation the
    between-subject factor, the micro-plots the subjects (pingouin ``mixed_anova``).

    Parameters
    ----------
    df : DataFrame
        One row per subject and ``within`` level (average the captures of a plot first).
    value, within, between, subject : str
        Columns of the measured value, of the repeated factor, of the between-subject factor
        and of the subject identifier.
    correction : bool or "auto"
        Greenhouse-Geisser correction of the within-subject effects, passed to pingouin.

    Returns
    -------
    DataFrame
        pingouin's table, rows ``between``, ``within`` and ``Interaction``; columns
        ``Source, SS, DF1, DF2, MS, F, p_unc, np2, eps`` (and the sphericity test when a
        correction is computed).

    Raises
    ------
    MissingColumnError
        If a column is missing.
    ValueError
        If a subject has several rows for one ``within`` level, belongs to several
        ``between`` levels, or a factor has fewer than 2 levels.

    Warns
    -----
    UserWarning
        When some subjects lack a ``within`` level: pingouin leaves those subjects out
        entirely (listwise deletion).
    """
    import pingouin as pg

    _require(df, value=value, within=within, between=between, subject=subject)
    if len({within, between, subject, value}) < 4:
        raise ValueError("value, within, between and subject must be four different columns")
    data = _prepare(df, value, subject, within, between)
    dup = data.groupby([subject, within], observed=True).size()
    dup = dup[dup > 1]
    if not dup.empty:
        (s, w), k = next(iter(dup.items())), int(dup.iloc[0])
        raise ValueError(
            f"subject {s!r} has {k} rows for {within}={w!r} ({len(dup)} such cells); a mixed "
            f"ANOVA needs one value per subject and {within}: average them first, e.g. "
            f"df.groupby([{subject!r}, {within!r}, {between!r}], as_index=False)[{value!r}]"
            ".mean()"
        )
    nb = data.groupby(subject, observed=True)[between].nunique()
    if (nb > 1).any():
        bad = list(nb.index[nb > 1][:5])
        raise ValueError(f"subject(s) {bad!r} belong to several {between} levels")
    for col in (within, between):
        if data[col].nunique() < 2:
            raise ValueError(f"{col!r} needs at least 2 levels, got {data[col].nunique()}")
    levels = data[within].nunique()
    counts = data.groupby(subject, observed=True)[within].nunique()
    incomplete = list(counts.index[counts < levels])
    if incomplete:
        warnings.warn(
            f"{len(incomplete)} {subject}(s) lack some {within} level and are left out of the "
            f"mixed ANOVA (listwise deletion): {incomplete[:10]!r}",
            UserWarning,
            stacklevel=2,
        )
    complete = data[data[subject].isin(counts.index[counts == levels])]
    n_subjects = complete[subject].nunique()
    n_groups = complete[between].nunique()
    if n_subjects - n_groups < 1:
        raise ValueError(
            f"{n_subjects} {subject}(s) seen at every {within} in {n_groups} {between} levels "
            f"leave no residual degrees of freedom: each {between} level needs replicate "
            f"{subject}s (blocks)"
        )
    with _quiet():
        return pg.mixed_anova(
            data=data,
            dv=value,
            within=within,
            between=between,
            subject=subject,
            correction=correction,
        )


def two_way_anova_table(
    df: pd.DataFrame, value: str, factors: tuple[str, str], ss_type: int = 2
) -> pd.DataFrame:
    """Two-way between-subjects ANOVA with interaction (pingouin ``anova``).

    Thesis Ch. V §4.3.3 uses it with the fertilisation scenario and the measurement method
    (automatic, reference, three operators) as factors (Fig. 23, Table 12).

    Returns
    -------
    DataFrame
        pingouin's table: ``Source, SS, DF, MS, F, p_unc, np2`` with rows for both factors,
        their interaction and the residual.
    """
    import pingouin as pg

    a, b = factors
    _require(df, value=value, factor=a)
    _require(df, factor=b)
    if a == b:
        raise ValueError("the two factors must be different columns")
    data = _prepare(df, value, a, b)
    with _quiet():
        return pg.anova(data=data, dv=value, between=[a, b], ss_type=ss_type, detailed=True)


# --------------------------------------------------------------------------- disease scale

#: Foliar floors of thesis Table 7, from the lowest: ``L4`` stands for "L4 and lower"; ``L1``
#: is the flag leaf.
DISEASE_SCALE_FLOORS: tuple[str, ...] = ("L4", "L3", "L2", "L1")
#: Average infection intensity on a leaf (Table 7): low, medium, high.
DISEASE_SCALE_INTENSITIES: tuple[str, ...] = ("Lo", "M", "Hi")
#: Repartition of the disease in the micro-plot (Table 7 rows): code -> thesis wording.
DISEASE_SCALE_REPARTITIONS: dict[str, str] = {
    "lt3": "< 3 plants",
    "lt10": "< 10 plants",
    "10to50": "10 < x < 50 plants",
    "1in10": "1 in 10 plants",
    "1in2": "1 in 2 plants",
    "all_plants": "All the plants",
    "all_leaves": "All the leaves",
}
# Table 7 scores: one row per repartition (order above), 12 columns = floors L4-, L3, L2, L1
# x intensities Lo, M, Hi. The extracted thesis text reads "82" for (< 10 plants, L1, Hi),
# a typesetting artefact: the row is 2 everywhere else and the scale never decreases down a
# column or along a row, so 2 is used.
_DISEASE_TABLE = np.array(
    [
        [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
        [2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2],
        [2, 2, 2, 2, 2, 2, 3, 3, 3, 4, 4, 4],
        [2, 2, 3, 3, 3, 4, 4, 5, 6, 6, 7, 8],
        [2, 2, 3, 3, 4, 4, 5, 6, 6, 7, 8, 8],
        [2, 2, 3, 3, 4, 5, 5, 6, 7, 7, 8, 9],
        [3, 3, 4, 4, 5, 5, 6, 7, 7, 8, 9, 9],
    ],
    dtype=int,
).reshape(7, 4, 3)

_INTENSITY_ALIASES = {"lo": "Lo", "low": "Lo", "m": "M", "med": "M", "medium": "M"}
_INTENSITY_ALIASES |= {"hi": "Hi", "high": "Hi"}


def _norm(s: str) -> str:
    return re.sub(r"\s+", " ", s.strip().lower())


def _floor_index(floor: str | int) -> int:
    if isinstance(floor, int | np.integer) and not isinstance(floor, bool):
        level = int(floor)
    else:
        m = re.fullmatch(r"l?\s*(\d+)\s*(\+|-|<|and <|and lower|and below)?", _norm(str(floor)))
        if m is None:
            raise ValueError(f"unknown foliar floor {floor!r}; use L1 (flag leaf) .. L4")
        level = int(m.group(1))
    if level < 1:
        raise ValueError(f"foliar floor must be >= 1 (L1 = flag leaf), got {floor!r}")
    return DISEASE_SCALE_FLOORS.index(f"L{min(level, 4)}")


def _repartition_index(repartition: str) -> int:
    key = _norm(repartition)
    for i, (code, label) in enumerate(DISEASE_SCALE_REPARTITIONS.items()):
        if key in (code.lower(), _norm(label)):
            return i
    raise ValueError(
        f"unknown repartition {repartition!r}; use one of "
        + ", ".join(f"{c!r} ({lab})" for c, lab in DISEASE_SCALE_REPARTITIONS.items())
    )


def disease_score(floor: str | int, intensity: str, repartition: str) -> int:
    """Visual disease score (1-9) of thesis Table 7.

    Parameters
    ----------
    floor : str or int
        Highest affected foliar floor: ``"L1"`` (flag leaf), ``"L2"``, ``"L3"``, ``"L4"``
        (and lower), or its number (4 and more -> "L4 and lower").
    intensity : str
        Average infection intensity on a leaf: ``"Lo"``/``"low"``, ``"M"``/``"medium"``,
        ``"Hi"``/``"high"`` (any case).
    repartition : str
        Repartition in the micro-plot: a code of :data:`DISEASE_SCALE_REPARTITIONS` or the
        thesis wording (``"1 in 10 plants"``).

    Returns
    -------
    int
        The score. Table 7 is an ordinal scale; it defines no percentage of diseased area.
    """
    ii = _INTENSITY_ALIASES.get(_norm(str(intensity)))
    if ii is None:
        raise ValueError(f"unknown intensity {intensity!r}; use Lo, M or Hi")
    return int(
        _DISEASE_TABLE[
            _repartition_index(repartition),
            _floor_index(floor),
            DISEASE_SCALE_INTENSITIES.index(ii),
        ]
    )


def disease_scale() -> pd.DataFrame:
    """Thesis Table 7 as a long table.

    Returns
    -------
    DataFrame
        Columns ``repartition`` (code), ``repartition_label`` (thesis wording), ``floor``
        (``L4`` = L4 and lower ... ``L1`` = flag leaf), ``intensity`` (``Lo``, ``M``,
        ``Hi``) and ``score``; 84 rows.
    """
    rows = [
        (code, label, floor, inten, int(_DISEASE_TABLE[r, f, i]))
        for r, (code, label) in enumerate(DISEASE_SCALE_REPARTITIONS.items())
        for f, floor in enumerate(DISEASE_SCALE_FLOORS)
        for i, inten in enumerate(DISEASE_SCALE_INTENSITIES)
    ]
    return pd.DataFrame(
        rows, columns=["repartition", "repartition_label", "floor", "intensity", "score"]
    )


def stripe_rust_score(score: int, outbreaks: int) -> int:
    """Stripe-rust score with the thesis' outbreak minimums (Ch. III §3.2).

    The Table 7 score is raised to at least 4 with one active outbreak zone, 5 with two and
    6 with three or more.
    """
    if outbreaks < 0:
        raise ValueError(f"outbreaks must be >= 0, got {outbreaks}")
    minimum = {0: 0, 1: 4, 2: 5}.get(outbreaks, 6)
    return max(int(score), minimum)


def plot_disease_score(
    df: pd.DataFrame, diseases: Sequence[str] = ("septoria", "stripe_rust", "brown_rust")
) -> pd.Series:
    """Human disease score of each micro-plot: the maximum over the diseases (Fig. 53).

    Missing scores are skipped; a row without any score gives NaN.
    """
    for d in diseases:
        _require(df, disease=d)
    return df[list(diseases)].apply(pd.to_numeric, errors="raise").max(axis=1, skipna=True)


# --------------------------------------------------------------------------- comparisons


@dataclass(frozen=True)
class Agreement:
    """Agreement of an estimate with a reference in the same unit.

    Attributes
    ----------
    n : int
        Number of pairs (pairs with a NaN are dropped).
    r, r2 : float
        Pearson correlation and its square (the R² of the fitted line).
    rmse : float
        Root mean square of ``estimate - reference``.
    rrmse : float
        ``rmse`` in % of the mean reference.
    bias : float
        Mean of ``estimate - reference``.
    slope, intercept : float
        Least-squares line ``estimate = slope * reference + intercept``.
    mean_reference, mean_estimate : float
        Means of both.
    """

    n: int
    r: float
    r2: float
    rmse: float
    rrmse: float
    bias: float
    slope: float
    intercept: float
    mean_reference: float
    mean_estimate: float

    def as_dict(self) -> dict[str, float]:
        """The fields as a dict."""
        return asdict(self)


@dataclass(frozen=True)
class Association:
    """Association of two variables in different units (e.g. image damage vs scores).

    Attributes
    ----------
    n : int
        Number of pairs.
    r, r2, p : float
        Pearson correlation, its square and its two-sided p-value.
    rho, rho_p : float
        Spearman rank correlation (suited to ordinal scores) and its p-value.
    slope, intercept : float
        Least-squares line ``y = slope * x + intercept``.
    rmse_fit : float
        Root mean square of the residuals of that line, in the unit of ``y``.
    """

    n: int
    r: float
    r2: float
    p: float
    rho: float
    rho_p: float
    slope: float
    intercept: float
    rmse_fit: float

    def as_dict(self) -> dict[str, float]:
        """The fields as a dict."""
        return asdict(self)


def _pairs(x: Iterable[float], y: Iterable[float]) -> tuple[np.ndarray, np.ndarray]:
    xa = np.asarray(x if hasattr(x, "__len__") else list(x), dtype=float).ravel()
    ya = np.asarray(y if hasattr(y, "__len__") else list(y), dtype=float).ravel()
    if xa.shape != ya.shape:
        raise ValueError(f"arrays are not aligned: {xa.size} vs {ya.size} values")
    ok = np.isfinite(xa) & np.isfinite(ya)
    if ok.sum() < 2:
        raise InsufficientDataError(f"need at least 2 complete pairs, got {int(ok.sum())}")
    return xa[ok], ya[ok]


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Slope, intercept and Pearson r (NaN when x or y is constant)."""
    if np.ptp(x) == 0:
        return math.nan, math.nan, math.nan
    slope, intercept = np.polyfit(x, y, 1)
    r = math.nan if np.ptp(y) == 0 else float(np.corrcoef(x, y)[0, 1])
    return float(slope), float(intercept), r


def agreement(reference: Iterable[float], estimate: Iterable[float]) -> Agreement:
    """Agreement of ``estimate`` with ``reference`` (aligned arrays, same unit).

    Used to compare image ear densities with manual counts (thesis Fig. 23). Pairs with a
    NaN in either array are dropped.
    """
    ref, est = _pairs(reference, estimate)
    err = est - ref
    slope, intercept, r = _line(ref, est)
    rmse = float(np.sqrt(np.mean(err**2)))
    mref = float(ref.mean())
    return Agreement(
        n=int(ref.size),
        r=r,
        r2=r * r,
        rmse=rmse,
        rrmse=100.0 * rmse / mref if mref != 0 else math.nan,
        bias=float(err.mean()),
        slope=slope,
        intercept=intercept,
        mean_reference=mref,
        mean_estimate=float(est.mean()),
    )


def association(x: Iterable[float], y: Iterable[float]) -> Association:
    """Pearson and Spearman association of ``y`` with ``x`` and a fitted line.

    Used for image leaf damage (%) against human disease scores (thesis Fig. 53), whose units
    differ, so no RMSE between them is meaningful; ``rmse_fit`` is the scatter about the line.
    """
    xa, ya = _pairs(x, y)
    slope, intercept, r = _line(xa, ya)
    n = int(xa.size)
    p = rho = rho_p = math.nan
    if not math.isnan(r) and n > 2:
        p = float(sps.pearsonr(xa, ya).pvalue)
        sp = sps.spearmanr(xa, ya)
        rho, rho_p = float(sp.statistic), float(sp.pvalue)
    resid = ya - (slope * xa + intercept) if not math.isnan(slope) else ya - ya.mean()
    return Association(
        n=n,
        r=r,
        r2=r * r,
        p=p,
        rho=rho,
        rho_p=rho_p,
        slope=slope,
        intercept=intercept,
        rmse_fit=float(np.sqrt(np.mean(resid**2))),
    )


def compare_columns(
    df: pd.DataFrame,
    reference: str,
    estimate: str,
    by: str | None = None,
    average_by: str | None = None,
    kind: str = "agreement",
) -> pd.DataFrame:
    """:func:`agreement` (or :func:`association`) of two columns of a merged table.

    Parameters
    ----------
    df : DataFrame
        One row per aligned pair (e.g. per micro-plot).
    reference, estimate : str
        Columns compared (for ``kind="association"``: x and y).
    by : str, optional
        Compute one row per level of this column (e.g. the date).
    average_by : str, optional
        Average both columns by this column first (within each ``by`` level): the thesis
        correlates the ear densities averaged by fertilisation scenario (Fig. 23).
    kind : {"agreement", "association"}
        Which statistics.

    Returns
    -------
    DataFrame
        One row (per ``by`` level) with the fields of :class:`Agreement` or
        :class:`Association`.
    """
    if kind not in ("agreement", "association"):
        raise ValueError(f"kind must be 'agreement' or 'association', got {kind!r}")
    _require(df, reference=reference, estimate=estimate, by=by, average_by=average_by)
    data = df[[c for c in dict.fromkeys((by, average_by, reference, estimate)) if c]].copy()
    data[reference] = _numeric(df, reference)
    data[estimate] = _numeric(df, estimate)
    fn = agreement if kind == "agreement" else association
    groups = [(None, data)] if by is None else data.groupby(by, sort=False, observed=True)
    rows = []
    for level, sub in groups:
        if average_by is not None:
            sub = sub.groupby(average_by, sort=False, observed=True)[[reference, estimate]]
            sub = sub.mean()
        row = {by: level} if by is not None else {}
        row.update(fn(sub[reference], sub[estimate]).as_dict())
        rows.append(row)
    return pd.DataFrame(rows)


def ear_density_agreement(
    df: pd.DataFrame,
    image: str = "ear_density",
    manual: str = "manual_density",
    by: str | None = None,
    average_by: str | None = None,
) -> pd.DataFrame:
    """Image ear density against manual counts (thesis Fig. 23), as :class:`Agreement`.

    ``manual`` is the reference, ``image`` the estimate; the bias is image minus manual.
    """
    return compare_columns(df, manual, image, by=by, average_by=average_by)


def damage_vs_scores(
    df: pd.DataFrame,
    damage: str = "damage_pct",
    score: str = "disease_score",
    by: str | None = "das",
) -> pd.DataFrame:
    """Image leaf damage (%) against human disease scores (thesis Fig. 53), per date.

    ``score`` is x, ``damage`` is y (:class:`Association`). The thesis found the relation
    different from one date to the next, hence one row per level of ``by``.
    """
    return compare_columns(df, score, damage, by=by, kind="association")
