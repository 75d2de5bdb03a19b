"""Canopy temperature and crop water stress index, CWSI (docs/methods/traits.md#cwsi).

The thesis takes the temperature of the sunny leaves in the registered thermal image and
builds the CWSI of Jackson et al. (1981), ``CWSI = (T − T_wet)/(T_dry − T_wet)``, with the
temperatures of a wet (fully transpiring, r_s = 0) and a dry (non-transpiring, r_s → ∞) leaf
from the leaf energy balance of Jones (1999):

``T_l − T_a = [r_HR (r_aW + r_s) γ R_ni − ρ c_p r_HR D] / [ρ c_p (γ (r_aW + r_s) + s r_HR)]``

so that

* dry leaf: ``T_dry − T_a = r_HR R_ni / (ρ c_p)``,
* wet leaf: ``T_wet − T_a = r_HR (r_aW γ R_ni − ρ c_p D) / [ρ c_p (γ r_aW + s r_HR)]``,

with ``1/r_HR = 1/r_aH + 1/r_R`` (parallel heat and radiative resistance),
``r_R = ρ c_p / (4 ε σ T_a³)`` (Jones 1992), ``r_aH = c · sqrt(d / u_leaf)`` (flat-plate
boundary layer, d = leaf characteristic length 0.05 m after Schuepp 1993, u_leaf = 0.55 × the
measured wind after Leinonen et al. 2006), ``r_aW = k · r_aH`` (vapour vs heat boundary
layer), D the vapour-pressure deficit of the air, s the slope of the saturation vapour
pressure curve at T_a, γ the psychrometric constant.  The net isothermal radiation is the
absorbed short-wave only (Leinonen et al. 2006, as in the thesis): the long-wave balance is
not modelled (see ``docs/thermal.md``).  Weather is the mean of the records of the 5 min
before the capture.  The alternative (the better one per the thesis) takes T_wet / T_dry as
the median temperatures of wet and dry reference targets imaged with the crop.

Units: temperatures °C, radiation W m-2, wind m s-1, vapour pressure kPa, resistances s m-1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from phenofuse.io.tables import WEATHER_CWSI_COLUMNS
from phenofuse.meteo import saturation_slope_kpa_k, saturation_vapour_pressure_kpa, vpd_kpa
from phenofuse.params.thermal import ThermalParams

#: Stefan-Boltzmann constant (W m-2 K-4)
STEFAN_BOLTZMANN_W_M2_K4 = 5.670374419e-8
#: gas constant of dry air (J kg-1 K-1)
R_DRY_AIR_J_KG_K = 287.058
#: ratio of the molar masses of water vapour and dry air
EPSILON_WATER_AIR = 0.622


class ThermalInputError(ValueError):
    """The CWSI of a capture cannot be computed.

    The pipeline turns it into a ``qc`` flag (``thermal_<reason>``) and goes on.

    Attributes
    ----------
    reason : str
        Short machine-readable reason: ``no_weather_in_window``, ``missing_column``,
        ``timezone_mismatch``, ``empty_mask``, ``shape_mismatch``, ``bad_value``.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class WeatherMean:
    """Weather averaged over the window before a capture.

    Attributes
    ----------
    air_temperature_c : float
        Air temperature (°C).
    relative_humidity_pct : float
        Relative humidity (%).
    wind_speed_m_s : float
        Wind speed at the station (m s-1).
    sw_direct_w_m2 : float
        Direct short-wave flux on a horizontal plane (W m-2).
    sw_diffuse_w_m2 : float
        Diffuse short-wave flux on a horizontal plane (W m-2).
    n_records : int
        Records averaged.
    start, end : pandas.Timestamp
        Window bounds (start excluded, end = the capture time included).
    """

    air_temperature_c: float
    relative_humidity_pct: float
    wind_speed_m_s: float
    sw_direct_w_m2: float
    sw_diffuse_w_m2: float
    n_records: int = 1
    start: pd.Timestamp | None = None
    end: pd.Timestamp | None = None


def _parse_times(values: pd.Series) -> pd.Series:
    """ISO 8601 times -> datetime series (UTC when the strings carry mixed offsets)."""
    if pd.api.types.is_datetime64_any_dtype(values):
        return values
    try:
        out = pd.to_datetime(values, format="ISO8601")
    except (ValueError, TypeError):
        out = pd.to_datetime(values, format="ISO8601", utc=True)
    if not pd.api.types.is_datetime64_any_dtype(out):  # mixed offsets -> object dtype
        out = pd.to_datetime(values, format="ISO8601", utc=True)
    return out


def weather_window(
    weather: pd.DataFrame, time: pd.Timestamp | str, minutes: float = 5.0
) -> WeatherMean:
    """Mean weather over the ``minutes`` before ``time`` (thesis: 5 min before the capture).

    Parameters
    ----------
    weather
        Table of the data contract (``weather.csv``): ``time`` (ISO 8601) and the columns
        ``air_temperature_c, relative_humidity_pct, wind_speed_m_s, sw_direct_w_m2,
        sw_diffuse_w_m2``; NaN values are ignored in the means.
    time
        Capture time; time-zone aware if the table's times are.
    minutes
        Window length (min); records with ``time − minutes < t ≤ time`` are averaged.

    Returns
    -------
    WeatherMean

    Raises
    ------
    ThermalInputError
        ``missing_column``, ``timezone_mismatch`` or ``no_weather_in_window``.
    """
    missing = [c for c in ("time", *WEATHER_CWSI_COLUMNS) if c not in weather.columns]
    if missing:
        raise ThermalInputError("missing_column", f"weather table lacks {missing}")
    t = pd.Timestamp(time)
    times = _parse_times(weather["time"])
    aware_table = times.dt.tz is not None
    if aware_table != (t.tzinfo is not None):
        raise ThermalInputError(
            "timezone_mismatch",
            f"capture time {t} and weather times (tz={times.dt.tz}) must both be aware or naive",
        )
    start = t - pd.Timedelta(minutes=minutes)
    sel = ((times > start) & (times <= t)).to_numpy()
    rows = weather.loc[sel, list(WEATHER_CWSI_COLUMNS)].astype(float)
    means = rows.mean(skipna=True)
    if not sel.any() or means.isna().any():
        raise ThermalInputError(
            "no_weather_in_window",
            f"no complete weather record in ({start}, {t}]"
            + (f": no value for {list(means.index[means.isna()])}" if sel.any() else ""),
        )
    return WeatherMean(
        **{c: float(means[c]) for c in WEATHER_CWSI_COLUMNS},
        n_records=int(sel.sum()),
        start=start,
        end=t,
    )


def absorbed_shortwave_w_m2(
    sw_direct_w_m2: float,
    sw_diffuse_w_m2: float,
    sun_zenith_deg: float,
    params: ThermalParams | None = None,
) -> float:
    """Net isothermal radiation of the reference leaf = absorbed short-wave (W m-2).

    ``R_ni = α (B · G + S_diffuse)`` with ``B = S_direct / cos z`` the beam normal flux
    (``S_direct`` is on the horizontal, as in ``weather.csv``), G = 0.5 for a spherical
    leaf-angle distribution or cos z for a horizontal leaf, α the leaf absorbance (0.7).
    The sun below the horizon gives no direct term.
    """
    p = params or ThermalParams()
    if sun_zenith_deg >= 90.0:
        direct_leaf = 0.0
    else:
        mu = np.cos(np.radians(min(sun_zenith_deg, p.max_sun_zenith_deg)))
        beam = sw_direct_w_m2 / mu
        g = 0.5 if p.leaf_orientation == "spherical" else mu
        direct_leaf = beam * g
    return float(p.leaf_absorbance * (max(direct_leaf, 0.0) + max(sw_diffuse_w_m2, 0.0)))


@dataclass(frozen=True)
class EnergyBalanceTerms:
    """Intermediate terms of the Jones (1999) energy balance (for reports and tests)."""

    rho_cp_j_m3_k: float
    gamma_kpa_k: float
    slope_kpa_k: float
    vpd_kpa: float
    r_ah_s_m: float
    r_aw_s_m: float
    r_r_s_m: float
    r_hr_s_m: float
    r_ni_w_m2: float


def energy_balance_terms(
    weather_mean: WeatherMean, sun_zenith_deg: float, params: ThermalParams | None = None
) -> EnergyBalanceTerms:
    """Air properties, resistances (s m-1) and net isothermal radiation (W m-2) of a leaf."""
    p = params or ThermalParams()
    ta = weather_mean.air_temperature_c
    tk = ta + 273.15
    rho = p.pressure_kpa * 1e3 / (R_DRY_AIR_J_KG_K * tk)
    rho_cp = rho * p.air_heat_capacity_j_kg_k
    latent = 2.501e6 - 2361.0 * ta  # J kg-1, latent heat of vaporisation
    gamma = p.air_heat_capacity_j_kg_k * p.pressure_kpa / (EPSILON_WATER_AIR * latent)
    u = max(weather_mean.wind_speed_m_s * p.wind_factor, p.min_wind_m_s)
    r_ah = p.boundary_layer_coefficient * np.sqrt(p.leaf_length_m / u)
    r_aw = p.vapour_heat_resistance_ratio * r_ah
    r_r = rho_cp / (4.0 * p.emissivity * STEFAN_BOLTZMANN_W_M2_K4 * tk**3)
    r_hr = 1.0 / (1.0 / r_ah + 1.0 / r_r)
    r_ni = absorbed_shortwave_w_m2(
        weather_mean.sw_direct_w_m2, weather_mean.sw_diffuse_w_m2, sun_zenith_deg, p
    )
    return EnergyBalanceTerms(
        rho_cp_j_m3_k=float(rho_cp),
        gamma_kpa_k=float(gamma),
        slope_kpa_k=float(saturation_slope_kpa_k(ta)),
        vpd_kpa=float(vpd_kpa(ta, weather_mean.relative_humidity_pct)),
        r_ah_s_m=float(r_ah),
        r_aw_s_m=float(r_aw),
        r_r_s_m=float(r_r),
        r_hr_s_m=float(r_hr),
        r_ni_w_m2=r_ni,
    )


def leaf_temperature_c(terms: EnergyBalanceTerms, t_air_c: float, r_s_s_m: float | None) -> float:
    """Leaf temperature (°C) of Jones (1999) Eq. for a surface resistance ``r_s`` (s m-1).

    ``r_s = None`` is the non-transpiring (dry) leaf: ``T_a + r_HR R_ni / (ρ c_p)``.
    """
    e = terms
    if r_s_s_m is None:
        return float(t_air_c + e.r_hr_s_m * e.r_ni_w_m2 / e.rho_cp_j_m3_k)
    rw = e.r_aw_s_m + r_s_s_m
    num = e.r_hr_s_m * rw * e.gamma_kpa_k * e.r_ni_w_m2 - e.rho_cp_j_m3_k * e.r_hr_s_m * e.vpd_kpa
    den = e.rho_cp_j_m3_k * (e.gamma_kpa_k * rw + e.slope_kpa_k * e.r_hr_s_m)
    return float(t_air_c + num / den)


def reference_temperatures(
    weather_mean: WeatherMean, sun_zenith_deg: float, params: ThermalParams | None = None
) -> tuple[float, float]:
    """Wet and dry reference leaf temperatures (°C) from the energy balance (Jones 1999).

    Parameters
    ----------
    weather_mean
        Weather of the window before the capture (:func:`weather_window`).
    sun_zenith_deg
        Sun zenith angle at the capture (deg).
    params
        Thermal parameters (absorbance, wind factor, leaf length, resistances...).

    Returns
    -------
    (t_wet_c, t_dry_c) : tuple of float
    """
    p = params or ThermalParams()
    terms = energy_balance_terms(weather_mean, sun_zenith_deg, p)
    ta = weather_mean.air_temperature_c
    t_wet = leaf_temperature_c(terms, ta, p.wet_stomatal_resistance_s_m)
    t_dry = leaf_temperature_c(terms, ta, p.dry_stomatal_resistance_s_m)
    return t_wet, t_dry


def masked_temperature_c(
    thermal_c: np.ndarray, mask: np.ndarray, statistic: Literal["median", "mean"] = "median"
) -> float:
    """Median (or mean) temperature (°C) of the finite pixels of ``thermal_c`` under ``mask``.

    Parameters
    ----------
    thermal_c
        (H, W) float thermal image (°C) registered on the mask's frame; NaN = no value.
    mask
        (H, W) bool mask (sunny leaves, a wet or a dry reference target).
    statistic
        ``"median"`` or ``"mean"``.

    Raises
    ------
    ThermalInputError
        ``shape_mismatch`` or ``empty_mask`` (no finite pixel under the mask).
    """
    t = np.asarray(thermal_c)
    m = np.asarray(mask, dtype=bool)
    if t.shape != m.shape:
        raise ThermalInputError("shape_mismatch", f"thermal {t.shape} vs mask {m.shape}")
    v = t[m]
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ThermalInputError("empty_mask", "no finite thermal pixel under the mask")
    return float(np.median(v) if statistic == "median" else np.mean(v))


def sunny_leaf_temperature_c(
    thermal_c: np.ndarray, sunny_leaf_mask: np.ndarray, params: ThermalParams | None = None
) -> float:
    """Temperature of the sunny leaves (°C) in the registered thermal image
    (docs/methods/traits.md#canopy-temperature)."""
    p = params or ThermalParams()
    return masked_temperature_c(thermal_c, sunny_leaf_mask, p.leaf_statistic)


def reference_temperatures_from_targets(
    thermal_c: np.ndarray, wet_mask: np.ndarray, dry_mask: np.ndarray
) -> tuple[float, float]:
    """(t_wet_c, t_dry_c): median temperatures (°C) of wet and dry reference targets.

    Parameters
    ----------
    thermal_c
        (H, W) thermal image (°C).
    wet_mask, dry_mask
        (H, W) bool masks of the wet and the dry reference surfaces.
    """
    return (
        masked_temperature_c(thermal_c, wet_mask, "median"),
        masked_temperature_c(thermal_c, dry_mask, "median"),
    )


def cwsi(t_canopy_c, t_wet_c, t_dry_c):
    """Crop water stress index ``(T − T_wet) / (T_dry − T_wet)`` (Jackson et al. 1981).

    Not clipped: values outside [0, 1] are kept (the thesis reports CWSI > 100 % late in the
    season).  NaN where ``T_dry ≤ T_wet`` or an input is NaN.  Scalars or broadcastable arrays
    (°C); returns a float for scalar inputs.
    """
    t = np.asarray(t_canopy_c, dtype=float)
    w = np.asarray(t_wet_c, dtype=float)
    d = np.asarray(t_dry_c, dtype=float)
    span = d - w
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(span > 0, (t - w) / np.where(span > 0, span, 1.0), np.nan)
    return float(out) if out.ndim == 0 else out


__all__ = [
    "EnergyBalanceTerms",
    "ThermalInputError",
    "ThermalParams",
    "WeatherMean",
    "absorbed_shortwave_w_m2",
    "cwsi",
    "energy_balance_terms",
    "leaf_temperature_c",
    "masked_temperature_c",
    "reference_temperatures",
    "reference_temperatures_from_targets",
    "saturation_slope_kpa_k",
    "saturation_vapour_pressure_kpa",
    "sunny_leaf_temperature_c",
    "vpd_kpa",
    "weather_window",
]
