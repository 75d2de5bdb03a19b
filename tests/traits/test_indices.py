"""Vegetation indices on the rig's bands of their spectral roles, and per-organ statistics."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from phenofuse.params.traits import TraitParams
from phenofuse.pipeline.steps.traits import _index_unavailable
from phenofuse.traits import (
    INDICES,
    SPECTRAL_ROLES,
    Index,
    compute_index,
    nearest_band,
    organ_median,
    resolve_band,
    resolve_index,
)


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


# ------------------------------------------------------------------ spectral roles
THESIS = [490.0, 550.0, 680.0, 720.0, 800.0, 900.0]
MICASENSE = [475.0, 560.0, 668.0, 717.0, 840.0]  # RedEdge-M / -MX band centres


def _stack(bands, seed=0):
    """A random BRF stack, every band different, so a wrong page gives a wrong value."""
    rng = np.random.default_rng(seed)
    return rng.uniform(0.02, 0.6, (8, 9, len(bands))).astype(np.float32)


def _nd(a, b):
    return (a - b) / (a + b)


@pytest.mark.parametrize(
    ("bands", "expected"),
    [
        (THESIS, {"blue": 490, "green": 550, "red": 680, "red_edge": 720, "nir": 800, "nir2": 900}),
        (MICASENSE, {"blue": 475, "green": 560, "red": 668, "red_edge": 717, "nir": 840}),
    ],
)
def test_roles_resolve_to_the_rigs_bands(bands, expected):
    for role in SPECTRAL_ROLES:
        choice = resolve_band(role, bands)
        assert choice.band_nm == expected.get(role), role
        assert choice.found == (role in expected)
        if choice.found:
            assert bands[choice.index] == choice.band_nm


def test_role_windows_are_half_open_and_the_nearest_centre_wins():
    assert resolve_band("red", [700.0]).band_nm is None  # 700 is red edge, not red
    assert resolve_band("red_edge", [700.0]).band_nm == 700.0
    assert resolve_band("red_edge", [760.0]).band_nm is None
    assert resolve_band("nir", [760.0]).band_nm == 760.0
    assert resolve_band("nir", [880.0]).band_nm is None  # the ~900-nm band is nir2
    assert resolve_band("nir2", [880.0]).band_nm == 880.0
    assert resolve_band("nir", [865.0, 842.0, 790.0]).band_nm == 790.0  # nearest 800
    assert resolve_band("nir", [790.0, 810.0]).band_nm == 790.0  # tie: the shorter one
    with pytest.raises(KeyError, match="unknown spectral role"):
        resolve_band("infrared", THESIS)


def test_thesis_rig_keeps_its_bands_values_and_formulas():
    """On the thesis rig every index uses the bands the fixed-wavelength registry used
    (800 / 680 / 720 nm): same values bit for bit, same formula."""
    brf = _stack(THESIS)
    r = {nm: brf[..., i].astype(np.float64) for i, nm in enumerate(THESIS)}
    expected = {
        "ndvi": (_nd(r[800], r[680]), "(R800 - R680) / (R800 + R680)", (800, 680)),
        "ndre": (_nd(r[800], r[720]), "(R800 - R720) / (R800 + R720)", (800, 720)),
        "cirededge": (r[800] / r[720] - 1, "R800 / R720 - 1", (800, 720)),
    }
    for name, (values, formula, used) in expected.items():
        bands = resolve_index(INDICES[name], THESIS)
        assert tuple(c.band_nm for c in bands.choices) == used
        assert bands.formula == formula
        assert np.array_equal(compute_index(INDICES[name], brf, THESIS), values.astype(np.float32))


def test_micasense_rig_gets_every_index_on_its_own_bands():
    brf = _stack(MICASENSE, seed=1)
    r = {nm: brf[..., i].astype(np.float64) for i, nm in enumerate(MICASENSE)}
    ndvi = compute_index(INDICES["ndvi"], brf, MICASENSE)
    assert np.array_equal(ndvi, _nd(r[840], r[668]).astype(np.float32))
    cire = compute_index(INDICES["cirededge"], brf, MICASENSE)
    assert np.array_equal(cire, (r[840] / r[717] - 1).astype(np.float32))
    methods = {n: resolve_index(INDICES[n], MICASENSE).method for n in INDICES}
    assert methods == {
        "ndvi": "ndvi(R840,R668):median((R840 - R668) / (R840 + R668))",
        "ndre": "ndre(R840,R717):median((R840 - R717) / (R840 + R717))",
        "cirededge": "cirededge(R840,R717):median(R840 / R717 - 1)",
    }
    thesis = resolve_index(INDICES["ndvi"], THESIS).method
    assert thesis == "ndvi(R800,R680):median((R800 - R680) / (R800 + R680))"


def test_a_band_override_picks_that_band():
    brf = _stack(THESIS, seed=2)
    r = {nm: brf[..., i].astype(np.float64) for i, nm in enumerate(THESIS)}
    bands = resolve_index(INDICES["ndvi"], THESIS, {"nir": 905.0})  # within 15 nm of 900
    assert bands.method == "ndvi(R900,R680):median((R900 - R680) / (R900 + R680))"
    values = compute_index(INDICES["ndvi"], brf, THESIS, overrides={"nir": 905.0})
    assert np.array_equal(values, _nd(r[900], r[680]).astype(np.float32))
    # an override the rig cannot meet is a missing band, named by its key
    off = resolve_index(INDICES["ndvi"], THESIS, {"nir": 950.0})
    assert not off.available
    assert off.unavailable_message() == (
        "ndvi needs a band within 15 nm of 950 nm; [traits] bands.nir; this capture's bands "
        "are 490, 550, 680, 720, 800, 900 nm: no ndvi"
    )
    assert "[traits] bands.nir" in off.unavailable_fix()


def test_a_missing_role_is_named_with_its_window():
    no_red = [475.0, 560.0, 717.0, 840.0]
    bands = resolve_index(INDICES["ndvi"], no_red)
    assert not bands.available and [c.role for c in bands.missing] == ["red"]
    assert compute_index(INDICES["ndvi"], _stack(no_red), no_red) is None
    qc = _index_unavailable(bands)
    assert qc.code == "index_unavailable:ndvi"
    assert qc.message == (
        "ndvi needs a red band (620-700 nm, preferably 680 nm); this capture's bands are "
        "475, 560, 717, 840 nm: no ndvi"
    )
    assert "[traits] indices" in qc.fix and "[traits] bands (red = <nm>)" in qc.fix
    # two roles missing: both named
    only_green = resolve_index(INDICES["ndre"], [560.0])
    assert "a near-infrared band (760-880 nm" in only_green.unavailable_message()
    assert "and a red-edge band (700-760 nm" in only_green.unavailable_message()


def test_an_index_may_still_name_fixed_wavelengths():
    """A registry entry with wavelengths instead of roles uses the band within 15 nm."""
    sr = Index("sr", (800.0, 680.0), "R800 / R680", lambda a, b: a / b)
    brf = _stack(THESIS, seed=3)
    assert np.allclose(compute_index(sr, brf, THESIS), brf[..., 4] / brf[..., 2])
    bands = resolve_index(sr, MICASENSE)  # 840 is 40 nm from 800
    assert not bands.available
    assert bands.unavailable_message().startswith("sr needs a band within 15 nm of 800 nm;")
    with pytest.raises(ValueError, match="unknown spectral role 'nri'"):
        Index("bad", ("nri", "red"), "{nri} / {red}", lambda a, b: a / b)


def test_bands_table_names_roles():
    assert TraitParams().bands == {}
    assert TraitParams(bands={"nir": 840}).bands == {"nir": 840.0}
    with pytest.raises(ValidationError, match="did you mean 'nir'"):
        TraitParams(bands={"nri": 840})
    with pytest.raises(ValidationError):
        TraitParams(bands={"nir": -5})
