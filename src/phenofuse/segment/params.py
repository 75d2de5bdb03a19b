"""Parameters of the organ masks (``[organs]``, SPEC §5 and §6)."""

from __future__ import annotations

from typing import Literal

from phenofuse.config import Section, field


class OrganParams(Section):
    """``[organs]``: soil / leaf / ear labels, sunny vs shady leaves, foliar damage on BRF."""

    nir_band_nm: float = field(800.0, description="Band of the plant / soil threshold", unit="nm")
    red_band_nm: float = field(680.0, description="Red band of NDVI", unit="nm")
    blue_band_nm: float = field(
        490.0, description="Blue band of the strong-sun soil test", unit="nm"
    )
    band_tolerance_nm: float = field(
        15.0, description="Largest distance between a wanted band and the nearest one", unit="nm"
    )
    brf_full_scale: float = field(
        1.0, description="The 800-nm histogram spans BRF [0, brf_full_scale]", gt=0
    )
    nir_search_range: list[float] = field(
        default_factory=lambda: [0.12, 0.45],
        description="BRF range where the first local minimum of the 800-nm histogram is "
        "searched (Otsu when none)",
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
    blue_threshold_brf: float = field(
        0.04,
        description="Re-tested pixels pass the blue test when their 490-nm BRF is below this "
        "(shaded leaves ~0.02, sunlit soil ~0.09)",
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
        "(keeps shaded, brown damaged leaves) or all of them (stricter on dark soils)",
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
        1,
        description="Radius of the morphological opening of the damage mask: removes the "
        "1-px rims where leaf / soil mixed pixels have a low NDVI; 0 = none",
        unit="px",
        ge=0,
    )
    damage_ndvi: float = field(
        0.73,
        description="Leaf pixels with NDVI below this are damaged (thesis Ch. VIII)",
        ge=-1,
        le=1,
    )
