"""Optical properties of organs, soil and panel targets, and sensor spectral responses.

* Leaves (green, senescent, lesions), stems and ears: PROSPECT-D (``prosail.run_prospect``)
  reflectance and transmittance from chlorophyll, carotenoids, brown pigments, water and dry
  matter.  Stems and ears are thick and opaque: their reflectance is PROSPECT's with a large
  structure parameter N (2.5) and their transmittance is ignored.
* Soil: an empirical loam spectrum rising from 0.07 at 400 nm to 0.24 at 1000 nm, darkened
  by moisture: ``rho_wet = rho_dry * (1 - 0.45 * moisture)``.
* Panel targets: four near-flat greys (black, dark grey, light grey, white).
* Cameras: ideal rectangular filters for the mono bands
  (docs/methods/radiometry.md#band-irradiance), Gaussian sensitivities for the RGB channels
  (B 460 nm, G 535 nm, R 605 nm; sigma 28, 33, 30 nm; an IR-cut filter removes everything
  above 680 nm).

All spectra live on :data:`WAVELENGTHS` (350-1000 nm, 1 nm).  PROSPECT starts at 400 nm;
its 400-nm value is held constant below.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

WAVELENGTHS = np.arange(350.0, 1001.0, 1.0)

RGB_CENTRES_NM = (605.0, 535.0, 460.0)  # R, G, B (image channel order)
RGB_SIGMAS_NM = (30.0, 33.0, 28.0)
IR_CUT_NM = 680.0


def band_integral(
    wavelength_nm: np.ndarray, values: np.ndarray, lo: float, hi: float
) -> np.ndarray:
    """∫ values dλ over [lo, hi] (ideal rectangular filter), trapezoid on an exact sub-grid.

    Parameters
    ----------
    wavelength_nm
        Increasing wavelengths (nm), shape (L,).
    values
        Spectral values, shape (..., L) (e.g. W m-2 nm-1).
    lo, hi
        Filter edges (nm).

    Returns
    -------
    numpy.ndarray
        Integral over the band, shape (...,) (e.g. W m-2).
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    grid = np.union1d(
        np.linspace(lo, hi, int(np.ceil((hi - lo) / 0.25)) + 1), wl[(wl > lo) & (wl < hi)]
    )
    vals = np.asarray(values, dtype=float)
    flat = vals.reshape(-1, vals.shape[-1])
    out = np.array([np.trapezoid(np.interp(grid, wl, v), grid) for v in flat])
    return out.reshape(vals.shape[:-1])


def channel_weights(
    kind: str, band_nm: float | None = None, bandwidth_nm: float = 10.0
) -> np.ndarray:
    """Spectral weights on :data:`WAVELENGTHS` of a camera's channels.

    Returns an array (C, L): C = 1 for a mono camera (1 inside the rectangular band, 0
    outside, with fractional edge bins so a 1-nm sum equals the exact band integral within
    the 1-nm sampling), C = 3 (R, G, B) for an RGB camera.
    """
    wl = WAVELENGTHS
    if kind == "mono":
        lo, hi = band_nm - bandwidth_nm / 2, band_nm + bandwidth_nm / 2
        left = np.clip(wl + 0.5, lo, hi) - np.clip(wl - 0.5, lo, hi)
        return left[None, :]
    if kind == "rgb":
        w = np.stack(
            [
                np.exp(-0.5 * ((wl - c) / s) ** 2)
                for c, s in zip(RGB_CENTRES_NM, RGB_SIGMAS_NM, strict=True)
            ]
        )
        w[:, wl > IR_CUT_NM] = 0.0
        return w
    raise ValueError(f"no spectral channels for camera kind {kind!r}")


@lru_cache(maxsize=512)
def prospect(
    n: float, cab: float, car: float, cbrown: float, cw: float, cm: float
) -> tuple[np.ndarray, np.ndarray]:
    """PROSPECT-D reflectance and transmittance resampled to :data:`WAVELENGTHS`.

    Parameters are PROSPECT's: structure N, chlorophyll a+b (µg/cm²), carotenoids (µg/cm²),
    brown pigments (a.u.), equivalent water thickness (cm), dry matter (g/cm²).
    """
    import prosail

    wl, r, t = prosail.run_prospect(n, cab, car, cbrown, cw, cm, ant=0.0, prospect_version="D")
    return np.interp(WAVELENGTHS, wl, r), np.interp(WAVELENGTHS, wl, t)


def leaf_optics(cab: float) -> tuple[np.ndarray, np.ndarray]:
    """Green leaf (ρ, τ) for a chlorophyll content (µg/cm², rounded to 1)."""
    cab = float(np.clip(round(cab), 1, 90))
    return prospect(1.6, cab, round(cab / 5.0, 1), 0.0, 0.013, 0.005)


def senescent_optics() -> tuple[np.ndarray, np.ndarray]:
    """Yellow senescent leaf tissue (ρ, τ)."""
    return prospect(1.8, 3.0, 4.0, 0.6, 0.004, 0.006)


def lesion_optics() -> tuple[np.ndarray, np.ndarray]:
    """Necrotic brown disease lesion (ρ, τ)."""
    return prospect(2.0, 1.0, 1.5, 2.5, 0.002, 0.007)


def stem_optics(cab: float) -> tuple[np.ndarray, np.ndarray]:
    """Opaque stem (ρ, 0): thick PROSPECT tissue with less chlorophyll than the leaves."""
    r, _ = prospect(2.5, float(np.clip(round(cab * 0.6), 1, 90)), 6.0, 0.0, 0.02, 0.008)
    return r, np.zeros_like(r)


def ear_optics(ripeness: float) -> tuple[np.ndarray, np.ndarray]:
    """Opaque ear (ρ, 0): green (ripeness 0) to golden (1), linear mix of two PROSPECT tissues."""
    green, _ = prospect(2.5, 28.0, 7.0, 0.0, 0.02, 0.01)
    ripe, _ = prospect(2.5, 0.5, 4.5, 0.15, 0.002, 0.012)
    k = float(np.clip(ripeness, 0, 1))
    return (1 - k) * green + k * ripe, np.zeros_like(green)


def soil_reflectance(moisture: float = 0.0) -> np.ndarray:
    """Loam soil reflectance on :data:`WAVELENGTHS`, darkened by moisture (0 dry .. 1 wet)."""
    x = (WAVELENGTHS - 350.0) / 650.0
    dry = 0.06 + 0.22 * x - 0.06 * x**2
    return dry * (1.0 - 0.45 * float(np.clip(moisture, 0, 1)))


#: Nominal hemispherical reflectance of the panel targets (flat greys with a slight slope).
PANEL_TARGETS = {"black": 0.04, "dark_grey": 0.12, "light_grey": 0.35, "white": 0.85}


def panel_reflectance(name: str) -> np.ndarray:
    """Reflectance spectrum of a panel target on :data:`WAVELENGTHS`."""
    base = PANEL_TARGETS[name]
    slope = 0.02 * base * (WAVELENGTHS - 675.0) / 325.0
    return np.clip(base + slope, 0.005, 0.99)
