"""Sun position, cloudiness index (Eq. 16) and the low-sun comparability flag."""

from __future__ import annotations

import datetime as dt
import math
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from phenofuse.io.spectra import Spectrum
from phenofuse.radiometry import RadiometryParams, cloudiness_index, sky_conditions, sun_position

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
