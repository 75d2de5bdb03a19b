"""Campaign-level inputs of the steps: the panel description, the panel captures' readings
grouped by date, the weather table.  They enter the cache key of the steps that declare them
(``Step.context``)."""

from __future__ import annotations

from typing import Any

import pandas as pd

from phenofuse.config import CampaignConfig, PanelConfig
from phenofuse.params.radiometry import RadiometryParams
from phenofuse.radiometry.panels import corrections_by_date


def load_panel(cfg: CampaignConfig) -> PanelConfig | None:
    """The campaign's panel description (``paths.panel``), or None."""
    path = cfg.resolve(cfg.paths.panel)
    return PanelConfig.load(path) if path is not None and path.is_file() else None


def weather_context(weather: pd.DataFrame | None) -> dict[str, list] | None:
    """The weather table as JSON-able columns."""
    if weather is None or weather.empty:
        return None
    return {c: weather[c].tolist() for c in weather.columns}


def campaign_context(panel_cfg, panel_results, campaign, params) -> dict[str, Any]:
    """Campaign-level inputs of the canopy captures.

    ``panels``: one observation per panel capture (reference-target DN, exposure, band
    reflectance, measured BRF); ``panel_corrections``: per local date, the correction factors
    (start = first, end = last panel capture of the date); ``weather``: the weather table.
    """
    obs = sorted(
        (r.meta["panel"] for r in panel_results if r.meta.get("panel")), key=lambda o: o["time"]
    )
    rp: RadiometryParams = params.get("radiometry") or RadiometryParams()
    return {
        "panel_config": panel_cfg,
        "panels": obs,
        "panel_corrections": corrections_by_date(obs, rp.panel_tolerance),
        "weather": weather_context(campaign.weather),
    }
