"""Season curves of plot traits: smoothing splines, period integrals, maxima.

docs/methods/dynamics-lai.md#season-curves

The thesis (S. Dandrifosse, *Dynamics of wheat organs by close-range multimodal machine
vision*, Ch. VIII §4 "Yield estimation", Fig. 54) smooths the measured dynamics of each trait
of each micro-plot with a cubic spline (scipy ``UnivariateSpline``, k = 3) against thermal
time, then integrates the curve over two periods: ear fertility, 412–725 °C·d, and grain
filling, 725–1139 °C·d (phenology observed in the field in 2020); its yield model also uses
the maximum of a trait over the season (the 95th percentile of plant height on its best
date).  The thesis does not state the smoothing factor, so this module makes the choice
explicit and reproducible:

* ``smoothing="gcv"`` (default): the penalised cubic smoothing spline minimising
  ``Σ (y_i − f(t_i))² + λ ∫ f''(t)² dt`` with λ chosen by generalised cross-validation
  (Craven & Wahba 1979) in the Demmler–Reinsch basis (:func:`gcv_lambda`). The minimiser is
  the natural cubic spline through its fitted values ``ĝ = (I + λK)⁻¹ y`` (Green & Silverman
  1994, Theorem 2.4; :func:`smoothing_spline`), the spline scipy's
  ``make_smoothing_spline(lam=λ)`` returns (tested). Not ``make_smoothing_spline(lam=None)``:
  scipy searches λ in (0, n), a range in the unit of t³, so on thermal times (°C·d, λ of order
  10⁵–10⁷) its "GCV" spline interpolates the noise;
* ``smoothing=<float>``: the same spline with that fixed λ, in (°C·d)³ (λ does not depend on
  the unit of the trait: both terms scale with its square);
* ``smoothing="noise"``: the thesis' ``UnivariateSpline`` (k = 3) with ``s = n σ̂²``, σ̂ the
  noise standard deviation estimated robustly from local-linear pseudo-residuals (Gasser,
  Sroka & Jennen-Steinmetz 1986) with the median absolute value (× 1.4826).

Records at the same thermal time are averaged first (each date counts once); NaN values are
dropped before fitting and counted.  Curves are evaluated, integrated and searched for their
maximum only within the observed range [first date, last date]: a period that starts before
the first date or ends after the last one gets NaN and a reason, never an extrapolation.

Units: thermal time in °C·d (or whatever the time column holds, e.g. the photo-vernalo-thermic
units of the thesis); a period integral is in trait unit × °C·d.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline, UnivariateSpline
from scipy.optimize import minimize_scalar

#: Periods of the thesis (Ch. VIII §4), °C·d: name -> (start, end).
DEFAULT_PERIODS: dict[str, tuple[float, float]] = {
    "ear_fertility": (412.0, 725.0),
    "grain_filling": (725.0, 1139.0),
}
#: Fewest distinct dates for a cubic smoothing spline: with n dates the penalty has n − 2
#: non-zero eigenvalues, and GCV on fewer than 5 dates hardly constrains λ.
DEFAULT_MIN_DATES = 5
#: Spacing of the evaluated curve grid, °C·d.
DEFAULT_GRID_STEP = 10.0
#: Columns that identify one curve.
GROUP_COLUMNS: tuple[str, ...] = ("plot_id", "organ", "trait")
#: Scale factor from the median absolute deviation to σ for normal noise.
MAD_TO_SIGMA = 1.4826
#: Thermal times are rounded to this many decimals (°C·d) to find records of the same date.
TIME_DECIMALS = 6
#: Tolerance of the range checks (°C·d), the rounding of the times.
TIME_EPS = 10.0**-TIME_DECIMALS
#: Points of the dense grid searched for the maximum before the bounded refinement.
MAX_SEARCH_POINTS = 2001

Smoothing = Literal["gcv", "noise"] | float


class CurveError(ValueError):
    """No curve can be fitted to a series (too few dates, degenerate input).

    The message is the sentence that goes into the ``reason`` column.
    """


def robust_noise_sigma(times: np.ndarray, values: np.ndarray) -> float:
    """Robust noise standard deviation of a series from local-linear pseudo-residuals.

    For each interior point the residual of the straight line through its two neighbours,
    ``e_i = (a_i y_{i-1} + b_i y_{i+1} − y_i) / sqrt(a_i² + b_i² + 1)`` with
    ``a_i = (t_{i+1} − t_i)/(t_{i+1} − t_{i-1})`` and ``b_i = 1 − a_i``, has variance σ² where
    the curve is locally linear (Gasser, Sroka & Jennen-Steinmetz 1986).  σ̂ = 1.4826 ×
    median |e_i|, which ignores a few outliers.  Curvature between sparse dates inflates it.

    Parameters
    ----------
    times : np.ndarray
        Strictly increasing thermal times (°C·d), at least 3.
    values : np.ndarray
        Values at those times (trait unit).

    Returns
    -------
    float
        σ̂ in the trait unit (0 for a series that is exactly piecewise linear).
    """
    t = np.asarray(times, dtype=float)
    y = np.asarray(values, dtype=float)
    if t.size < 3:
        raise CurveError(f"{t.size} dates: the noise estimate needs at least 3")
    span = t[2:] - t[:-2]
    a = (t[2:] - t[1:-1]) / span
    b = 1.0 - a
    e = (a * y[:-2] + b * y[2:] - y[1:-1]) / np.sqrt(a**2 + b**2 + 1.0)
    return float(MAD_TO_SIGMA * np.median(np.abs(e)))


#: GCV search: log10 of the dimensionless λ·d̃ (d̃ the median non-zero eigenvalue of the
#: penalty), coarse step, and the fine step of the refinement around the coarse minimum.
GCV_LOG_RANGE = (-6.0, 6.0)
GCV_COARSE_STEP, GCV_FINE_STEP = 0.05, 0.001


def penalty_matrix(t: np.ndarray) -> np.ndarray:
    """Roughness penalty ``K = Q R⁻¹ Qᵀ`` of the natural cubic spline through knots ``t``.

    For the natural cubic spline ``g`` interpolating values ``g_i`` at ``t_i``,
    ``∫ g''(t)² dt = gᵀ K g`` (Green & Silverman 1994, *Nonparametric regression and
    generalized linear models*, §2.1.2): with ``h_i = t_{i+1} − t_i``, ``Q`` is ``n × (n−2)``
    with ``Q[j−1, j] = 1/h_{j−1}``, ``Q[j, j] = −1/h_{j−1} − 1/h_j``, ``Q[j+1, j] = 1/h_j``
    and ``R`` the symmetric tridiagonal ``(n−2) × (n−2)`` matrix with ``R[j, j] = (h_{j−1} +
    h_j)/3`` and ``R[j, j+1] = h_j/6`` (columns indexed by the interior knots j = 1..n−2).

    Parameters
    ----------
    t
        Strictly increasing knots (°C·d), at least 3.

    Returns
    -------
    numpy.ndarray
        ``n × n`` symmetric positive semi-definite matrix (1/°C·d³), null space the lines.
    """
    t = np.asarray(t, dtype=float)
    n, h = t.size, np.diff(t)
    j = np.arange(n - 2)
    q = np.zeros((n, n - 2))
    q[j, j] = 1.0 / h[:-1]
    q[j + 1, j] = -1.0 / h[:-1] - 1.0 / h[1:]
    q[j + 2, j] = 1.0 / h[1:]
    r = np.diag((h[:-1] + h[1:]) / 3.0)
    r[j[:-1], j[:-1] + 1] = r[j[:-1] + 1, j[:-1]] = h[1:-1] / 6.0
    return q @ np.linalg.solve(r, q.T)


def gcv_lambda(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """λ of the cubic smoothing spline by generalised cross-validation.

    With ``K = U diag(d) Uᵀ`` (:func:`penalty_matrix`) the fitted values are
    ``ĝ = (I + λK)⁻¹ y`` and, with ``z = Uᵀ y`` (Demmler–Reinsch basis),

        GCV(λ) = n ‖y − ĝ‖² / (n − tr S)²,   ‖y − ĝ‖² = Σ (λ d_k z_k / (1 + λ d_k))²,
        tr S = Σ 1 / (1 + λ d_k)

    (Craven & Wahba 1979). It is minimised over ``log10(λ d̃)`` in ``GCV_LOG_RANGE`` (d̃ the
    median non-zero eigenvalue, which makes the search independent of the unit of t): a grid
    of step 0.05, refined with step 0.001 around its minimum. A minimum at the upper end is
    the least-squares line, at the lower end interpolation.

    Parameters
    ----------
    t
        Strictly increasing times (°C·d), at least 3.
    y
        Values at ``t`` (trait unit).

    Returns
    -------
    lam : float
        λ ((°C·d)³), as in :func:`smoothing_spline` (and scipy ``make_smoothing_spline``).
    score : float
        GCV(λ) (trait unit²).
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    d, u = np.linalg.eigh(penalty_matrix(t))
    d = np.clip(d, 0.0, None)
    z2 = (u.T @ y) ** 2
    n = t.size
    scale = float(np.median(d[d > d.max() * 1e-12]))

    def scores(logs: np.ndarray) -> np.ndarray:
        ld = (10.0**logs / scale)[:, None] * d[None, :]
        shrink = ld / (1.0 + ld)
        rss = (shrink**2 * z2[None, :]).sum(axis=1)
        return n * rss / (n - (1.0 - shrink).sum(axis=1)) ** 2

    lo, hi = GCV_LOG_RANGE
    coarse = np.arange(lo, hi + GCV_COARSE_STEP / 2, GCV_COARSE_STEP)
    i = int(np.argmin(scores(coarse)))
    fine = np.arange(
        max(lo, coarse[i] - GCV_COARSE_STEP), min(hi, coarse[i] + GCV_COARSE_STEP), GCV_FINE_STEP
    )
    g = scores(fine)
    k = int(np.argmin(g))
    return float(10.0 ** fine[k] / scale), float(g[k])


def smoothing_spline(t: np.ndarray, y: np.ndarray, lam: float) -> CubicSpline:
    """The cubic smoothing spline of ``(t, y)`` with penalty ``λ``: the natural cubic spline
    through ``ĝ = (I + λK)⁻¹ y`` (:func:`penalty_matrix`; Green & Silverman 1994, §2.3).

    Parameters
    ----------
    t
        Strictly increasing times (°C·d), at least 3.
    y
        Values (trait unit).
    lam
        λ ≥ 0 ((°C·d)³); 0 interpolates.

    Returns
    -------
    scipy.interpolate.CubicSpline
        Natural boundary conditions (zero second derivative at both ends).
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    fitted = np.linalg.solve(np.eye(t.size) + lam * penalty_matrix(t), y) if lam > 0 else y
    return CubicSpline(t, fitted, bc_type="natural")


def _describe(smoothing: Smoothing) -> str:
    if smoothing == "gcv":
        return "smoothing_spline(lam=GCV)"
    if smoothing == "noise":
        return "UnivariateSpline(k=3, s=n*sigma_mad^2)"
    return f"smoothing_spline(lam={float(smoothing):.6g})"


def _check_smoothing(smoothing: Smoothing) -> None:
    if isinstance(smoothing, str):
        if smoothing not in ("gcv", "noise"):
            raise ValueError(
                f"smoothing must be 'gcv', 'noise' or a number >= 0, not {smoothing!r}"
            )
        return
    lam = float(smoothing)
    if not math.isfinite(lam) or lam < 0:
        raise ValueError(f"smoothing λ must be a finite number >= 0 (°C·d)³, not {smoothing!r}")


def _min_dates_needed(smoothing: Smoothing) -> int:
    # the smoothing spline: 5 dates (DEFAULT_MIN_DATES); UnivariateSpline(k=3): k + 1 = 4.
    return 4 if smoothing == "noise" else 5


@dataclass(frozen=True)
class SeasonCurve:
    """A smoothing spline fitted to one series, usable only within its observed range.

    Attributes
    ----------
    times : np.ndarray
        Distinct observed thermal times (°C·d), increasing.
    values : np.ndarray
        Mean observed value at each time (trait unit).
    method : str
        The spline and its smoothing choice, e.g. ``smoothing_spline(lam=GCV=2.1e+06)`` (the
        λ GCV chose, (°C·d)³).
    note : str
        Warnings of the fitting routine, if any ('' otherwise).
    """

    times: np.ndarray
    values: np.ndarray
    method: str
    spline: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    note: str = ""

    @property
    def first_time(self) -> float:
        """First observed thermal time (°C·d)."""
        return float(self.times[0])

    @property
    def last_time(self) -> float:
        """Last observed thermal time (°C·d)."""
        return float(self.times[-1])

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Curve value at thermal times ``t`` (°C·d); NaN outside [first, last] date."""
        tt = np.asarray(t, dtype=float)
        out = np.asarray(self.spline(tt), dtype=float)
        eps = TIME_EPS
        inside = (tt >= self.first_time - eps) & (tt <= self.last_time + eps)
        return np.where(inside, out, np.nan)

    def integral(self, start: float, end: float) -> float:
        """∫ f(t) dt from ``start`` to ``end`` (trait unit × °C·d), both within the range.

        Raises
        ------
        CurveError
            When [start, end] is not within [first date, last date].
        """
        reason = coverage_reason(self, start, end)
        if reason:
            raise CurveError(reason)
        spl = self.spline
        if isinstance(spl, UnivariateSpline):
            return float(spl.integral(start, end))
        return float(spl.integrate(start, end))

    def maximum(self) -> tuple[float, float]:
        """Maximum of the curve over the observed range: (value in trait unit, time °C·d).

        The ends of the range count (a rising curve peaks at the last date). For the smoothing
        spline (piecewise cubic) the candidates are exact: the ends and the roots of f'. For
        the ``"noise"`` spline a dense grid of 2001 points finds the best cell and a bounded
        scalar search refines it within its neighbours.
        """
        spl = self.spline
        if isinstance(spl, CubicSpline):  # exact: the ends and the roots of f'
            roots = spl.derivative().roots(extrapolate=False)
            cand = np.concatenate([[self.first_time, self.last_time], np.real(roots)])
            cand = cand[(cand >= self.first_time) & (cand <= self.last_time)]
            vals = np.asarray(spl(cand), dtype=float)
            i = int(np.argmax(vals))
            return float(vals[i]), float(cand[i])
        grid = np.linspace(self.first_time, self.last_time, MAX_SEARCH_POINTS)
        vals = np.asarray(self.spline(grid), dtype=float)
        i = int(np.argmax(vals))
        best_t, best_v = float(grid[i]), float(vals[i])
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        if hi > lo:
            res = minimize_scalar(
                lambda x: -float(self.spline(np.asarray([x]))[0]),
                bounds=(float(lo), float(hi)),
                method="bounded",
                options={"xatol": 1e-6},
            )
            if res.success and -res.fun > best_v:
                best_t, best_v = float(res.x), float(-res.fun)
        return best_v, best_t


def fit_season_curve(
    times: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    *,
    smoothing: Smoothing = "gcv",
    min_dates: int = DEFAULT_MIN_DATES,
) -> SeasonCurve:
    """Fit a cubic smoothing spline to one trait series against thermal time.

    Parameters
    ----------
    times : array-like
        Thermal times of the records (°C·d).  Non-finite times or values are dropped;
        records at the same time (to 1e-6 °C·d) are averaged.
    values : array-like
        Trait values (trait unit).
    smoothing : {"gcv", "noise"} or float
        ``"gcv"``: λ by generalised cross-validation (Craven & Wahba 1979); a float: that λ
        ((°C·d)³, 0 interpolates); ``"noise"``: ``UnivariateSpline(k=3, s=n σ̂²)`` with the
        robust σ̂ of :func:`robust_noise_sigma`.
    min_dates : int
        Fewest distinct dates to fit (default 5; at least 5 for the smoothing_spline
        choices, 4 for ``"noise"``).

    Returns
    -------
    SeasonCurve

    Raises
    ------
    CurveError
        Too few dates, or the fitting routine failed; the message is the reason.
    ValueError
        Invalid ``smoothing`` or ``min_dates``.
    """
    _check_smoothing(smoothing)
    need = _min_dates_needed(smoothing)
    if min_dates < need:
        raise ValueError(
            f"min_dates={min_dates}: {_describe(smoothing)} needs at least {need} dates"
        )
    t = np.asarray(times, dtype=float).ravel()
    y = np.asarray(values, dtype=float).ravel()
    if t.shape != y.shape:
        raise ValueError(f"times and values differ in length ({t.size} vs {y.size})")
    ok = np.isfinite(t) & np.isfinite(y)
    n_dropped = int(t.size - ok.sum())
    t, y = np.round(t[ok], TIME_DECIMALS), y[ok]
    order = np.lexsort((y, t))  # sums of duplicates independent of the row order
    t, y = t[order], y[order]
    ut, inverse = np.unique(t, return_inverse=True)
    uy = np.bincount(inverse, weights=y, minlength=ut.size) / np.bincount(
        inverse, minlength=ut.size
    )
    if ut.size < min_dates:
        dropped = f" ({n_dropped} NaN dropped)" if n_dropped else ""
        raise CurveError(
            f"{ut.size} dates with a value{dropped}; a cubic smoothing spline needs at least "
            f"{min_dates}"
        )
    method = _describe(smoothing)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if smoothing == "noise":
                sigma = robust_noise_sigma(ut, uy)
                s = ut.size * sigma**2
                spline = UnivariateSpline(ut, uy, k=3, s=s, ext="const")
                method = f"UnivariateSpline(k=3, s=n*sigma_mad^2={s:.6g})"
            elif smoothing == "gcv":
                lam, _ = gcv_lambda(ut, uy)
                spline = smoothing_spline(ut, uy, lam)
                method = f"smoothing_spline(lam=GCV={lam:.4g})"
            else:
                spline = smoothing_spline(ut, uy, float(smoothing))
        except (ValueError, np.linalg.LinAlgError, RuntimeError) as exc:
            raise CurveError(f"spline fit failed: {exc}") from exc
    note = "; ".join(sorted({str(w.message).strip().splitlines()[0] for w in caught}))
    probe = np.asarray(spline(ut), dtype=float)
    if not np.all(np.isfinite(probe)):
        raise CurveError("spline fit failed: non-finite curve")
    return SeasonCurve(times=ut, values=uy, method=method, spline=spline, note=note)


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def coverage_reason(curve: SeasonCurve, start: float, end: float) -> str:
    """Why [start, end] (°C·d) cannot be integrated on ``curve``, or '' when it can."""
    if start < curve.first_time - TIME_EPS:
        first = _fmt(curve.first_time)
        return f"period {_fmt(start)}-{_fmt(end)} starts before first date {first} °C·d"
    if end > curve.last_time + TIME_EPS:
        return f"period {_fmt(start)}-{_fmt(end)} beyond last date {_fmt(curve.last_time)} °C·d"
    return ""


def period_integrals(
    curve: SeasonCurve, periods: Mapping[str, tuple[float, float]] = DEFAULT_PERIODS
) -> tuple[dict[str, float], list[str]]:
    """Integrals of the curve over named periods (trait unit × °C·d).

    Parameters
    ----------
    curve : SeasonCurve
        A fitted curve.
    periods : mapping
        name -> (start, end) in °C·d, start < end.

    Returns
    -------
    (dict, list of str)
        name -> integral (NaN when the period is not within the observed range), and the
        reasons of the NaNs, each ``"<name>: period <start>-<end> beyond last date <t> °C·d"``
        or ``"... starts before first date ..."``.
    """
    values: dict[str, float] = {}
    reasons: list[str] = []
    for name, (start, end) in _check_periods(periods).items():
        reason = coverage_reason(curve, start, end)
        if reason:
            values[name] = math.nan
            reasons.append(f"{name}: {reason}")
        else:
            values[name] = curve.integral(start, end)
    return values, reasons


def _check_periods(periods: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for name, bounds in periods.items():
        start, end = (float(v) for v in bounds)
        if not (math.isfinite(start) and math.isfinite(end)) or start >= end:
            raise ValueError(f"period {name!r}: start must be < end, got {bounds!r}")
        out[str(name)] = (start, end)
    return out


def curve_grid(curve: SeasonCurve, step: float = DEFAULT_GRID_STEP) -> np.ndarray:
    """Grid of thermal times, multiples of ``step`` (°C·d) within [first, last] date."""
    if not step > 0:
        raise ValueError(f"grid step must be > 0 °C·d, not {step!r}")
    k0 = math.ceil(curve.first_time / step - 1e-9)
    k1 = math.floor(curve.last_time / step + 1e-9)
    grid = np.arange(k0, k1 + 1, dtype=float) * step
    return np.clip(grid, curve.first_time, curve.last_time)


class SeasonDynamics(NamedTuple):
    """Result of :func:`season_dynamics`.

    Attributes
    ----------
    curves : pd.DataFrame
        One row per grid time: the group columns, the time column (°C·d), ``value``.
    summary : pd.DataFrame
        One row per group: the group columns, ``unit`` (when the input has one), ``n_obs``,
        ``n_nan``, ``n_dates``, ``first_time``, ``last_time``, ``smoothing``,
        ``integral_<period>`` (unit × °C·d), ``max_value``, ``max_time`` (°C·d), ``reason``.
    """

    curves: pd.DataFrame
    summary: pd.DataFrame


def season_dynamics(
    traits: pd.DataFrame,
    *,
    time_col: str = "thermal_time",
    periods: Mapping[str, tuple[float, float]] = DEFAULT_PERIODS,
    smoothing: Smoothing = "gcv",
    min_dates: int = DEFAULT_MIN_DATES,
    grid_step: float = DEFAULT_GRID_STEP,
    by: Sequence[str] = GROUP_COLUMNS,
) -> SeasonDynamics:
    """Season curve, period integrals and maximum of every plot × organ × trait.

    Parameters
    ----------
    traits : pd.DataFrame
        Long table (like the trait table, or ``plots.parquet``) with the ``by`` columns,
        ``value`` and ``time_col``; an optional ``unit`` column is carried to the summary.
    time_col : str
        Thermal-time column (°C·d).
    periods : mapping
        name -> (start, end), °C·d; default the thesis' ear fertility (412–725) and grain
        filling (725–1139).
    smoothing : {"gcv", "noise"} or float
        See :func:`fit_season_curve`.
    min_dates : int
        Fewest distinct dates with a value for a curve (default 5).
    grid_step : float
        Spacing of the evaluated curves, °C·d (default 10).
    by : sequence of str
        Columns identifying a series (default plot_id, organ, trait).

    Returns
    -------
    SeasonDynamics
        ``curves`` and ``summary`` tables, sorted by the ``by`` columns.

    Raises
    ------
    ValueError
        Missing columns, invalid periods, smoothing or min_dates.
    """
    by = list(by)
    needed = [*by, "value", time_col]
    missing = [c for c in needed if c not in traits.columns]
    if missing:
        raise ValueError(f"trait table lacks column(s) {missing}; needs {needed}")
    checked = _check_periods(periods)
    _check_smoothing(smoothing)
    if min_dates < _min_dates_needed(smoothing):
        raise ValueError(
            f"min_dates={min_dates}: {_describe(smoothing)} needs at least "
            f"{_min_dates_needed(smoothing)} dates"
        )
    if not grid_step > 0:
        raise ValueError(f"grid_step must be > 0 °C·d, not {grid_step!r}")
    has_unit = "unit" in traits.columns
    integral_cols = [f"integral_{name}" for name in checked]
    summary_cols = [
        *by,
        *(["unit"] if has_unit else []),
        "n_obs",
        "n_nan",
        "n_dates",
        "first_time",
        "last_time",
        "smoothing",
        *integral_cols,
        "max_value",
        "max_time",
        "reason",
    ]
    curve_keys: list[tuple] = []
    curve_times: list[np.ndarray] = []
    curve_values: list[np.ndarray] = []
    rows: list[dict] = []
    data = traits[needed + (["unit"] if has_unit else [])]
    for key, group in data.groupby(by, sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        ident = dict(zip(by, key, strict=True))
        t = pd.to_numeric(group[time_col], errors="coerce").to_numpy(dtype=float)
        y = pd.to_numeric(group["value"], errors="coerce").to_numpy(dtype=float)
        ok = np.isfinite(t) & np.isfinite(y)
        row: dict = dict(ident)
        if has_unit:
            units = sorted({str(u) for u in group["unit"].dropna()})
            row["unit"] = ";".join(units)
        row.update(
            n_obs=int(t.size),
            n_nan=int(t.size - ok.sum()),
            n_dates=int(np.unique(np.round(t[ok], TIME_DECIMALS)).size),
            first_time=float(t[ok].min()) if ok.any() else math.nan,
            last_time=float(t[ok].max()) if ok.any() else math.nan,
            smoothing=_describe(smoothing),
            max_value=math.nan,
            max_time=math.nan,
        )
        row.update(dict.fromkeys(integral_cols, math.nan))
        reasons: list[str] = []
        try:
            curve = fit_season_curve(t, y, smoothing=smoothing, min_dates=min_dates)
        except CurveError as exc:
            reasons.append(str(exc))
        else:
            row["smoothing"] = curve.method
            if curve.note:
                reasons.append(f"fit warning: {curve.note}")
            integrals, period_reasons = period_integrals(curve, checked)
            reasons.extend(period_reasons)
            for name, value in integrals.items():
                row[f"integral_{name}"] = value
            row["max_value"], row["max_time"] = curve.maximum()
            grid = curve_grid(curve, grid_step)
            curve_keys.append(key)
            curve_times.append(grid)
            curve_values.append(curve(grid))
        row["reason"] = "; ".join(reasons)
        rows.append(row)
    summary = pd.DataFrame(rows, columns=summary_cols)
    if curve_keys:
        sizes = [g.size for g in curve_times]
        idents = pd.DataFrame(curve_keys, columns=by)
        curves = idents.loc[np.repeat(np.arange(len(sizes)), sizes)].reset_index(drop=True)
        curves[time_col] = np.concatenate(curve_times)
        curves["value"] = np.concatenate(curve_values)
    else:
        curves = pd.DataFrame(columns=[*by, time_col, "value"])
    return SeasonDynamics(curves=curves, summary=summary.reset_index(drop=True))
