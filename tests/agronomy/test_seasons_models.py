"""PLSR on the image traits of two simulated seasons, validated by leaving each trial out,
against the thesis' external validation (Ch. VIII §2.4).

The inputs are the simulator's ``seasons`` preset (trials 20-F, 20-FP, 21-F, 21-FP, 8 plots
each, BBCH 30-85, 144 canopy captures) after ``phenofuse run``, stored by
``benchmarks/seasons.py --write-fixture`` in ``tests/agronomy/data/seasons/`` (rendering and
running it takes about 15 minutes on 2 cores; tests/simulate/test_seasons.py runs a small
version of the preset end to end). Full table: docs/methods/models.md#simulated-seasons.
"""

from __future__ import annotations

import pytest

#: thesis external validation RMSE (train 20-F, 20-FP, 21-FP; test 21-F)
THESIS = {"lai": 0.95, "dry_matter": 2.19, "n_content": 32.14, "n_pct": 0.57, "nni": 0.13}


@pytest.fixture(scope="module")
def seasons(seasons_analysis):
    """``(about, AnalysisResult)``: the fixture analysed once per session (tests/conftest.py)."""
    about, _, result = seasons_analysis
    return about, result


def _rmse(result, target: str, scheme: str) -> float:
    m = result.tables["models"]
    return float(m[(m.target == target) & (m.scheme == scheme)]["rmse"].iloc[0])


def test_fixture_is_the_full_preset(seasons):
    about, result = seasons
    assert about["preset"] == "seasons" and about["resolution_scale"] <= 0.125
    pd_ = result.tables["plot_dates"]
    assert sorted(pd_["trial"].unique()) == ["20-F", "20-FP", "21-F", "21-FP"]
    assert pd_["plot_id"].nunique() == 32


def test_lai_beats_the_thesis_leaving_each_trial_out(seasons):
    """LAI: leave-one-trial-out RMSE 0.453 m²/m² (R² 0.91) against the thesis' 0.95; the
    bar keeps a 20 % margin below the thesis."""
    _, result = seasons
    assert _rmse(result, "lai", "trial") < 0.8 * THESIS["lai"]


def test_dry_matter_beats_the_thesis_leaving_each_trial_out(seasons):
    """DM: leave-one-trial-out RMSE 1.52 t/ha (R² 0.92) against the thesis' 2.19 (the 21-F
    fold alone, the thesis' split: 1.77). It was 2.24 until the stereo plant mask kept
    yellow tissue: from BBCH 75 the green-only mask lost the heights of the ripening plots,
    and the late, high dry matter had no height to follow (docs/methods/models.md). The
    bar keeps a 20 % margin below the thesis."""
    _, result = seasons
    assert _rmse(result, "dry_matter", "trial") < 0.8 * THESIS["dry_matter"]


def test_nitrogen_models_are_reported_beside_the_thesis(seasons):
    """%N, N content and NNI: reported (the must-hold asks for the numbers, not a bar),
    each with both validation schemes and a finite RMSE."""
    _, result = seasons
    m = result.tables["models"]
    for target in ("n_content", "n_pct", "nni"):
        rows = m[m.target == target].set_index("scheme")
        assert {"random", "trial"} <= set(rows.index), target
        assert rows["rmse"].notna().all() and (rows["rmse"] > 0).all(), target
