"""``[traits]``: per-organ statistics."""

from __future__ import annotations

from phenofuse.params.base import Section, field
from phenofuse.params.thermal import ThermalParams


class TraitParams(Section):
    """``[traits]``: per-organ statistics."""

    indices: list[str] = field(
        default_factory=lambda: ["ndvi", "ndre", "cirededge"],
        description="Vegetation indices computed per organ (registry in phenofuse.traits)",
    )
    min_organ_pixels: int = field(
        50, description="Organs with fewer pixels get no per-organ values", unit="px", ge=1
    )
    use_fused_products: bool = field(
        True,
        description="Per-organ BRF, indices and temperature on the registration's fused "
        "products: organ masks within the common eroded plant mask, bands averaged over the "
        "strategy's window (thesis Ch. VI 5.5); false = the aligned bands as they are",
    )
    thermal: ThermalParams = field(
        default_factory=ThermalParams,
        description="Canopy temperature and CWSI (Jones 1999 references)",
    )
