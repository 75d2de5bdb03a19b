"""``[plant]``: the plant / background mask."""

from __future__ import annotations

from phenofuse.params.base import Section, field


class PlantMaskParams(Section):
    """``[plant]``: plant / background mask (800 nm or RGB Excess Red, docs/methods/organs.md)."""

    nir_search_range: list[float] = field(
        default_factory=lambda: [20.0, 60.0],
        description="Range where the first local minimum of the 800-nm histogram is searched, "
        "in 8-bit units (scaled to the camera's bit depth)",
        unit="DN (8-bit)",
        min_length=2,
        max_length=2,
    )
    histogram_bins: int = field(256, description="Number of histogram bins over full scale", ge=16)
    histogram_smoothing: float = field(
        2.0,
        description="Gaussian smoothing of the histogram before the minimum search",
        unit="bins",
        ge=0,
    )
    exr_threshold: float = field(
        0.05,
        description="RGB pixels with Excess Red 1.4 r - g below this are plant (thesis, on "
        "relative reflectance: needs the RGB camera's channel_gains in rig.toml)",
        ge=-1,
        le=1,
    )
    exr_adaptive: bool = field(
        True,
        description="RGB camera without channel_gains: threshold Excess Red at Otsu's value "
        "when its histogram is bimodal (raw digital numbers shift ExR), else exr_threshold",
    )
