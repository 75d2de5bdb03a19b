"""ANOVA, Tukey HSD letters, disease scale and comparison helpers."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy import stats as sps

from phenofuse.agronomy.letters import split_letters
from phenofuse.agronomy.stats import (
    DISEASE_SCALE_REPARTITIONS,
    InsufficientDataError,
    MissingColumnError,
    NonNumericError,
    agreement,
    association,
    compare_columns,
    damage_vs_scores,
    disease_scale,
    disease_score,
    ear_density_agreement,
    letters_by,
    mixed_anova_table,
    per_date_anova,
    plot_disease_score,
    stripe_rust_score,
    tukey_hsd,
    tukey_letters,
    two_way_anova_table,
)


def _table(rng, means, n=4, sd=1.0, group="treatment", value="y"):
    rows = [(g, rng.normal(m, sd)) for g, m in means.items() for _ in range(n)]
    return pd.DataFrame(rows, columns=[group, value])


# --------------------------------------------------------------------------- Tukey letters


def test_tukey_letters_clear_separation():
    rng = np.random.default_rng(1)
    df = _table(rng, {"low": 10.0, "high": 30.0, "mid": 20.0}, sd=0.1)
    out = tukey_letters(df, "y", "treatment")
    assert list(out.columns) == ["treatment", "n", "mean", "letters"]
    assert list(out["treatment"]) == ["low", "high", "mid"]  # order of appearance
    assert list(out["letters"]) == ["c", "a", "b"]
    assert list(out["n"]) == [4, 4, 4]
    np.testing.assert_allclose(out["mean"], df.groupby("treatment", sort=False)["y"].mean())


def test_tukey_letters_no_difference_and_single_group():
    rng = np.random.default_rng(2)
    df = _table(rng, {"A": 5.0, "B": 5.0, "C": 5.0}, sd=1.0, n=5)
    assert set(tukey_letters(df, "y", "treatment")["letters"]) == {"a"}
    one = tukey_letters(df[df.treatment == "A"], "y", "treatment")
    assert list(one["letters"]) == ["a"]


def test_tukey_letters_alpha_matters():
    rng = np.random.default_rng(3)
    df = _table(rng, {"A": 0.0, "B": 1.0}, sd=1.0, n=6)
    p = float(tukey_hsd(df, "y", "treatment")["p_tukey"].iloc[0])
    assert 0.001 < p < 0.5  # a borderline difference for this seed
    assert list(tukey_letters(df, "y", "treatment", alpha=p * 1.01)["letters"]) in (
        ["b", "a"], ["a", "b"],
    )  # fmt: skip
    assert set(tukey_letters(df, "y", "treatment", alpha=p * 0.99)["letters"]) == {"a"}
    with pytest.raises(ValueError, match="alpha"):
        tukey_letters(df, "y", "treatment", alpha=0)


def test_tukey_letters_zero_variance():
    df = pd.DataFrame({"g": list("aabbcc"), "v": [1, 1, 1, 1, 2, 2]})
    out = tukey_letters(df, "v", "g")
    # a = b exactly (p is NaN: not different), c differs (p = 0)
    assert dict(zip(out["g"], out["letters"], strict=True)) == {"a": "b", "b": "b", "c": "a"}


def test_tukey_letters_missing_values_are_dropped_and_text_numbers_accepted():
    df = pd.DataFrame(
        {"g": ["A", "A", "A", "B", "B", None], "v": ["1", "2", "", "10", "11.5", "3"]}
    )
    out = tukey_letters(df, "v", "g")
    assert list(out["n"]) == [2, 2]
    np.testing.assert_allclose(out["mean"], [1.5, 10.75])


def test_tukey_letters_errors_name_the_problem():
    df = pd.DataFrame({"trt": ["A", "A", "B", "B"], "ears": [1.0, 2.0, 3.0, 4.0]})
    with pytest.raises(MissingColumnError) as e:
        tukey_letters(df, "ear_density", "trt")
    assert e.value.column == "ear_density"
    assert "'ear_density'" in str(e.value) and "available columns: trt, ears" in str(e.value)
    with pytest.raises(MissingColumnError, match="'treatment' \\(group\\)"):
        tukey_letters(df, "ears", "treatment")
    bad = df.assign(ears=["1", "x", "3", "4.5e"])
    with pytest.raises(NonNumericError) as e:
        tukey_letters(bad, "ears", "trt")
    assert e.value.rows == [1, 3] and e.value.values == ["x", "4.5e"]
    assert "row 1: 'x'" in str(e.value)
    with pytest.raises(InsufficientDataError, match="'B' \\(n=1\\)"):
        tukey_letters(df.iloc[:3], "ears", "trt")


def test_letters_by_equals_tukey_letters_per_level_and_names_the_level():
    rng = np.random.default_rng(4)
    parts = []
    for date, shift in (("2020-06-03", 0.0), ("2020-06-11", 3.0), ("2020-06-18", 6.0)):
        d = _table(rng, {"0-0-0": 10, "60-60-60": 12 + shift, "105-105-105": 14 + shift})
        parts.append(d.assign(date=date))
    df = pd.concat(parts, ignore_index=True)
    out = letters_by(df, "y", "treatment", "date")
    assert list(out.columns) == ["date", "treatment", "n", "mean", "letters"]
    assert list(out["date"].unique()) == ["2020-06-03", "2020-06-11", "2020-06-18"]
    for date, sub in out.groupby("date"):
        one = tukey_letters(df[df.date == date], "y", "treatment")
        assert list(sub["letters"]) == list(one["letters"])
    with pytest.raises(MissingColumnError, match="'day' \\(by\\)"):
        letters_by(df, "y", "treatment", "day")
    short = df.drop(index=df.index[(df.date == "2020-06-11") & (df.treatment == "0-0-0")][1:])
    with pytest.raises(InsufficientDataError, match="date='2020-06-11'.*'0-0-0' \\(n=1\\)"):
        letters_by(short, "y", "treatment", "date")


def _random_tables(seed: int, count: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        k = int(rng.integers(3, 8))
        spread = rng.uniform(0.2, 3.0)
        means = {f"T{i}": float(m) for i, m in enumerate(rng.normal(0, spread, size=k))}
        sizes = rng.integers(2, 7, size=k)
        rows = [
            (g, float(v))
            for (g, m), n in zip(means.items(), sizes, strict=True)
            for v in rng.normal(m, 1.0, size=n)
        ]
        yield pd.DataFrame(rows, columns=["g", "v"])


@pytest.mark.slow
def test_letters_agree_with_pingouin_tukey_on_random_tables(monkeypatch):
    """Share a letter <=> Tukey p >= alpha, for every pair of 40 random tables.

    Insert-and-absorb yields the maximal sets of pairwise not-different groups, so the
    equivalence holds for any table, not only "nice" (transitive) ones; the tables mix both.
    pingouin's p-values are slow (numerical integration of the studentized range), so the
    table that :func:`tukey_letters` gets from pingouin is captured rather than recomputed.
    """
    seen: list[pd.DataFrame] = []
    real = pg.pairwise_tukey

    def spy(*args, **kwargs):
        seen.append(real(*args, **kwargs))
        return seen[-1]

    monkeypatch.setattr(pg, "pairwise_tukey", spy)
    alpha = 0.05
    n_overlapping = n_significant = 0
    for df in _random_tables(seed=2004, count=40):
        seen.clear()
        out = tukey_letters(df, "v", "g", alpha=alpha).set_index("g")
        (tk,) = seen
        assert len(tk) == len(out) * (len(out) - 1) // 2
        different = {
            frozenset((a, b)) for a, b, p in zip(tk.A, tk.B, tk.p_tukey, strict=True) if p < alpha
        }
        for a, b in itertools.combinations(out.index, 2):
            la, lb = (set(split_letters(out.at[g, "letters"])) for g in (a, b))
            assert bool(la & lb) == (frozenset((a, b)) not in different)
        # highest mean has "a"; the means are the groups' means
        assert "a" in split_letters(out["letters"].loc[out["mean"].idxmax()])
        np.testing.assert_allclose(out["mean"], df.groupby("g")["v"].mean().loc[out.index])
        n_overlapping += any(len(s) > 1 for s in out["letters"])
        n_significant += bool(different)
    # the sample exercises overlapping letters and both outcomes
    print(n_overlapping, n_significant)
    assert n_overlapping > 5 and 5 < n_significant < 40  # measured 13 and 26


def test_tukey_letters_is_deterministic_under_row_order():
    for i, df in enumerate(_random_tables(seed=11, count=5)):
        a = tukey_letters(df, "v", "g").set_index("g").sort_index()
        b = tukey_letters(df.sample(frac=1.0, random_state=i), "v", "g").set_index("g")
        pd.testing.assert_frame_equal(a, b.sort_index())


# --------------------------------------------------------------------------- ANOVA


def _repeated(seed: int, effect: float, n_trt=4, n_plots=4, n_dates=5):
    rng = np.random.default_rng(seed)
    rows = []
    for t in range(n_trt):
        for p in range(n_plots):
            plot_level = rng.normal(0, 1.0)
            for d in range(n_dates):
                y = 100 + 5 * d + effect * t + plot_level + rng.normal(0, 1.0)
                rows.append((f"P{t}{p}", f"N{t}", f"2020-06-{10 + 3 * d:02d}", y))
    return pd.DataFrame(rows, columns=["plot_id", "treatment", "date", "ear_density"])


def test_mixed_anova_detects_a_strong_treatment_effect():
    tab = mixed_anova_table(_repeated(seed=5, effect=10.0), "ear_density").set_index("Source")
    assert list(tab.index) == ["treatment", "date", "Interaction"]
    assert tab.at["treatment", "p_unc"] < 0.001
    assert tab.at["date", "p_unc"] < 0.001
    assert tab.at["treatment", "DF1"] == 3 and tab.at["treatment", "DF2"] == 12


def test_mixed_anova_no_treatment_effect():
    tab = mixed_anova_table(_repeated(seed=8, effect=0.0), "ear_density").set_index("Source")
    assert tab.at["treatment", "p_unc"] > 0.05
    assert tab.at["Interaction", "p_unc"] > 0.05
    assert tab.at["date", "p_unc"] < 0.001  # the date trend is there
    # over 40 null data sets the treatment is "significant" about 5 % of the time
    p = [
        mixed_anova_table(_repeated(seed=100 + s, effect=0.0), "ear_density")
        .set_index("Source")
        .at["treatment", "p_unc"]
        for s in range(40)
    ]
    assert np.mean(np.array(p) < 0.05) <= 0.15


def test_mixed_anova_input_checks():
    df = _repeated(seed=7, effect=1.0)
    with pytest.raises(MissingColumnError, match="'plot' \\(subject\\)"):
        mixed_anova_table(df, "ear_density", subject="plot")
    with pytest.raises(ValueError, match="average them first"):
        mixed_anova_table(pd.concat([df, df.iloc[:1]]), "ear_density")
    moved = df.copy()
    moved.loc[0, "treatment"] = "N3"
    with pytest.raises(ValueError, match="several treatment levels"):
        mixed_anova_table(moved, "ear_density")
    with pytest.warns(UserWarning, match="1 plot_id\\(s\\) lack some date"):
        tab = mixed_anova_table(df.drop(index=[3]), "ear_density")
    assert tab.set_index("Source").at["treatment", "DF2"] == 11  # one plot left out
    # one plot per treatment (an unreplicated trial): no residual, pingouin would divide by 0
    with pytest.raises(ValueError, match="no residual degrees of freedom.*replicate"):
        mixed_anova_table(_repeated(seed=7, effect=1.0, n_plots=1), "ear_density")


def test_per_date_anova_matches_scipy():
    rng = np.random.default_rng(8)
    df = pd.concat(
        [
            _table(rng, {"A": 1, "B": 2, "C": 4}).assign(date="d1"),
            _table(rng, {"A": 1, "B": 1, "C": 1}).assign(date="d2"),
            _table(rng, {"A": 1}).assign(date="d3"),
        ],
        ignore_index=True,
    )
    out = per_date_anova(df, "y", "treatment", "date").set_index("date")
    for d in ("d1", "d2"):
        sub = df[df.date == d]
        f, p = sps.f_oneway(*[g["y"] for _, g in sub.groupby("treatment")])
        assert out.at[d, "F"] == pytest.approx(f) and out.at[d, "p_unc"] == pytest.approx(p)
        assert out.at[d, "ddof1"] == 2 and out.at[d, "ddof2"] == 9
    assert out.at["d1", "significant"] and not out.at["d2", "significant"]
    assert np.isnan(out.at["d3", "F"]) and not out.at["d3", "significant"]


def test_two_way_anova_table_rows():
    rng = np.random.default_rng(9)
    rows = [
        (f, m, 400 + 50 * fi + (30 if m == "reference" else 0) + rng.normal(0, 5))
        for fi, f in enumerate(("0-0-0", "60-60-60", "105-105-105"))
        for m in ("deep learning", "reference", "operator 1")
        for _ in range(4)
    ]
    df = pd.DataFrame(rows, columns=["scenario", "method", "ears"])
    tab = two_way_anova_table(df, "ears", ("scenario", "method")).set_index("Source")
    assert list(tab.index) == ["scenario", "method", "scenario * method", "Residual"]
    assert tab.at["scenario", "p_unc"] < 1e-6 and tab.at["method", "p_unc"] < 1e-6
    with pytest.raises(MissingColumnError, match="'operator'"):
        two_way_anova_table(df, "ears", ("scenario", "operator"))


# --------------------------------------------------------------------------- disease scale


def test_disease_scale_cells_of_table_7():
    assert disease_score("L1", "Hi", "all_leaves") == 9
    assert disease_score("L4", "Lo", "lt3") == 1
    assert disease_score(2, "medium", "1 in 10 plants") == 5
    assert disease_score("L3", "high", "1in2") == 4
    assert disease_score("L1", "Lo", "All the plants") == 7
    assert disease_score(6, "M", "10 < x < 50 plants") == 2  # L6 counts as "L4 and lower"
    assert disease_score("L2", "M", "10to50") == 3
    assert disease_score("L1", "Hi", "< 10 plants") == 2
    for bad in (("L0", "M", "lt3"), ("L1", "strong", "lt3"), ("L1", "M", "most plants")):
        with pytest.raises(ValueError):
            disease_score(*bad)


def test_disease_scale_table_is_monotonic():
    tab = disease_scale()
    assert len(tab) == 84 and tab["score"].between(1, 9).all()
    cube = tab["score"].to_numpy().reshape(7, 12)
    assert (np.diff(cube, axis=0) >= 0).all()  # more plants affected -> not lower
    assert (np.diff(cube, axis=1) >= 0).all()  # higher floor / intensity -> not lower
    assert list(tab["repartition"].unique()) == list(DISEASE_SCALE_REPARTITIONS)


def test_stripe_rust_and_plot_score():
    assert [stripe_rust_score(2, k) for k in range(5)] == [2, 4, 5, 6, 6]
    assert stripe_rust_score(8, 1) == 8
    with pytest.raises(ValueError):
        stripe_rust_score(2, -1)
    df = pd.DataFrame(
        {"septoria": [3, np.nan, 2], "stripe_rust": [5, np.nan, 1], "brown_rust": [1, np.nan, 4]}
    )
    np.testing.assert_array_equal(plot_disease_score(df).to_numpy(), [5, np.nan, 4])


# --------------------------------------------------------------------------- comparisons


def test_agreement_known_values():
    ref = np.array([400.0, 450.0, 500.0, 550.0])
    a = agreement(ref, ref + 20)
    assert a.n == 4 and a.bias == pytest.approx(20) and a.rmse == pytest.approx(20)
    assert a.r == pytest.approx(1) and a.slope == pytest.approx(1)
    assert a.intercept == pytest.approx(20) and a.rrmse == pytest.approx(100 * 20 / 475)
    b = agreement([1.0, 2.0, 3.0, np.nan], [2.0, 4.0, 6.0, 1.0])
    assert b.n == 3 and b.slope == pytest.approx(2) and b.intercept == pytest.approx(0)
    assert b.bias == pytest.approx(2.0) and b.rmse == pytest.approx(np.sqrt(14 / 3))
    rng = np.random.default_rng(10)
    x = rng.normal(size=50)
    y = 0.5 * x + rng.normal(size=50)
    c = agreement(x, y)
    assert c.r == pytest.approx(sps.pearsonr(x, y).statistic) and c.r2 == pytest.approx(c.r**2)
    with pytest.raises(ValueError, match="aligned"):
        agreement([1, 2, 3], [1, 2])
    with pytest.raises(InsufficientDataError):
        agreement([1, np.nan], [1, 2])


def test_association_for_ordinal_scores():
    scores = np.array([1, 2, 3, 4, 5, 6])
    damage = np.array([0.1, 0.3, 0.9, 2.0, 6.0, 15.0])
    s = association(scores, damage)
    assert s.rho == pytest.approx(1.0) and 0.8 < s.r < 1.0 and s.rmse_fit > 0
    flat = association([1, 2, 3], [5, 5, 5])
    assert np.isnan(flat.r) and flat.slope == pytest.approx(0)


def test_compare_columns_by_and_average_by():
    df = pd.DataFrame(
        {
            "date": ["d1"] * 4 + ["d2"] * 4,
            "scenario": ["A", "A", "B", "B"] * 2,
            "manual_density": [400, 420, 500, 520, 400, 420, 500, 520],
            "ear_density": [410, 430, 510, 530, 380, 400, 480, 500],
        }
    )
    out = ear_density_agreement(df, by="date").set_index("date")
    assert out.at["d1", "bias"] == pytest.approx(10) and out.at["d2", "bias"] == pytest.approx(-20)
    avg = ear_density_agreement(df, average_by="scenario")
    assert avg.at[0, "n"] == 2 and avg.at[0, "bias"] == pytest.approx(-5)
    with pytest.raises(MissingColumnError, match="'manual' \\(reference\\)"):
        compare_columns(df, "manual", "ear_density")
    dmg = pd.DataFrame({"das": [241] * 3 + [248] * 3, "disease_score": [1, 2, 3] * 2})
    dmg["damage_pct"] = [0.1, 0.1, 0.2, 1, 3, 6]
    res = damage_vs_scores(dmg).set_index("das")
    assert list(res.index) == [241, 248] and res.at[248, "slope"] == pytest.approx(2.5)


def test_no_runtime_warnings_leak():
    df = pd.DataFrame({"g": list("aabbcc"), "v": [1, 1, 1, 1, 2, 2]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tukey_letters(df, "v", "g")
        per_date_anova(df.assign(d=1), "v", "g", "d")
