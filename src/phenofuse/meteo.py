"""Sun position and air humidity: the site meteorology shared by the stages and the simulator.

* Sun zenith / azimuth from the site and the time (pvlib's NREL SPA, apparent =
  refraction-corrected zenith): :func:`sun_position` for one instant, :func:`sun_positions`
  for a time index.
* Saturation vapour pressure (Tetens / FAO-56 Eq. 11), its slope (FAO-56 Eq. 13) and the
  vapour-pressure deficit of the air.

A bottom layer (beside ``io`` and ``config``): :mod:`phenofuse.capture`, the radiometry and
thermal stages and the simulator all take these from here.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import pandas as pd

__all__ = [
    "saturation_slope_kpa_k",
    "saturation_vapour_pressure_kpa",
    "sun_position",
    "sun_positions",
    "vpd_kpa",
]


def sun_positions(
    times: pd.DatetimeIndex, latitude: float, longitude: float, elevation_m: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Apparent (refraction-corrected) sun zenith and azimuth angles at many instants.

    Parameters
    ----------
    times
        Timezone-aware times.
    latitude, longitude
        Site position (deg, north and east positive).
    elevation_m
        Site elevation (m); the air pressure of the refraction correction follows from it.

    Returns
    -------
    zenith_deg, azimuth_deg : numpy.ndarray
        float64, degrees; azimuth clockwise from north.

    Raises
    ------
    ValueError
        When the times carry no UTC offset.
    """
    index = pd.DatetimeIndex(times)
    if index.tz is None:
        raise ValueError("times have no UTC offset")
    from pvlib.solarposition import get_solarposition

    pos = get_solarposition(index, latitude, longitude, altitude=elevation_m)
    return pos["apparent_zenith"].to_numpy(float), pos["azimuth"].to_numpy(float)


def sun_position(
    time: dt.datetime, latitude: float, longitude: float, elevation_m: float = 0.0
) -> tuple[float, float]:
    """Apparent (refraction-corrected) sun zenith and azimuth angles.

    Parameters
    ----------
    time
        Timezone-aware time (a ``datetime`` or a ``pandas.Timestamp``).
    latitude, longitude
        Site position (deg, north and east positive).
    elevation_m
        Site elevation (m).

    Returns
    -------
    zenith_deg, azimuth_deg : float
        Degrees; azimuth clockwise from north.

    Raises
    ------
    ValueError
        When the time has no UTC offset.
    """
    if time.tzinfo is None:
        raise ValueError(f"capture time {time.isoformat()} has no UTC offset")
    zenith, azimuth = sun_positions(
        pd.DatetimeIndex([pd.Timestamp(time)]), latitude, longitude, elevation_m
    )
    return float(zenith[0]), float(azimuth[0])


def saturation_vapour_pressure_kpa(t_c):
    """Saturation vapour pressure over water (kPa), Tetens / FAO-56 Eq. 11.

    ``e_s = 0.6108 exp(17.27 T / (T + 237.3))`` with T in °C; scalar or array.
    """
    t = np.asarray(t_c, dtype=float)
    return 0.6108 * np.exp(17.27 * t / (t + 237.3))


def saturation_slope_kpa_k(t_c):
    """Slope s of the saturation vapour pressure curve (kPa K-1), FAO-56 Eq. 13."""
    t = np.asarray(t_c, dtype=float)
    return 4098.0 * saturation_vapour_pressure_kpa(t) / (t + 237.3) ** 2


def vpd_kpa(t_c, rh_pct):
    """Vapour-pressure deficit of the air (kPa): ``e_s(T) (1 − RH/100)``.

    Parameters
    ----------
    t_c
        Air temperature (°C).
    rh_pct
        Relative humidity (%), 0..100.

    Returns
    -------
    float or numpy.ndarray
        A float for scalar inputs.
    """
    rh = np.asarray(rh_pct, dtype=float)
    out = saturation_vapour_pressure_kpa(t_c) * (1.0 - rh / 100.0)
    return float(out) if np.ndim(out) == 0 else out
