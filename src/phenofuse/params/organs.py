"""Parameters of the organ masks (``[organs]``, docs/methods/organs.md).

Defaults were checked on the phenofuse simulator (``tests/radiometry/test_simulated.py``,
``docs/radiometry.md``): sunny and overcast captures from BBCH 32 to 85, with and without
fungicide.
"""

from __future__ import annotations

from typing import Literal

from phenofuse.params.base import Section, field
from phenofuse.params.traits import SPECTRAL_ROLES


def _role(name: str) -> str:
    """``the rig's nir band (760-880 nm, nearest 800)`` for a field description."""
    r = SPECTRAL_ROLES[name]
    return (
        f"the rig's {name} band ({r.window_nm[0]:g}-{r.window_nm[1]:g} nm, nearest {r.centre_nm:g})"
    )


class OrganParams(Section):
    """``[organs]``: soil / leaf / ear labels, sunny vs shady leaves, foliar damage on BRF."""

    nir_band_nm: float | None = field(
        None,
        description=f"Band of the plant / soil threshold; None = {_role('nir')} "
        "(docs/methods/traits.md#spectral-roles), a wavelength = the rig band within "
        "band_tolerance_nm of it",
        unit="nm",
        gt=0,
    )
    red_band_nm: float | None = field(
        None,
        description=f"Red band of the damage NDVI; None = {_role('red')}",
        unit="nm",
        gt=0,
    )
    blue_band_nm: float | None = field(
        None,
        description=f"Blue band of the strong-sun soil test; None = {_role('blue')}",
        unit="nm",
        gt=0,
    )
    band_tolerance_nm: float = field(
        15.0,
        description="Largest distance between a band set by wavelength (*_band_nm) and the "
        "rig band used",
        unit="nm",
        ge=0,
    )
    brf_full_scale: float = field(
        1.0, description="The 800-nm histogram spans BRF [0, brf_full_scale]", gt=0
    )
    nir_search_range: list[float] = field(
        default_factory=lambda: [0.03, 0.45],
        description="BRF range where the soil / plant valley of the 800-nm histogram may lie "
        "(shaded soil under a canopy reaches down to ~0.06)",
        min_length=2,
        max_length=2,
    )
    histogram_bins: int = field(256, description="Histogram bins over [0, brf_full_scale]", ge=16)
    histogram_smoothing: float = field(
        3.0,
        description="Gaussian smoothing of the histogram (hides shallow dips inside the soil mode)",
        unit="bins",
        ge=0,
    )
    valley_min_depth: float = field(
        0.10,
        description="Prominence rule: the plant threshold is the first valley of the smoothed "
        "800-nm histogram at least this much (share of the lower neighbouring peak) below both "
        "neighbouring peaks; shallower dips (texture, shade inside the leaf mode) are skipped",
        ge=0,
        le=1,
    )
    rescue_band_nm: float | None = field(
        None,
        description="Band of the dark-leaf rescue test (leaves are flat from 800 to 900 nm, "
        f"soils rise); None = {_role('nir2')}; without one the rescue is skipped",
        unit="nm",
        gt=0,
    )
    rescue_ratio: float | None = field(
        0.985,
        description="Pixels below the 800-nm threshold (but above rescue_floor x threshold) "
        "with BRF900 / BRF800 below this are plant (deeply shaded leaves); None = no rescue",
        gt=0,
    )
    rescue_floor: float = field(
        0.5,
        description="Share of the 800-nm threshold below which no pixel is rescued",
        ge=0,
        le=1,
    )
    strong_sun_ct: float = field(
        0.90,
        description="Cloudiness index below which the sun is strong and the extra blue / ExR "
        "soil tests apply (thesis Eq. 16)",
        ge=0,
        le=1,
    )
    low_nir_brf: float = field(
        0.30,
        description="Under strong sun, plant pixels with an 800-nm BRF below this are "
        "re-tested with the blue band and ExR (sunlit soil looks like shaded leaves)",
        ge=0,
    )
    blue_nir_ratio: float = field(
        0.28,
        description="Re-tested pixels pass the blue test when BRF490 / BRF800 is below this "
        "(sunlit soil 0.30-0.42, leaves, stems and damaged tissue below 0.22; a ratio, so "
        "shade does not move it)",
        ge=0,
    )
    exr_threshold: float = field(
        0.05,
        description="Re-tested pixels pass the colour test when RGB Excess Red 1.4 r - g is "
        "below this",
        ge=-1,
        le=1,
    )
    strong_sun_combine: Literal["any", "all"] = field(
        "any",
        description="Re-tested pixels stay plant when they pass any of the blue / ExR tests "
        "(keeps brown damaged leaves, which fail the colour test) or all of them (stricter)",
    )
    sunlit_band_nm: float | None = field(
        None,
        description="Band of the sunny / shady split (Otsu on log10 BRF of the leaf pixels): "
        "a visible band, where little light is scattered into the shade (at 800 nm shaded "
        f"leaves get multiply scattered light and overlap sunlit ones); None = {_role('blue')}",
        unit="nm",
        gt=0,
    )
    sunlit_median_size: int = field(
        3,
        description="Window of the median (majority) filter on the sunny-leaf mask; 1 = none",
        unit="px",
        ge=1,
    )
    min_leaf_pixels: int = field(
        100, description="Fewest leaf pixels for the Otsu sunny / shady split", unit="px", ge=2
    )
    damage_opening_px: int = field(
        0,
        description="Radius of a morphological opening of the damage mask (removes 1-px "
        "leaf / soil mixed rims at full resolution; at reduced resolution it also removes "
        "real lesions); 0 = none",
        unit="px",
        ge=0,
    )
    damage_ndvi: float = field(
        0.73,
        description="Sunny (and all, when no split) leaf pixels with NDVI below this are "
        "damaged (thesis Ch. VIII)",
        ge=-1,
        le=1,
    )
    damage_ndvi_shady: float | None = field(
        0.88,
        description="NDVI threshold of the shady leaves: light scattered by the canopy is "
        "rich in near-infrared, so shade raises NDVI (green 0.90-0.99, damaged 0.68-0.94); "
        "None = damage_ndvi",
        ge=-1,
        le=1,
    )
