"""One capture's fused products -> trait values (ratios, BRF and indices per organ)."""

from phenofuse.params.traits import SPECTRAL_ROLES, BandChoice, SpectralRole, resolve_band
from phenofuse.traits.indices import (
    INDICES,
    Index,
    IndexBands,
    compute_index,
    index_values,
    nearest_band,
    organ_fractions,
    organ_median,
    resolve_index,
)

__all__ = [
    "INDICES",
    "SPECTRAL_ROLES",
    "BandChoice",
    "Index",
    "IndexBands",
    "SpectralRole",
    "compute_index",
    "index_values",
    "nearest_band",
    "organ_fractions",
    "organ_median",
    "resolve_band",
    "resolve_index",
]
