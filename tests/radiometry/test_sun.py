"""Sun position, cloudiness index (Eq. 16) and the low-sun comparability flag."""

from __future__ import annotations

import datetime as dt
import math
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from phenofuse.io.spectra import Spectrum
from phenofuse.radiometry import RadiometryParams, cloudiness_index, sky_conditions, sun_position
from phenofuse.radiometry.sun import reference_share

# Gembloux (the thesis' trials; the campaign.toml example of docs/data-format.md).
LAT, LON, ELEV = 50.551, 4.746, 160.0
BRUSSELS = ZoneInfo("Europe/Brussels")


def flat_ils(total_w_m2: float, lo: float = 350.0, hi: float = 1000.0) -> Spectrum:
    wl = np.linspace(lo, hi, 651)
    return Spectrum(wl, np.full(wl.size, total_w_m2 / (hi - lo)))


def test_solar_noon_zenith_at_summer_solstice():
    # Solar noon at 4.746 E on 21 June is ~13:44 CEST; zenith = latitude - declination
    # (23.44 deg) = 27.1 deg, refraction < 0.05 deg at that height.
    noon = dt.datetime(2021, 6, 21, 13, 44, tzinfo=BRUSSELS)
    zenith, azimuth = sun_position(noon, LAT, LON, ELEV)
    assert zenith == pytest.approx(LAT - 23.44, abs=0.3)
    assert azimuth == pytest.approx(180.0, abs=3.0)


def test_naive_time_is_refused():
    with pytest.raises(ValueError, match="UTC offset"):
        sun_position(dt.datetime(2021, 6, 21, 12), LAT, LON)


def test_cloudiness_index_formula():
    assert cloudiness_index(0.5 * 1360.0 * math.cos(math.radians(40.0)), 40.0) == pytest.approx(0.5)
    assert math.isnan(cloudiness_index(10.0, 95.0))  # sun below the horizon


def test_sky_conditions_strong_low_sun_is_flagged():
    morning = dt.datetime(2021, 4, 13, 9, 0, tzinfo=BRUSSELS)  # low sun (thesis: 13 April)
    zenith, _ = sun_position(morning, LAT, LON, ELEV)
    clear = 0.45 * 1360.0 * math.cos(math.radians(zenith))  # CT = 0.55: strong sun
    sky = sky_conditions(morning, LAT, LON, ELEV, flat_ils(clear), (350.0, 1000.0))
    assert sky.cloudiness_index == pytest.approx(0.55, abs=1e-6)
    assert sky.sun_elevation_deg < 55.0
    assert sky.strong_sun and sky.low_sun and not sky.comparable and sky.qc == "low_sun"

    overcast = 0.05 * 1360.0 * math.cos(math.radians(zenith))  # CT = 0.95
    sky = sky_conditions(morning, LAT, LON, ELEV, flat_ils(overcast))
    assert not sky.strong_sun and sky.low_sun and sky.comparable and sky.qc == ""

    noon = dt.datetime(2021, 6, 21, 13, 44, tzinfo=BRUSSELS)
    sky = sky_conditions(noon, LAT, LON, ELEV, flat_ils(clear))
    assert sky.strong_sun and not sky.low_sun and sky.comparable


def test_threshold_is_configurable_and_range_is_clipped():
    noon = dt.datetime(2021, 6, 21, 13, 44, tzinfo=BRUSSELS)
    spectrum = flat_ils(650.0)  # 1 W m-2 nm-1
    sky = sky_conditions(
        noon,
        LAT,
        LON,
        ELEV,
        spectrum,
        ils_range_nm=(400.0, 1200.0),  # clipped to the record's 350-1000 nm
        params=RadiometryParams(min_sun_elevation_deg=70.0),
    )
    assert sky.irradiance_w_m2 == pytest.approx(600.0)
    assert sky.low_sun and not sky.comparable
    no_ils = sky_conditions(noon, LAT, LON, ELEV)
    assert math.isnan(no_ils.cloudiness_index) and no_ils.comparable


# --------------------------------------------------------------------------------------
# An ILS record that covers only part of [ils] range_nm
# --------------------------------------------------------------------------------------


def sky_ils(zenith: float, turbidity: float, cloudiness: float) -> Spectrum:
    """Global horizontal spectrum of a SPECTRL2 sky (the simulator's light model), 350-1000
    nm, at Gembloux on 21 June."""
    from phenofuse.simulate.light import apply_clouds, clear_sky_spectra
    from phenofuse.simulate.spectra import WAVELENGTHS

    dni, dhi = clear_sky_spectra(zenith, 172, ELEV, turbidity)
    dni, dhi = apply_clouds(dni, dhi, zenith, cloudiness)
    return Spectrum(WAVELENGTHS, dni * math.cos(math.radians(zenith)) + dhi)


def cut(s: Spectrum, lo: float, hi: float) -> Spectrum:
    keep = (s.wavelength_nm >= lo) & (s.wavelength_nm <= hi)
    return Spectrum(s.wavelength_nm[keep], s.values[keep])


def test_reference_share_of_a_short_spectrometer():
    # ASTM G173-03 global: 464-861 nm holds 71 % of the 350-1000 nm irradiance
    assert reference_share((464.0, 861.0), (350.0, 1000.0)) == pytest.approx(0.714, abs=0.002)
    assert reference_share((350.0, 1000.0), (350.0, 1000.0)) == 1.0
    assert reference_share((1100.0, 1200.0), (350.0, 1000.0)) == 0.0


@pytest.mark.parametrize("cloudiness", [0.0, 0.5, 0.9])
def test_cloudiness_of_a_464_861_nm_record_matches_the_full_range(cloudiness):
    """A 464-861 nm record integrated as it is gave CT 0.60-0.82 where the full range gives
    0.43-0.73 (the 0.70 'clear sky' of a real campaign); divided by its reference share it is
    within 0.013 of the full-range index (measured over zenith 20-75 deg, turbidity
    0.05-0.3, cloud cover 0-0.9; tolerance 0.02)."""
    times = [dt.datetime(2021, 6, 21, h, 0, tzinfo=BRUSSELS) for h in (8, 10, 14)]
    for when in times:
        zenith, _ = sun_position(when, LAT, LON, ELEV)
        full_ils = sky_ils(zenith, 0.12, cloudiness)
        full = sky_conditions(when, LAT, LON, ELEV, full_ils, (350.0, 1000.0))
        short = sky_conditions(when, LAT, LON, ELEV, cut(full_ils, 464, 861), (350.0, 1000.0))
        assert full.coverage == 1.0 and full.coverage_qc is None and full.method == ""
        assert short.covered_nm == (464.0, 861.0)
        assert short.cloudiness_index == pytest.approx(full.cloudiness_index, abs=0.02)
        as_is = cloudiness_index(short.irradiance_w_m2, zenith)
        assert as_is - full.cloudiness_index > 0.05  # what the old code reported
        code, message = short.coverage_qc
        assert code == "ils_coverage:cloudiness" and "464-861 nm" in message
        assert "share 0.714" in message and "scaled_astm_g173_share=0.714" in short.method


def test_too_short_a_record_gives_no_cloudiness_index():
    noon = dt.datetime(2021, 6, 21, 13, 44, tzinfo=BRUSSELS)
    zenith, _ = sun_position(noon, LAT, LON, ELEV)
    ils = cut(sky_ils(zenith, 0.12, 0.0), 700, 1000)  # 36 % of the irradiance
    sky = sky_conditions(noon, LAT, LON, ELEV, ils, (350.0, 1000.0))
    assert math.isnan(sky.cloudiness_index) and sky.coverage == pytest.approx(0.36, abs=0.01)
    code, message = sky.coverage_qc
    assert code == "ils_coverage:cloudiness" and "no cloudiness index" in message
    assert sky.comparable  # the sky is unknown: only the sun elevation decides (high sun)
    elsewhere = sky_conditions(noon, LAT, LON, ELEV, flat_ils(10.0, 1100, 1200), (350, 1000))
    assert math.isnan(elsewhere.cloudiness_index) and "does not overlap" in elsewhere.coverage_qc[1]
