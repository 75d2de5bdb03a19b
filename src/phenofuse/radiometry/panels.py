"""Panel captures of a campaign: their observations grouped by date into corrections.

The thesis images the reflectance panel at the start and at the end of each field trip; the
reference target's BRF measured by each gives the per-date correction factors
``ρ_theoretical / ρ_measured`` of :func:`~phenofuse.radiometry.brf.panel_correction`
(``docs/methods/radiometry.md``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from datetime import datetime
from typing import Any

from phenofuse.radiometry.brf import PanelObservation, panel_correction


def corrections_by_date(
    observations: Iterable[Mapping[str, Any]], tolerance: float
) -> dict[str, dict]:
    """Per local date, the correction of the first (start) and last (end) panel capture.

    Parameters
    ----------
    observations
        One mapping per panel capture with ``time`` (ISO), ``date`` (local ISO date),
        ``reflectance`` (sensor -> theoretical band reflectance of the reference target) and
        ``measured_brf`` (sensor -> BRF measured with the capture's own ILS record; may be
        empty).
    tolerance
        ``[radiometry] panel_tolerance``: relative start/end difference above which the value
        closer to theory is kept.

    Returns
    -------
    dict
        Local date -> :meth:`PanelCorrection.as_dict`.
    """
    by_date: dict[str, list[Mapping[str, Any]]] = {}
    for o in sorted(observations, key=lambda o: o["time"]):
        by_date.setdefault(o["date"], []).append(o)
    out = {}
    for date, items in by_date.items():
        start, end = items[0], items[-1]
        corr = panel_correction(
            start["measured_brf"] or None,
            end["measured_brf"] if len(items) > 1 else None,
            start["reflectance"],
            tolerance,
        )
        out[date] = corr.as_dict()
    return out


def observation(o: Mapping[str, Any]) -> PanelObservation:
    """A :class:`PanelObservation` from its JSON form (a panel step's metadata)."""
    return PanelObservation(
        o["capture_id"],
        datetime.fromisoformat(o["time"]),
        o["target_dn"],
        o["exposure_s"],
        o["reflectance"],
    )
