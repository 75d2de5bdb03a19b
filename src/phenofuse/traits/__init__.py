"""One capture's fused products -> trait values (ratios, BRF and indices per organ)."""

from phenofuse.traits.indices import (
    INDICES,
    Index,
    compute_index,
    nearest_band,
    organ_fractions,
    organ_median,
)

__all__ = ["INDICES", "Index", "compute_index", "nearest_band", "organ_fractions", "organ_median"]
