"""Vegetation indices (docs/methods/traits.md#vegetation-indices): a registry, so a new index
is one entry.

An index names the **spectral roles** it needs (``nir``, ``red``...; the table and the rule
that picks the rig's band for each are in :mod:`phenofuse.params.traits`), so the same
entry works on the thesis rig (800 / 680 nm) and on, e.g., a MicaSense RedEdge (840 / 668 nm);
the trait's method string names the bands actually used.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from phenofuse.params.traits import (
    OVERRIDE_TOLERANCE_NM,
    SPECTRAL_ROLES,
    BandChoice,
    format_bands,
    resolve_band,
)


@dataclass(frozen=True)
class Index:
    """A vegetation index.

    Attributes
    ----------
    name : str
        Trait name (``ndvi``).
    bands : tuple of str or float
        What it needs, in the order of ``func``'s arguments: spectral roles (keys of
        :data:`phenofuse.params.traits.SPECTRAL_ROLES`), or wavelengths in nm (the band within
        15 nm, a fixed band regardless of the rig).
    formula : str
        Human-readable definition with one ``{role}`` placeholder per role
        (``({nir} - {red}) / ({nir} + {red})``); the placeholders become the bands used
        (``R840``) in the trait's ``method``.
    func : callable
        ``func(*reflectances) -> array`` in the order of ``bands``.
    """

    name: str
    bands: tuple[str | float, ...]
    formula: str
    func: Callable[..., np.ndarray]

    def __post_init__(self):
        for b in self.bands:
            if isinstance(b, str) and b not in SPECTRAL_ROLES:
                raise ValueError(
                    f"index {self.name}: unknown spectral role {b!r} "
                    f"(roles: {', '.join(SPECTRAL_ROLES)})"
                )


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
        Index("ndvi", ("nir", "red"), "({nir} - {red}) / ({nir} + {red})", _nd),
        Index("ndre", ("nir", "red_edge"), "({nir} - {red_edge}) / ({nir} + {red_edge})", _nd),
        Index("cirededge", ("nir", "red_edge"), "{nir} / {red_edge} - 1", _ratio_minus_one),
    )
}


def nearest_band(
    available_nm: Sequence[float], wanted_nm: float, tolerance_nm: float = OVERRIDE_TOLERANCE_NM
) -> int | None:
    """Index of the band nearest to ``wanted_nm`` (nm) within ``tolerance_nm``, else None."""
    if not len(available_nm):
        return None
    d = np.abs(np.asarray(available_nm, float) - wanted_nm)
    i = int(np.argmin(d))
    return i if d[i] <= tolerance_nm else None


def _label(nm: float) -> str:
    return f"R{nm:g}"


@dataclass(frozen=True)
class IndexBands:
    """The rig bands an index uses on one capture (see :func:`resolve_index`).

    Attributes
    ----------
    index : Index
        The index.
    choices : tuple of BandChoice
        One per entry of ``index.bands``, in order.
    band_nm : tuple of float
        The capture's band centres (nm), for messages.
    """

    index: Index
    choices: tuple[BandChoice, ...]
    band_nm: tuple[float, ...]

    @property
    def available(self) -> bool:
        """Whether every band the index needs is there."""
        return all(c.found for c in self.choices)

    @property
    def missing(self) -> tuple[BandChoice, ...]:
        """The needs no band of the capture meets."""
        return tuple(c for c in self.choices if not c.found)

    @property
    def pages(self) -> tuple[int, ...]:
        """Position of each band used in the stack (only when :attr:`available`)."""
        return tuple(int(c.index) for c in self.choices)  # type: ignore[arg-type]

    @property
    def formula(self) -> str:
        """The formula on the bands used: ``(R840 - R668) / (R840 + R668)``."""
        names = {
            c.role: _label(c.band_nm)
            for c, b in zip(self.choices, self.index.bands, strict=True)
            if isinstance(b, str) and c.band_nm is not None
        }
        return self.index.formula.format(**names)

    @property
    def method(self) -> str:
        """The trait's method: ``ndvi(R840,R668):median((R840 - R668) / (R840 + R668))``."""
        used = ",".join(_label(c.band_nm) for c in self.choices)  # type: ignore[arg-type]
        return f"{self.index.name}({used}):median({self.formula})"

    def unavailable_message(self) -> str:
        """``ndvi needs a red band (620-700 nm, preferably 680 nm); this capture's bands are
        475, 560, 717, 840 nm: no ndvi``."""
        need = " and ".join(c.need() for c in self.missing)
        name, have = self.index.name, format_bands(self.band_nm)
        return f"{name} needs {need}; this capture's bands are {have}: no {name}"

    def unavailable_fix(self) -> str:
        """What the user can do about a missing band."""
        name = self.index.name
        overridden = [c for c in self.missing if c.override_key]
        if overridden:
            keys = ", ".join(c.override_key for c in overridden)
            return (
                f"set {keys} to the centre of one of the rig's bands "
                f"({format_bands(self.band_nm)}), or remove it"
            )
        roles = [c for c in self.missing if c.role in SPECTRAL_ROLES]
        tip = ""
        if roles:
            r = roles[0].role
            tip = f", or name the rig's band for {r} in [traits] bands ({r} = <nm>)"
        return f"remove {name} from [traits] indices, add a camera with the missing band{tip}"


def resolve_index(
    index: Index,
    band_nm: Sequence[float],
    overrides: Mapping[str, float] | None = None,
    tolerance_nm: float = OVERRIDE_TOLERANCE_NM,
) -> IndexBands:
    """The bands an index uses on a capture (docs/methods/traits.md#spectral-roles).

    Parameters
    ----------
    index
        The index.
    band_nm
        Centre wavelength of each page of the capture's BRF stack (nm).
    overrides
        ``[traits] bands``: wavelength (nm) of the band playing a role, keyed by role.
    tolerance_nm
        Largest distance between a wavelength (an override, or a wavelength entry of
        ``index.bands``) and the band used (nm).

    Returns
    -------
    IndexBands
    """
    overrides = overrides or {}
    choices = []
    for b in index.bands:
        if isinstance(b, str):
            key = f"[traits] bands.{b}" if b in overrides else ""
            choices.append(resolve_band(b, band_nm, overrides.get(b), tolerance_nm, key))
        else:
            i = nearest_band(band_nm, float(b), tolerance_nm)
            found = None if i is None else float(band_nm[i])
            choices.append(BandChoice(f"{b:g} nm", i, found, float(b), "", tolerance_nm))
    return IndexBands(index, tuple(choices), tuple(float(b) for b in band_nm))


def index_values(bands: IndexBands, brf: np.ndarray) -> np.ndarray | None:
    """Per-pixel index (float32 H x W) on a BRF stack whose pages are at ``bands.band_nm``;
    None when a band is missing."""
    if not bands.available:
        return None
    pages = (brf[..., p].astype(np.float64) for p in bands.pages)
    return bands.index.func(*pages).astype(np.float32)


def compute_index(
    index: Index,
    brf: np.ndarray,
    band_nm: Sequence[float],
    tolerance_nm: float = OVERRIDE_TOLERANCE_NM,
    overrides: Mapping[str, float] | None = None,
) -> np.ndarray | None:
    """Per-pixel index from a BRF stack (H x W x C at ``band_nm``, nm); None when a band is
    absent (:func:`resolve_index` says which)."""
    return index_values(resolve_index(index, band_nm, overrides, tolerance_nm), brf)


def organ_median(values: np.ndarray, mask: np.ndarray, min_pixels: int = 1) -> float:
    """Median of the finite values under a mask (NaN when fewer than ``min_pixels``)."""
    v = np.asarray(values)[np.asarray(mask, bool)]
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size >= min_pixels else float("nan")


def organ_fractions(labels: np.ndarray, masks: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Share of image pixels of each mask (masks keyed by trait name)."""
    n = labels.size
    return {name: float(np.count_nonzero(m)) / n for name, m in masks.items()}
