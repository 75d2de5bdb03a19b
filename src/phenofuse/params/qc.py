"""``[qc]``: input sanity checks of every sensor image."""

from __future__ import annotations

from phenofuse.params.base import Section, field


class QcParams(Section):
    """``[qc]``: input sanity checks applied to every sensor image before it is used."""

    saturated_fraction_max: float = field(
        0.02,
        description="Largest share of pixels at the maximum DN before an image is flagged "
        "saturated",
        ge=0,
        le=1,
    )
    black_fraction_max: float = field(
        0.01,
        description="An image whose 99.9th percentile is below this share of full scale is "
        "flagged black (lens cap, failed exposure)",
        ge=0,
        le=1,
    )
