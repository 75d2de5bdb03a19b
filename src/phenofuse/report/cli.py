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
    """(Re)build results/report/index.html from the results store of a campaign.

    Exit status 2 when the campaign or its results are missing; 3 when a run or an analysis
    of the campaign is in progress (the message names its process).
    """
    from phenofuse.config import CampaignConfig
    from phenofuse.pipeline.exit_codes import EXIT_LOCKED
    from phenofuse.pipeline.lock import CampaignLocked, lock_if_present
    from phenofuse.report import build_report

    if not campaign.is_file():
        typer.echo(f"error: {campaign}: file not found", err=True)
        raise typer.Exit(2)
    cfg = CampaignConfig.load(campaign)
    try:
        with lock_if_present(cfg.output_dir, "report"):
            path = build_report(cfg.output_dir, campaign)
    except FileNotFoundError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    except CampaignLocked as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_LOCKED) from exc
    typer.echo(f"wrote {path}")
