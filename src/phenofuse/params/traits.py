"""``[traits]``: per-organ statistics, and the spectral roles the rig's bands play.

Vegetation indices (``phenofuse.traits.indices``) and the organ-mask rules
(``phenofuse.segment.organs``) name **spectral roles** (``nir``, ``red``...), not wavelengths:
:data:`SPECTRAL_ROLES` gives each role a window and a preferred centre (the thesis rig's band)
and :func:`resolve_band` picks the rig's band that plays it
(docs/methods/traits.md#spectral-roles). The table is here, in the leaf package, because both
stages resolve roles and ``[traits] bands`` is checked against it.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated

from pydantic import Field, field_validator

from phenofuse.params.base import Section, field
from phenofuse.params.thermal import ThermalParams


@dataclass(frozen=True)
class SpectralRole:
    """A part of the spectrum that a band can play for an index or a mask rule.

    Attributes
    ----------
    name : str
        Role name (``red``), the key of ``[traits] bands``.
    window_nm : tuple of float
        ``(low, high)`` in nm: a band plays the role when ``low <= centre < high``.
    centre_nm : float
        Preferred centre (nm), the thesis rig's band: of the bands in the window, the one
        nearest it plays the role.
    label : str
        The role in words, for messages (``a red band``).
    """

    name: str
    window_nm: tuple[float, float]
    centre_nm: float
    label: str

    def describe(self) -> str:
        """``a red band (620-700 nm, preferably 680 nm)``."""
        lo, hi = self.window_nm
        return f"{self.label} ({lo:g}-{hi:g} nm, preferably {self.centre_nm:g} nm)"


#: The spectral roles (docs/methods/traits.md#spectral-roles). Windows are half-open and do
#: not overlap, so without an override a band plays at most one role; the centres are the
#: thesis rig's bands (490, 550, 680, 720, 800, 900 nm), so that rig resolves to itself.
SPECTRAL_ROLES: dict[str, SpectralRole] = {
    r.name: r
    for r in (
        SpectralRole("blue", (450.0, 520.0), 490.0, "a blue band"),
        SpectralRole("green", (520.0, 600.0), 550.0, "a green band"),
        SpectralRole("red", (620.0, 700.0), 680.0, "a red band"),
        SpectralRole("red_edge", (700.0, 760.0), 720.0, "a red-edge band"),
        SpectralRole("nir", (760.0, 880.0), 800.0, "a near-infrared band"),
        SpectralRole("nir2", (880.0, 1000.0), 900.0, "a second near-infrared band (~900 nm)"),
    )
}

#: Largest distance (nm) between a wavelength set in the configuration and the rig band used.
OVERRIDE_TOLERANCE_NM = 15.0


def format_bands(band_nm: Sequence[float]) -> str:
    """``475, 560, 668 nm`` (``none`` for no band)."""
    return ", ".join(f"{float(b):g}" for b in band_nm) + " nm" if len(band_nm) else "none"


@dataclass(frozen=True)
class BandChoice:
    """The rig band chosen for one role (or why there is none).

    Attributes
    ----------
    role : str
        Role name (a key of :data:`SPECTRAL_ROLES`), or ``"<nm> nm"`` for a band wanted by
        wavelength.
    index : int or None
        Position of the band in the capture's band list; None when no band plays the role.
    band_nm : float or None
        Centre of the chosen band (nm).
    override_nm : float or None
        Wavelength set in the configuration (nm), None when chosen by the role's window.
    override_key : str
        Where the override was set (``[traits] bands.nir``), for messages.
    tolerance_nm : float
        Largest distance between ``override_nm`` and the chosen band (nm).
    """

    role: str
    index: int | None
    band_nm: float | None
    override_nm: float | None = None
    override_key: str = ""
    tolerance_nm: float = OVERRIDE_TOLERANCE_NM

    @property
    def found(self) -> bool:
        """Whether a band plays the role."""
        return self.index is not None

    def need(self) -> str:
        """What the role asks of the rig, in words (for ``... needs <this>``)."""
        if self.override_nm is None:
            return SPECTRAL_ROLES[self.role].describe()
        where = f"; {self.override_key}" if self.override_key else ""
        return f"a band within {self.tolerance_nm:g} nm of {self.override_nm:g} nm{where}"


def resolve_band(
    role: str,
    band_nm: Sequence[float],
    override_nm: float | None = None,
    tolerance_nm: float = OVERRIDE_TOLERANCE_NM,
    override_key: str = "",
) -> BandChoice:
    """The rig band that plays a spectral role.

    Without an override: of the bands whose centre lies in the role's window
    (``low <= centre < high``), the one nearest the role's preferred centre (ties: the shorter
    wavelength). With ``override_nm``: the band nearest that wavelength, when within
    ``tolerance_nm`` (the window is not applied: the user knows the rig).

    Parameters
    ----------
    role
        A key of :data:`SPECTRAL_ROLES`.
    band_nm
        Centre wavelength of each band of the capture (nm), in page order.
    override_nm
        Wavelength set in the configuration for this role (nm), or None.
    tolerance_nm
        Largest distance between ``override_nm`` and the band used (nm).
    override_key
        Where ``override_nm`` was set, for messages (``[traits] bands.nir``).

    Returns
    -------
    BandChoice
        ``index`` None when no band plays the role.
    """
    if role not in SPECTRAL_ROLES:
        raise KeyError(f"unknown spectral role {role!r} (roles: {', '.join(SPECTRAL_ROLES)})")
    r = SPECTRAL_ROLES[role]
    bands = [float(b) for b in band_nm]
    if override_nm is not None:
        target = float(override_nm)
        candidates = [
            (abs(b - target), b, i) for i, b in enumerate(bands) if abs(b - target) <= tolerance_nm
        ]
    else:
        lo, hi = r.window_nm
        target = r.centre_nm
        candidates = [(abs(b - target), b, i) for i, b in enumerate(bands) if lo <= b < hi]
    if not candidates:
        return BandChoice(role, None, None, override_nm, override_key, tolerance_nm)
    _, b, i = min(candidates)
    return BandChoice(role, i, b, override_nm, override_key, tolerance_nm)


def resolve_bands(
    roles: Sequence[str],
    band_nm: Sequence[float],
    overrides: Mapping[str, float] | None = None,
    tolerance_nm: float = OVERRIDE_TOLERANCE_NM,
    section: str = "[traits] bands",
) -> dict[str, BandChoice]:
    """:func:`resolve_band` for several roles, with overrides keyed by role (nm).

    ``section`` names the table of the overrides in messages (``[traits] bands.nir``).
    """
    overrides = overrides or {}
    return {
        role: resolve_band(
            role,
            band_nm,
            overrides.get(role),
            tolerance_nm,
            f"{section}.{role}" if role in overrides else "",
        )
        for role in roles
    }


class TraitParams(Section):
    """``[traits]``: per-organ statistics."""

    indices: list[str] = field(
        default_factory=lambda: ["ndvi", "ndre", "cirededge"],
        description="Vegetation indices computed per organ (registry in phenofuse.traits)",
    )
    bands: dict[str, Annotated[float, Field(gt=0)]] = field(
        default_factory=dict,
        description="Band playing a spectral role in the indices, by centre wavelength "
        "(e.g. nir = 840; roles blue, green, red, red_edge, nir, nir2): the rig band within "
        "15 nm of it; a role not set is the rig's band inside the role's window nearest its "
        "preferred centre (docs/methods/traits.md#spectral-roles)",
        unit="nm",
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

    @field_validator("bands")
    @classmethod
    def _known_roles(cls, bands: dict[str, float]) -> dict[str, float]:
        for role, nm in bands.items():
            if role not in SPECTRAL_ROLES:
                close = difflib.get_close_matches(role.lower(), list(SPECTRAL_ROLES), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ValueError(
                    f"unknown spectral role {role!r} in [traits] bands "
                    f"(roles: {', '.join(SPECTRAL_ROLES)}){hint}"
                )
            if not math.isfinite(nm):
                raise ValueError(f"[traits] bands.{role} must be a wavelength in nm, got {nm}")
        return bands
