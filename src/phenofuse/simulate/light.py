"""Sun and sky light: sun position (:mod:`phenofuse.meteo`), clear-sky spectra (SPECTRL2),
clouds.

Cloud model (documented, consistent between the scene light and the ILS):

* Direct normal irradiance ``DNI(λ) = DNI_clear(λ) * (1 - c)^1.5`` for cloudiness c.
* Global horizontal irradiance follows Kasten & Czeplak (1980):
  ``G = G_clear * (1 - 0.75 c^3.4)``.
* The direct light removed by clouds, ``Δ(λ) = DNI_clear(λ) cos z (1 - (1 - c)^1.5)``, is
  partly scattered to the ground as grey diffuse light: ``DHI(λ) = DHI_clear(λ) + η Δ(λ)``
  with η chosen so that ``∫ (DNI cos z + DHI) dλ = G``.
* The ILS (cosine corrector, horizontal) sees ``E(λ) = DNI(λ) cos z + DHI(λ)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from phenofuse.meteo import sun_position
from phenofuse.simulate.spectra import WAVELENGTHS


@dataclass(frozen=True)
class Light:
    """Light of one instant.

    Attributes
    ----------
    sun_zenith_deg, sun_azimuth_deg : float
        Apparent sun zenith and azimuth (clockwise from north), degrees.
    direct_normal : numpy.ndarray
        Direct normal spectral irradiance on :data:`WAVELENGTHS` (W m-2 nm-1).
    diffuse : numpy.ndarray
        Diffuse horizontal spectral irradiance (W m-2 nm-1).
    cloudiness : float
        Cloud cover 0..1 used.
    """

    sun_zenith_deg: float
    sun_azimuth_deg: float
    direct_normal: np.ndarray
    diffuse: np.ndarray
    cloudiness: float

    @property
    def global_horizontal(self) -> np.ndarray:
        """E(λ) on a horizontal plane (W m-2 nm-1): what the ILS sees."""
        return self.direct_normal * max(np.cos(np.radians(self.sun_zenith_deg)), 0.0) + self.diffuse

    def sun_vector_enu(self) -> np.ndarray:
        """Unit vector towards the sun (east, north, up)."""
        z, a = np.radians(self.sun_zenith_deg), np.radians(self.sun_azimuth_deg)
        return np.array([np.sin(z) * np.sin(a), np.sin(z) * np.cos(a), np.cos(z)])


def clear_sky_spectra(
    zenith_deg: float,
    day_of_year: int,
    elevation_m: float = 0.0,
    aerosol_turbidity_500nm: float = 0.12,
    precipitable_water_cm: float = 1.8,
    ozone_atm_cm: float = 0.31,
) -> tuple[np.ndarray, np.ndarray]:
    """Clear-sky direct normal and diffuse horizontal spectra (W m-2 nm-1) from SPECTRL2.

    Resampled linearly to :data:`WAVELENGTHS`; zero when the sun is below the horizon.
    """
    import pvlib

    if zenith_deg >= 89.5:
        zero = np.zeros_like(WAVELENGTHS)
        return zero, zero.copy()
    am = pvlib.atmosphere.get_relative_airmass(np.array([zenith_deg]))
    res = pvlib.spectrum.spectrl2(
        apparent_zenith=np.array([zenith_deg]),
        aoi=np.array([zenith_deg]),
        surface_tilt=0.0,
        ground_albedo=0.2,
        surface_pressure=pvlib.atmosphere.alt2pres(elevation_m),
        relative_airmass=am,
        precipitable_water=precipitable_water_cm,
        ozone=ozone_atm_cm,
        aerosol_turbidity_500nm=aerosol_turbidity_500nm,
        dayofyear=np.array([day_of_year]),
    )
    wl = np.asarray(res["wavelength"], dtype=float)
    dni = np.interp(WAVELENGTHS, wl, np.asarray(res["dni"]).ravel())
    dhi = np.interp(WAVELENGTHS, wl, np.asarray(res["dhi"]).ravel())
    return np.nan_to_num(dni), np.nan_to_num(dhi)


def apply_clouds(
    dni_clear: np.ndarray, dhi_clear: np.ndarray, zenith_deg: float, cloudiness: float
) -> tuple[np.ndarray, np.ndarray]:
    """Direct normal and diffuse spectra under a cloud cover (module docstring model)."""
    c = float(np.clip(cloudiness, 0.0, 1.0))
    mu = max(np.cos(np.radians(zenith_deg)), 0.0)
    k_dir = (1.0 - c) ** 1.5
    g_clear = np.trapezoid(dni_clear * mu + dhi_clear, WAVELENGTHS)
    g_target = g_clear * (1.0 - 0.75 * c**3.4)
    lost = dni_clear * mu * (1.0 - k_dir)
    lost_total = np.trapezoid(lost, WAVELENGTHS)
    rest = g_target - np.trapezoid(dni_clear * mu * k_dir + dhi_clear, WAVELENGTHS)
    eta = float(np.clip(rest / lost_total, 0.0, 1.0)) if lost_total > 0 else 0.0
    return dni_clear * k_dir, dhi_clear + eta * lost


def light_at(
    time: pd.Timestamp,
    latitude: float,
    longitude: float,
    elevation_m: float,
    cloudiness: float,
    aerosol_turbidity_500nm: float = 0.12,
    precipitable_water_cm: float = 1.8,
    ozone_atm_cm: float = 0.31,
) -> Light:
    """The :class:`Light` of a site at a time-zone-aware instant under a cloud cover."""
    zen, az = sun_position(time, latitude, longitude, elevation_m)
    dni, dhi = clear_sky_spectra(
        zen,
        int(time.day_of_year),
        elevation_m,
        aerosol_turbidity_500nm,
        precipitable_water_cm,
        ozone_atm_cm,
    )
    dni, dhi = apply_clouds(dni, dhi, zen, cloudiness)
    return Light(zen, az, dni, dhi, float(cloudiness))


def sun_vector_rig(light: Light, heading_deg: float) -> np.ndarray:
    """Unit vector towards the sun in the rig frame of nadir cameras.

    The rig's image-up direction (-y) points to azimuth ``heading_deg`` (clockwise from
    north), x = image right, z = down (towards the soil).
    """
    s = light.sun_vector_enu()
    h = np.radians(heading_deg)
    up_img = np.array([np.sin(h), np.cos(h), 0.0])
    right = np.array([np.sin(h + np.pi / 2), np.cos(h + np.pi / 2), 0.0])
    return np.array([s @ right, -(s @ up_img), -s[2]])
