"""Sun position and sky conditions of a capture (docs/methods/radiometry.md, thesis Eq. 16).

* Sun zenith / azimuth from the site and the capture time (``pvlib.solarposition``).
* Cloudiness index ``CT = 1 − E / (E0 · cos z)`` with ``E`` the ILS irradiance over its whole
  range (W m-2), ``E0`` the solar constant (1360 W m-2) and ``z`` the sun zenith angle;
  ``CT < 0.90`` means strong direct sun.
* BRF comparability: low sun (elevation below ~55°) under strong sun makes leaf BRF drift
  (thesis Ch. VII §5.3); overcast skies or a high sun give comparable values.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

import numpy as np

from phenofuse.io.spectra import Spectrum
from phenofuse.meteo import sun_position
from phenofuse.params.radiometry import RadiometryParams

__all__ = ["SkyConditions", "cloudiness_index", "sky_conditions", "sun_position"]


def cloudiness_index(
    irradiance_w_m2: float, zenith_deg: float, solar_constant_w_m2: float = 1360.0
) -> float:
    """Cloudiness index ``CT = 1 − E / (E0 cos z)`` (thesis Eq. 16).

    Parameters
    ----------
    irradiance_w_m2
        ILS irradiance integrated over its spectral range (W m-2).
    zenith_deg
        Sun zenith angle (deg).
    solar_constant_w_m2
        E0 (W m-2).

    Returns
    -------
    float
        Dimensionless; NaN when the sun is at or below the horizon.
    """
    cos_z = math.cos(math.radians(zenith_deg))
    if cos_z <= 0:
        return float("nan")
    return 1.0 - irradiance_w_m2 / (solar_constant_w_m2 * cos_z)


@dataclass(frozen=True)
class SkyConditions:
    """Sun and sky of one capture.

    Attributes
    ----------
    sun_zenith_deg, sun_azimuth_deg, sun_elevation_deg : float
        Apparent sun angles (deg).
    irradiance_w_m2 : float
        ILS irradiance over its range (W m-2); NaN without ILS record.
    cloudiness_index : float
        CT (Eq. 16); NaN without ILS record or with the sun below the horizon.
    strong_sun : bool
        ``CT < overcast_ct``.
    low_sun : bool
        Sun elevation below ``min_sun_elevation_deg``.
    comparable : bool
        BRF comparable between captures: not (low sun under strong sun). Without ILS
        record the sky is unknown and only the sun elevation decides.
    qc : str
        ``low_sun`` when not comparable, else empty.
    """

    sun_zenith_deg: float
    sun_azimuth_deg: float
    sun_elevation_deg: float
    irradiance_w_m2: float
    cloudiness_index: float
    strong_sun: bool
    low_sun: bool
    comparable: bool
    qc: str = ""


def sky_conditions(
    time: dt.datetime,
    latitude: float,
    longitude: float,
    elevation_m: float = 0.0,
    ils: Spectrum | None = None,
    ils_range_nm: tuple[float, float] | None = None,
    params: RadiometryParams | None = None,
) -> SkyConditions:
    """Sun position, cloudiness index and BRF-comparability flag of a capture.

    Parameters
    ----------
    time
        Timezone-aware capture time.
    latitude, longitude, elevation_m
        Site (deg, deg, m).
    ils
        The capture's ILS record (W m-2 nm-1), or None.
    ils_range_nm
        Range integrated for E (``rig.toml [ils] range_nm``), clipped to the record's
        range; None = the whole record.
    params
        Stage parameters (solar constant, thresholds).

    Returns
    -------
    SkyConditions
    """
    p = params or RadiometryParams()
    zenith, azimuth = sun_position(time, latitude, longitude, elevation_m)
    elevation = 90.0 - zenith
    if ils is not None:
        lo, hi = ils.range_nm
        if ils_range_nm is not None:
            lo, hi = max(lo, float(ils_range_nm[0])), min(hi, float(ils_range_nm[1]))
        e_total = ils.integrate(lo, hi)
        ct = cloudiness_index(e_total, zenith, p.solar_constant_w_m2)
    else:
        e_total = float("nan")
        ct = float("nan")
    strong = bool(np.isfinite(ct) and ct < p.overcast_ct)
    low = bool(elevation < p.min_sun_elevation_deg)
    comparable = not low or (np.isfinite(ct) and not strong)
    return SkyConditions(
        sun_zenith_deg=zenith,
        sun_azimuth_deg=azimuth,
        sun_elevation_deg=elevation,
        irradiance_w_m2=float(e_total),
        cloudiness_index=float(ct),
        strong_sun=strong,
        low_sun=low,
        comparable=bool(comparable),
        qc="" if comparable else "low_sun",
    )
