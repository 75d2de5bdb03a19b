"""Vegetation indices and per-organ statistics."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.traits import INDICES, compute_index, nearest_band, organ_median


def test_indices_match_their_equations():
    # a healthy leaf: R680 0.04, R720 0.26, R800 0.48
    brf = np.array([[[0.04, 0.26, 0.48]]], dtype=np.float32)
    bands = [680.0, 720.0, 800.0]
    assert compute_index(INDICES["ndvi"], brf, bands)[0, 0] == pytest.approx(0.44 / 0.52, 1e-6)
    assert compute_index(INDICES["ndre"], brf, bands)[0, 0] == pytest.approx(0.22 / 0.74, 1e-6)
    assert compute_index(INDICES["cirededge"], brf, bands)[0, 0] == pytest.approx(
        0.48 / 0.26 - 1, 1e-6
    )
    # a band missing: no value rather than a wrong one
    assert compute_index(INDICES["ndre"], brf[..., [0, 2]], [680.0, 800.0]) is None


def test_nearest_band_and_median():
    assert nearest_band([490, 550, 680, 720, 800, 900], 805) == 4
    assert nearest_band([490, 550], 800) is None
    v = np.array([[1.0, 2.0, np.nan], [4.0, 100.0, 3.0]])
    m = np.array([[True, True, True], [True, False, True]])
    assert organ_median(v, m) == pytest.approx(2.5)  # NaN ignored, masked-out 100 ignored
    assert np.isnan(organ_median(v, np.zeros_like(m)))
