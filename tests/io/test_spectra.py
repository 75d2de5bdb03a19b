"""ILS spectra and filter curves: reading and the band-integral convention."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.io.spectra import (
    Spectrum,
    SpectrumError,
    band_integral,
    band_mean,
    read_filter_curve,
    read_ils_spectrum,
)


def test_rectangular_band_integral_is_exact_on_linear_spectrum():
    # E(λ) = 0.001 λ (W m-2 nm-1) sampled every 3.3 nm: the trapezoid on the linear
    # interpolant is exact, ∫_{795}^{805} 0.001 λ dλ = 0.001 * 800 * 10 = 8 W m-2.
    wl = np.arange(350.0, 1000.0, 3.3)
    s = Spectrum(wl, 0.001 * wl)
    assert band_integral(s, 800.0, 10.0) == pytest.approx(8.0, rel=1e-12)
    assert band_mean(s, 800.0, 10.0) == pytest.approx(0.8, rel=1e-12)


def test_measured_filter_equals_rectangular_when_rectangular():
    wl = np.arange(400.0, 901.0, 1.0)
    rng = np.random.default_rng(0)
    s = Spectrum(wl, 1.0 + 0.2 * rng.random(wl.size))
    # A steep-edged measured curve (in %, normalised to peak 1) over [795, 805]
    filt = Spectrum(np.array([794.999, 795.0, 805.0, 805.001]), np.array([0.0, 80.0, 80.0, 0.0]))
    rect = band_integral(s, 800.0, 10.0)
    assert band_integral(s, 800.0, 10.0, filt) == pytest.approx(rect, rel=1e-3)
    assert band_mean(s, 800.0, 10.0, filt) == pytest.approx(rect / 10.0, rel=1e-3)


def test_triangular_filter_weights_centre():
    # Flat spectrum 2 W m-2 nm-1, triangular filter of half-width 10 nm: ∫ = 2 * 10 = 20.
    wl = np.arange(700.0, 900.0, 0.5)
    s = Spectrum(wl, np.full(wl.size, 2.0))
    tri = Spectrum(np.array([790.0, 800.0, 810.0]), np.array([0.0, 0.5, 0.0]))
    assert band_integral(s, 800.0, 10.0, tri) == pytest.approx(20.0, rel=1e-9)
    assert band_mean(s, 800.0, 10.0, tri) == pytest.approx(2.0, rel=1e-9)


def test_band_outside_spectrum_raises():
    s = Spectrum(np.array([400.0, 700.0]), np.array([1.0, 1.0]))
    with pytest.raises(SpectrumError, match="does not cover"):
        band_integral(s, 800.0, 10.0)


def test_read_ils_csv(tmp_path):
    path = tmp_path / "ils.csv"
    wl = np.arange(350.0, 1001.0, 5.0)
    lines = ["wavelength_nm,irradiance_w_m2_nm"] + [f"{w},{1.5}" for w in wl]
    path.write_text("\n".join(lines) + "\n")
    s = read_ils_spectrum(path)
    assert s.range_nm == (350.0, 1000.0)
    assert s.integrate() == pytest.approx(1.5 * 650.0)


def test_read_errors_name_file_and_row(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("wavelength_nm,irradiance_w_m2_nm\n400,1\n405,abc\n")
    with pytest.raises(SpectrumError, match=r"bad\.csv, row 3"):
        read_ils_spectrum(bad)
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("wl,value\n400,1\n")
    with pytest.raises(SpectrumError, match="missing column"):
        read_ils_spectrum(wrong)
    unsorted = tmp_path / "unsorted.csv"
    unsorted.write_text("wavelength_nm,transmittance\n500,1\n400,1\n")
    with pytest.raises(SpectrumError, match="increasing"):
        read_filter_curve(unsorted)
