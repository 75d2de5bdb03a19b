"""``phenofuse report``: the typer command (registered by the CLI owner)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def report(
    campaign: Annotated[
        Path, typer.Argument(help="campaign.toml of the campaign", show_default=False)
    ],
) -> None:
    """(Re)build results/report/index.html from the results store of a campaign."""
    from phenofuse.config import CampaignConfig
    from phenofuse.report import build_report

    if not campaign.is_file():
        typer.echo(f"error: {campaign}: file not found", err=True)
        raise typer.Exit(2)
    cfg = CampaignConfig.load(campaign)
    try:
        path = build_report(cfg.output_dir, campaign)
    except FileNotFoundError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    typer.echo(f"wrote {path}")
