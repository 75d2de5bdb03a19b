"""Sun position and sky conditions of a capture (docs/methods/radiometry.md, thesis Eq. 16).

* Sun zenith / azimuth from the site and the capture time (``pvlib.solarposition``).
* Cloudiness index ``CT = 1 − E / (E0 · cos z)`` with ``E`` the ILS irradiance over
  ``rig.toml [ils] range_nm`` (W m-2), ``E0`` the solar constant (1360 W m-2) and ``z`` the
  sun zenith angle; ``CT < 0.90`` means strong direct sun. An ILS record that covers only
  part of that range (a spectrometer of 464–861 nm for 350–1000 nm) gives ``E`` over what it
  covers divided by the share of the range's irradiance there in the ASTM G173-03 global
  reference spectrum (:func:`reference_share`); below :data:`MIN_ILS_COVERAGE` no index.
* BRF comparability: low sun (elevation below ~55°) under strong sun makes leaf BRF drift
  (thesis Ch. VII §5.3); overcast skies or a high sun give comparable values.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from phenofuse.io.spectra import Spectrum
from phenofuse.meteo import sun_position
from phenofuse.params.radiometry import RadiometryParams

__all__ = [
    "MIN_ILS_COVERAGE",
    "SkyConditions",
    "cloudiness_index",
    "reference_share",
    "sky_conditions",
    "sun_position",
]

#: Smallest share of the ``[ils] range_nm`` irradiance (reference spectrum) an ILS record
#: must cover for the cloudiness index. Measured with SPECTRL2 skies (zenith 20–75°,
#: turbidity 0.05–0.3, cloud cover 0–0.9): a 464–861 nm record (share 0.71) gives CT within
#: 0.013 of the 350–1000 nm value, against 0.06–0.17 off when integrated as it is.
MIN_ILS_COVERAGE = 0.5
#: Below this covered share the extrapolation is reported in the qc (1 % of E missing).
FULL_ILS_COVERAGE = 0.99


@lru_cache(maxsize=1)
def _reference_global() -> tuple[np.ndarray, np.ndarray]:
    """ASTM G173-03 global tilted spectral irradiance (AM1.5, 37° tilt; W m-2 nm-1), as
    pvlib ships it (``pvlib.spectrum.get_reference_spectra``)."""
    from pvlib.spectrum import get_reference_spectra

    ref = get_reference_spectra(standard="ASTM G173-03")
    return ref.index.to_numpy(dtype=float), ref["global"].to_numpy(dtype=float)


def _reference_integral(low_nm: float, high_nm: float) -> float:
    wl, e = _reference_global()
    grid = np.union1d(wl[(wl > low_nm) & (wl < high_nm)], [low_nm, high_nm])
    return float(np.trapezoid(np.interp(grid, wl, e), grid))


def reference_share(covered_nm: tuple[float, float], wanted_nm: tuple[float, float]) -> float:
    """Share of the irradiance of ``wanted_nm`` that lies in ``covered_nm``, in the ASTM
    G173-03 global reference spectrum (0 when they do not overlap).

    Parameters
    ----------
    covered_nm
        Range an ILS record covers (nm).
    wanted_nm
        Range the cloudiness index integrates (``[ils] range_nm``).

    Returns
    -------
    float
        0–1; e.g. 0.714 for 464–861 nm of 350–1000 nm.
    """
    lo, hi = max(covered_nm[0], wanted_nm[0]), min(covered_nm[1], wanted_nm[1])
    if hi <= lo:
        return 0.0
    return _reference_integral(lo, hi) / _reference_integral(*wanted_nm)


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
        ILS irradiance over the part of ``[ils] range_nm`` it covers (W m-2); NaN without
        ILS record.
    cloudiness_index : float
        CT (Eq. 16); NaN without ILS record, with the sun below the horizon, or when the
        record covers less than :data:`MIN_ILS_COVERAGE` of the range's irradiance.
    strong_sun : bool
        ``CT < overcast_ct``.
    low_sun : bool
        Sun elevation below ``min_sun_elevation_deg``.
    comparable : bool
        BRF comparable between captures: not (low sun under strong sun). Without ILS
        record the sky is unknown and only the sun elevation decides.
    qc : str
        ``low_sun`` when not comparable, else empty.
    range_nm : tuple of float or None
        The range E should cover (``[ils] range_nm``, else the record's own).
    covered_nm : tuple of float or None
        The part of it the ILS record covers.
    coverage : float
        :func:`reference_share` of ``covered_nm`` in ``range_nm`` (1 = all; NaN without ILS).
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
    range_nm: tuple[float, float] | None = None
    covered_nm: tuple[float, float] | None = None
    coverage: float = float("nan")

    @property
    def coverage_qc(self) -> tuple[str, str] | None:
        """``(code, message)`` when the ILS record does not cover ``range_nm``, else None."""
        if self.range_nm is None or self.coverage >= FULL_ILS_COVERAGE:
            return None
        lo, hi = self.range_nm
        if self.covered_nm is None:
            return (
                "ils_coverage:cloudiness",
                f"the ILS record does not overlap the {lo:g}-{hi:g} nm of [ils] range_nm: "
                "no cloudiness index",
            )
        a, b = self.covered_nm
        what = f"the ILS record covers {a:g}-{b:g} nm of the {lo:g}-{hi:g} nm of [ils] range_nm"
        if self.coverage < MIN_ILS_COVERAGE:
            return (
                "ils_coverage:cloudiness",
                f"{what}, {self.coverage:.0%} of its irradiance (reference spectrum ASTM "
                f"G173-03), under the {MIN_ILS_COVERAGE:.0%} needed: no cloudiness index",
            )
        return (
            "ils_coverage:cloudiness",
            f"{what}: the cloudiness index uses E over the covered range divided by its "
            f"share {self.coverage:.3f} of the range's irradiance in the reference spectrum "
            "(ASTM G173-03)",
        )

    @property
    def method(self) -> str:
        """How E was had, for the trait's method string (``""`` when the range was covered)."""
        if self.covered_nm is None or self.coverage >= FULL_ILS_COVERAGE:
            return ""
        a, b = self.covered_nm
        return f"measured={a:g}-{b:g}nm,scaled_astm_g173_share={self.coverage:.3f}"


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
        Range E must cover (``rig.toml [ils] range_nm``); None = the whole record. A record
        that covers only part of it gives E over that part divided by its
        :func:`reference_share`; under :data:`MIN_ILS_COVERAGE`, no index.
    params
        Stage parameters (solar constant, thresholds).

    Returns
    -------
    SkyConditions
    """
    p = params or RadiometryParams()
    zenith, azimuth = sun_position(time, latitude, longitude, elevation_m)
    elevation = 90.0 - zenith
    wanted = covered = None
    share = float("nan")
    if ils is not None:
        lo, hi = ils.range_nm
        wanted = (lo, hi) if ils_range_nm is None else tuple(map(float, ils_range_nm))
        a, b = max(lo, wanted[0]), min(hi, wanted[1])
        if b > a:
            covered = (a, b)
            share = reference_share(covered, wanted)
            e_total = ils.integrate(a, b)
        else:
            share, e_total = 0.0, float("nan")
        if share >= MIN_ILS_COVERAGE:
            ct = cloudiness_index(e_total / share, zenith, p.solar_constant_w_m2)
        else:
            ct = float("nan")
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
        range_nm=wanted,
        covered_nm=covered,
        coverage=share,
    )
