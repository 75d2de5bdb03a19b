"""Season curves: smoothing splines, period integrals and maxima on a known green-area curve.

The truth is a rising-then-falling double logistic, ``f(t) = L((t − 550)/50) −
L((t − 850)/50)`` with ``L`` the logistic function (a green ratio from 0 to ~0.9 and back),
whose integral is analytic, ``F(t) = 50 [softplus((t − 550)/50) − softplus((t − 850)/50)]``,
and whose maximum is at t = 700 °C·d by symmetry.  It is sampled at 10 thermal times from 360
to 1200 °C·d (≈ 93 °C·d apart, jittered ± 15) with Gaussian noise σ = 0.02, fixed seed.

Tolerances.  A period integral of a smoothed curve has a noise part whose standard deviation
is about ``σ · Δt · sqrt(k)`` (each of the k dates in the period carries a weight ≈ the date
spacing Δt); we allow 3 of them.  With no noise the GCV spline is within 0.2 % of the truth,
so the allowance is noise, not bias.  Over 300 seeds the errors were, in those standard
deviations, 0.7–0.8 (median) and 2.4–2.5 (99th percentile), above 3 once per period; the
fixed seed used here gives 1.4 and 1.2.  The time of the maximum is allowed 30 °C·d, a third
of the date spacing (over 300 seeds: 99th percentile 24 °C·d, maximum 29.6 °C·d).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.special import expit

from phenofuse.agronomy.dynamics import (
    DEFAULT_PERIODS,
    CurveError,
    fit_season_curve,
    period_integrals,
    robust_noise_sigma,
    season_dynamics,
)

T_UP, T_DOWN, SCALE = 550.0, 850.0, 50.0
SIGMA = 0.02
T_PEAK = 700.0


def truth(t):
    return expit((np.asarray(t) - T_UP) / SCALE) - expit((np.asarray(t) - T_DOWN) / SCALE)


def antiderivative(t):
    return SCALE * (np.logaddexp(0.0, (t - T_UP) / SCALE) - np.logaddexp(0.0, (t - T_DOWN) / SCALE))


def sample(seed=0, n=10, start=360.0, end=1200.0, sigma=SIGMA):
    rng = np.random.default_rng(seed)
    t = np.linspace(start, end, n) + rng.uniform(-15, 15, n)
    return t, truth(t) + rng.normal(0.0, sigma, n)


def long_table(plots=("P1", "P2"), seed=0, **kw) -> pd.DataFrame:
    frames = []
    for i, plot in enumerate(plots):
        t, y = sample(seed + i, **kw)
        frames.append(
            pd.DataFrame(
                {
                    "plot_id": plot,
                    "organ": "image",
                    "trait": "green_ratio",
                    "unit": "fraction",
                    "thermal_time": t,
                    "value": y,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def noise_tolerance(t_obs, start, end):
    spacing = float(np.mean(np.diff(np.sort(t_obs))))
    k = (end - start) / spacing
    return 3.0 * SIGMA * spacing * math.sqrt(k)


def test_period_integrals_match_analytic():
    t, y = sample(seed=0)
    curve = fit_season_curve(t, y)
    values, reasons = period_integrals(curve, DEFAULT_PERIODS)
    assert reasons == []
    for name, (a, b) in DEFAULT_PERIODS.items():
        exact = antiderivative(b) - antiderivative(a)
        assert abs(values[name] - exact) <= noise_tolerance(t, a, b), name


def test_noiseless_curve_is_nearly_exact():
    t, y = sample(seed=0, sigma=0.0)
    curve = fit_season_curve(t, y)
    for a, b in DEFAULT_PERIODS.values():
        assert curve.integral(a, b) == pytest.approx(
            antiderivative(b) - antiderivative(a), rel=0.01
        )
    value, when = curve.maximum()
    assert when == pytest.approx(T_PEAK, abs=10)
    assert value == pytest.approx(float(truth(T_PEAK)), abs=0.02)


def test_maximum_near_true_peak():
    t, y = sample(seed=0)
    value, when = fit_season_curve(t, y).maximum()
    assert abs(when - T_PEAK) <= 30.0
    assert abs(value - float(truth(T_PEAK))) <= 3 * SIGMA
    assert t.min() <= when <= t.max()


@pytest.mark.parametrize("smoothing", ["gcv", "noise", 1e6, 0.0])
def test_smoothing_choices_fit(smoothing):
    t, y = sample(seed=4)
    curve = fit_season_curve(t, y, smoothing=smoothing)
    assert np.all(np.isfinite(curve(np.linspace(t.min(), t.max(), 50))))
    if smoothing == 0.0:  # λ = 0 interpolates the (sorted) observations
        order = np.argsort(t)
        np.testing.assert_allclose(curve(t[order]), y[order], atol=1e-6)


def test_robust_noise_sigma_on_linear_series():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1000, 400)
    y = 0.001 * t + rng.normal(0, 0.05, t.size)
    assert robust_noise_sigma(t, y) == pytest.approx(0.05, rel=0.15)


def test_curve_is_nan_outside_observed_range():
    t, y = sample(seed=0)
    curve = fit_season_curve(t, y)
    assert np.isnan(curve(t.min() - 1.0)) and np.isnan(curve(t.max() + 1.0))


def test_season_dynamics_tables():
    df = long_table()
    res = season_dynamics(df)
    s = res.summary
    assert list(s["plot_id"]) == ["P1", "P2"]
    assert {"integral_ear_fertility", "integral_grain_filling", "max_value", "max_time"} <= set(
        s.columns
    )
    assert (s["reason"] == "").all() and (s["n_dates"] == 10).all() and (s["n_nan"] == 0).all()
    assert (s["unit"] == "fraction").all()
    c = res.curves
    g = c[c["plot_id"] == "P1"]["thermal_time"].to_numpy()
    assert np.allclose(np.diff(g), 10.0) and np.all(g % 10 == 0)
    t1 = df.loc[df["plot_id"] == "P1", "thermal_time"]
    assert g.min() >= t1.min() and g.max() <= t1.max()
    assert np.all(np.isfinite(c["value"]))


def test_too_few_dates_gets_reason_and_nan_counted():
    df = long_table(plots=("P1",))
    short = df.iloc[:6].copy()
    short.loc[short.index[:2], "value"] = np.nan
    res = season_dynamics(short)
    row = res.summary.iloc[0]
    assert row["n_obs"] == 6 and row["n_nan"] == 2 and row["n_dates"] == 4
    assert "4 dates" in row["reason"] and "at least 5" in row["reason"]
    assert "2 NaN dropped" in row["reason"]
    assert math.isnan(row["max_value"]) and math.isnan(row["integral_grain_filling"])
    assert res.curves.empty
    with pytest.raises(CurveError):
        fit_season_curve([1, 2, 3], [1, 2, 3])


def test_period_beyond_data_is_nan_with_reason():
    df = long_table(plots=("P1",), n=8, start=360.0, end=1000.0)
    res = season_dynamics(df)
    row = res.summary.iloc[0]
    last = df["thermal_time"].max()
    assert math.isnan(row["integral_grain_filling"])
    assert f"period 725-1139 beyond last date {last:.6g} °C·d" in row["reason"]
    assert math.isfinite(row["integral_ear_fertility"])
    early = season_dynamics(df, periods={"early": (100.0, 400.0)}).summary.iloc[0]
    assert math.isnan(early["integral_early"]) and "before first date" in early["reason"]


def test_duplicated_times_are_averaged():
    t, y = sample(seed=2)
    shifted = y.copy()
    shifted[:3] -= 0.01
    t2 = np.concatenate([t, t[:3]])
    y2 = np.concatenate([shifted, y[:3] + 0.01])  # the first 3 dates average back to y
    a = fit_season_curve(t, y)
    b = fit_season_curve(t2, y2)
    assert b.times.size == t.size
    order = np.argsort(t)
    np.testing.assert_allclose(b.values, y[order], atol=1e-12)
    np.testing.assert_allclose(b.integral(412, 725), a.integral(412, 725), rtol=1e-9)


def test_deterministic_and_order_independent():
    df = long_table(plots=("P1", "P2", "P3"), seed=7)
    a = season_dynamics(df)
    b = season_dynamics(df)
    shuffled = df.sample(frac=1.0, random_state=3).reset_index(drop=True)
    c = season_dynamics(shuffled)
    pd.testing.assert_frame_equal(a.summary, b.summary)
    pd.testing.assert_frame_equal(a.summary, c.summary)
    pd.testing.assert_frame_equal(a.curves, c.curves)


def test_invalid_arguments():
    df = long_table(plots=("P1",))
    with pytest.raises(ValueError, match="lacks"):
        season_dynamics(df.drop(columns="thermal_time"))
    with pytest.raises(ValueError, match="start must be < end"):
        season_dynamics(df, periods={"bad": (700, 600)})
    with pytest.raises(ValueError, match="smoothing"):
        season_dynamics(df, smoothing="loess")
    with pytest.raises(ValueError, match="min_dates"):
        season_dynamics(df, min_dates=3)


def _brute_force_gcv(t, y, lam):
    """GCV of ``make_smoothing_spline(t, y, lam)`` from its hat matrix, built column by column
    from the fits of unit vectors (independent of :func:`penalty_matrix`)."""
    from scipy.interpolate import make_smoothing_spline

    n = t.size
    hat = np.column_stack([make_smoothing_spline(t, np.eye(n)[i], lam=lam)(t) for i in range(n)])
    resid = y - hat @ y
    return n * float(resid @ resid) / (n - np.trace(hat)) ** 2


def test_gcv_lambda_is_the_minimum_of_the_gcv_criterion():
    """Our λ scores no worse than the best of a dense independent scan (to 0.1 %), and its
    score is the criterion of scipy's fitted spline at that λ."""
    from phenofuse.agronomy.dynamics import gcv_lambda

    for seed in range(3):
        t, y = sample(seed=seed)
        t = np.sort(t)
        lam, score = gcv_lambda(t, y)
        assert score == pytest.approx(_brute_force_gcv(t, y, lam), rel=1e-6)
        scan = min(_brute_force_gcv(t, y, lam_) for lam_ in np.logspace(2, 10, 161))
        assert score <= scan * 1.001


def test_gcv_does_not_depend_on_the_time_unit():
    """scipy's own GCV searches λ in (0, n) whatever the unit of t: on °C·d it interpolates
    (λ of order 10⁵-10⁷ is needed). Ours gives the same curve for t in °C·d and in k°C·d."""
    t, y = sample(seed=1)
    a = fit_season_curve(t, y)
    b = fit_season_curve(t / 1000.0, y)
    np.testing.assert_allclose(a(a.times), b(b.times), atol=1e-9)


def test_gcv_smooths_the_noise_instead_of_interpolating_it():
    """A slow logistic rise (a height or a cover, 0.8 over 1500 °C·d) seen on 8 dates with
    noise σ = 0.05, 40 seeds: GCV smooths 22 of the 40 series (with 8 dates it often prefers
    interpolation, a known trait of GCV for small n); the squared error to the truth at the
    dates, summed, is 0.81 of the observations' (measured). scipy's lam=None interpolates on
    °C·d: 1.00. On the sharp double logistic above GCV stays near interpolation: the curve's
    curvature, not the noise, dominates there."""
    fit_sq, obs_sq = 0.0, 0.0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        t = np.linspace(300.0, 1800.0, 8) + rng.uniform(-30, 30, 8)
        true = 0.8 * expit((t - 900.0) / 150.0)
        y = true + rng.normal(0.0, 0.05, t.size)
        fit_sq += float(np.sum((fit_season_curve(t, y)(t) - true) ** 2))
        obs_sq += float(np.sum((y - true) ** 2))
    assert fit_sq / obs_sq < 0.9


def test_smoothing_spline_is_scipys_make_smoothing_spline():
    """The natural cubic spline through (I + λK)⁻¹ y is the penalised minimiser that scipy
    fits with a given λ: equal to 1e-9 on and between the dates, and in its integral."""
    from scipy.interpolate import make_smoothing_spline

    from phenofuse.agronomy.dynamics import smoothing_spline

    t, y = sample(seed=2)
    t, y = t[np.argsort(t)], y[np.argsort(t)]
    dense = np.linspace(t[0], t[-1], 301)
    for lam in (0.0, 1e3, 1e5, 1e7, 1e10):
        ours, ref = smoothing_spline(t, y, lam), make_smoothing_spline(t, y, lam=lam)
        np.testing.assert_allclose(ours(dense), ref(dense), atol=1e-9)
        assert ours.integrate(t[1], t[-2]) == pytest.approx(ref.integrate(t[1], t[-2]), abs=1e-7)


def test_maximum_of_the_smoothing_spline_is_exact():
    """The roots of f' give the maximum: no better value on a grid of 20 001 points."""
    t, y = sample(seed=3)
    curve = fit_season_curve(t, y)
    value, when = curve.maximum()
    grid = np.linspace(curve.first_time, curve.last_time, 20001)
    assert np.nanmax(curve(grid)) <= value + 1e-12
    assert float(curve(when)) == pytest.approx(value, abs=1e-12)
