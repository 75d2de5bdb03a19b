"""Vegetation indices (docs/methods/traits.md#vegetation-indices): a registry, so a new index
is one entry.

Each index is a function of band reflectances (BRF arrays keyed by centre wavelength in nm).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Index:
    """A vegetation index.

    Attributes
    ----------
    name : str
        Trait name (``ndvi``).
    bands_nm : tuple of float
        Bands it needs (nm).
    formula : str
        Human-readable definition (goes into the trait's ``method``).
    func : callable
        ``func(*reflectances) -> array`` in the order of ``bands_nm``.
    """

    name: str
    bands_nm: tuple[float, ...]
    formula: str
    func: Callable[..., np.ndarray]


def _nd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return (a - b) / (a + b)


def _ratio_minus_one(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return a / b - 1.0


#: The indices computed per organ (thesis Eq. 17–19).
INDICES: dict[str, Index] = {
    i.name: i
    for i in (
        Index("ndvi", (800.0, 680.0), "(R800 - R680) / (R800 + R680)", _nd),
        Index("ndre", (800.0, 720.0), "(R800 - R720) / (R800 + R720)", _nd),
        Index("cirededge", (800.0, 720.0), "R800 / R720 - 1", _ratio_minus_one),
    )
}


def nearest_band(available_nm: list[float], wanted_nm: float, tolerance_nm: float = 15.0):
    """Index of the band nearest to ``wanted_nm`` within tolerance, else None."""
    if not available_nm:
        return None
    d = np.abs(np.asarray(available_nm, float) - wanted_nm)
    i = int(np.argmin(d))
    return i if d[i] <= tolerance_nm else None


def compute_index(
    index: Index, brf: np.ndarray, band_nm: list[float], tolerance_nm: float = 15.0
) -> np.ndarray | None:
    """Per-pixel index from a BRF stack (H x W x C at ``band_nm``); None when a band is absent."""
    pages = [nearest_band(band_nm, b, tolerance_nm) for b in index.bands_nm]
    if any(p is None for p in pages):
        return None
    return index.func(*(brf[..., p].astype(np.float64) for p in pages)).astype(np.float32)


def organ_median(values: np.ndarray, mask: np.ndarray, min_pixels: int = 1) -> float:
    """Median of the finite values under a mask (NaN when fewer than ``min_pixels``)."""
    v = np.asarray(values)[np.asarray(mask, bool)]
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size >= min_pixels else float("nan")


def organ_fractions(labels: np.ndarray, masks: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Share of image pixels of each mask (masks keyed by trait name)."""
    n = labels.size
    return {name: float(np.count_nonzero(m)) / n for name, m in masks.items()}
