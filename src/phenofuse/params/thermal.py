"""``[traits.thermal]``: parameters of the canopy temperature and the CWSI."""

from __future__ import annotations

from typing import Literal

from phenofuse.params.base import Section, field


class ThermalParams(Section):
    """``[traits.thermal]``: sunny-leaf temperature and CWSI (docs/methods/traits.md#cwsi)."""

    window_min: float = field(
        5.0,
        description="Weather averaged over this period before the capture (stomatal response "
        "time 1-10 min, Lawson et al. 2014; thesis)",
        unit="min",
        gt=0,
    )
    leaf_absorbance: float = field(
        0.7,
        description="Short-wave absorbance of the reference leaves (thesis)",
        ge=0,
        le=1,
    )
    wind_factor: float = field(
        0.55,
        description="Measured wind x this = wind at the leaf boundary layer inside the canopy "
        "(Leinonen et al. 2006; thesis)",
        gt=0,
    )
    leaf_length_m: float = field(
        0.05,
        description="Characteristic leaf length d of the boundary layer (Schuepp 1993; thesis)",
        unit="m",
        gt=0,
    )
    min_wind_m_s: float = field(
        0.1,
        description="Floor of the in-canopy wind speed (free convection keeps r_aH finite)",
        unit="m s-1",
        gt=0,
    )
    emissivity: float = field(
        0.98,
        description="Leaf thermal emissivity in the radiative resistance r_R (Jones 1992)",
        ge=0,
        le=1,
    )
    boundary_layer_coefficient: float = field(
        100.0,
        description="c of r_aH = c sqrt(d/u): whole-leaf boundary-layer resistance to heat of a "
        "flat leaf in the field (Jones 1992, Plants and Microclimate, 151 sqrt(d/u) per side "
        "for laminar flow, x 1.5 turbulence enhancement)",
        unit="s0.5 m-1",
        gt=0,
    )
    vapour_heat_resistance_ratio: float = field(
        0.93,
        description="r_aW / r_aH: boundary-layer resistance to water vapour vs heat "
        "(Jones 1992: g_aW = 1.08 g_aH)",
        gt=0,
    )
    wet_stomatal_resistance_s_m: float = field(
        0.0,
        description="Surface resistance of the wet reference (0 = free water, Jones 1999)",
        unit="s m-1",
        ge=0,
    )
    dry_stomatal_resistance_s_m: float | None = field(
        None,
        description="Surface resistance of the dry reference; None = infinite (no "
        "transpiration, Jones 1999)",
        unit="s m-1",
        gt=0,
    )
    leaf_orientation: Literal["spherical", "horizontal"] = field(
        "spherical",
        description="Direct beam on the reference leaf: 'spherical' = beam normal x 0.5 (mean "
        "projection G of a spherical leaf-angle distribution, Campbell & Norman 1998), "
        "'horizontal' = beam normal x cos(sun zenith)",
    )
    max_sun_zenith_deg: float = field(
        85.0,
        description="Sun zenith clamp when converting the horizontal direct flux to the beam "
        "normal (avoids dividing by cos z -> 0)",
        unit="deg",
        gt=0,
        lt=90,
    )
    pressure_kpa: float = field(
        101.325, description="Air pressure (air density, psychrometric constant)", unit="kPa", gt=0
    )
    air_heat_capacity_j_kg_k: float = field(
        1010.0, description="Specific heat of air c_p", unit="J kg-1 K-1", gt=0
    )
    leaf_statistic: Literal["median", "mean"] = field(
        "median",
        description="Statistic of the sunny-leaf pixel temperatures (median: robust to "
        "misregistered edge pixels; the thesis used the mean)",
    )
